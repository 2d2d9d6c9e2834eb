"""``Cache-Control: no-store`` and ``X-Content-Type-Options: nosniff`` on every HTTP answer.

A pure ASGI middleware (not Starlette's ``BaseHTTPMiddleware``, which runs each request in a
task of its own and buffers streamed answers): it adds the two headers to the start of each
HTTP answer, errors included, and passes WebSocket and lifespan scopes through untouched.

- ``X-Content-Type-Options: nosniff`` on every answer: a browser never takes a JSON answer or
  a problem for a script or a page.
- ``Cache-Control: no-store`` where the answer sets no ``Cache-Control`` of its own, and its
  path is not one of the ``cacheable`` prefixes: no proxy or browser keeps a session, a help
  request or a key's error. The console's script and stylesheet (versioned, immutable) and the
  docs' static files keep their caching.
"""

from __future__ import annotations

from starlette.types import ASGIApp, Message, Receive, Scope, Send

NOSNIFF = (b"x-content-type-options", b"nosniff")
NO_STORE = (b"cache-control", b"no-store")


class SecurityHeadersMiddleware:
    """Adds ``nosniff`` to every HTTP answer, and ``no-store`` where it sets no caching and
    its path starts with none of ``cacheable``."""

    def __init__(self, app: ASGIApp, *, cacheable: tuple[str, ...] = ()) -> None:
        self.app = app
        self.cacheable = cacheable

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":  # a WebSocket, the lifespan: untouched
            await self.app(scope, receive, send)
            return
        store = not (self.cacheable and scope["path"].startswith(self.cacheable))

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", ()))
                names = {name.lower() for name, _ in headers}
                if NOSNIFF[0] not in names:
                    headers.append(NOSNIFF)
                if store and NO_STORE[0] not in names:
                    headers.append(NO_STORE)
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)
