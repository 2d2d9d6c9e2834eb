"""WebSocket handshakes from web pages of other origins are refused (403 ``forbidden_origin``).

A browser lets any page open a WebSocket to any address, and says which page did in the
handshake's ``Origin`` header; no same-origin rule protects a stream. So a handshake may come
with no ``Origin`` (robots, and every client that is not a browser, send none), or from the
service's own origin (the scheme aside: the ``Host`` it was sent to), or from an origin of
``HULA_ALLOWED_ORIGINS``; any other is refused before the stream route runs, as the denial of
the handshake (with problem details where the server can answer a handshake with HTTP).
HTTP requests are left alone: a browser sends a page's request of another origin with a key or
a JSON body only after a CORS preflight, which the service never grants.
"""

from __future__ import annotations

import logging

from starlette.datastructures import Headers
from starlette.requests import HTTPConnection
from starlette.types import ASGIApp, Receive, Scope, Send

from hula_service.api.errors import ServiceError
from hula_service.api.http.logs import emit_at
from hula_service.api.http.problems import error_response, refuse
from hula_service.api.security.auth import AUTH_LOGGER
from hula_service.api.settings import check_origins, normal_origin

log = logging.getLogger(AUTH_LOGGER)


class ForbiddenOrigin(ServiceError, status=403, code="forbidden_origin"):
    """A WebSocket handshake from a page of another site."""


class OriginMiddleware:
    """Refuses a WebSocket handshake whose ``Origin`` is neither the service's own (its
    ``Host``) nor one of ``allowed``; passes every other scope through."""

    def __init__(self, app: ASGIApp, *, allowed: tuple[str, ...] = ()) -> None:
        self.app = app
        self.allowed = frozenset(check_origins(allowed))

    def admits(self, origin: str | None, host: str | None) -> bool:
        if origin is None:
            return True  # not a browser: a robot, a script
        normal = normal_origin(origin)
        if normal is None:
            return False  # "null" (a sandboxed page, a file), or no origin at all
        if normal in self.allowed:
            return True
        return host is not None and normal.split("://", 1)[1] == host.strip().lower()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "websocket":
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        origin = headers.get("origin")
        if self.admits(origin, headers.get("host")):
            await self.app(scope, receive, send)
            return
        shown = (origin or "")[:100]
        exc = ForbiddenOrigin(
            f"a stream opened by a web page of {shown!r}, which is neither this service's origin "
            "nor one of HULA_ALLOWED_ORIGINS"
        )
        client = scope.get("client")
        emit_at(
            log,
            logging.WARNING,
            "origin refused",
            {
                "origin": shown,
                "path": scope["path"],
                "client": str(client[0]) if client else None,
                "request_id": scope.get("state", {}).get("request_id"),
            },
        )
        await refuse(scope, receive, send, error_response(HTTPConnection(scope), exc))
