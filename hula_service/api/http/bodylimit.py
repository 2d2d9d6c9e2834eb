"""Refuse request bodies over a size limit: by Content-Length up front, and as they stream."""

from __future__ import annotations

from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from hula_service.api.http.problems import problem_response


class BodyTooLarge(HTTPException):
    """Raised from ``receive`` once the streamed body passes the limit (answered 413)."""

    code = "payload_too_large"

    def __init__(self, limit: int) -> None:
        super().__init__(413, f"request body is larger than the limit of {limit} bytes")


async def _refuse(scope: Scope, receive: Receive, send: Send, status: int, detail: str) -> None:
    code = "payload_too_large" if status == 413 else "bad_request"
    response = problem_response(
        Request(scope), status=status, code=code, detail=detail, headers={"Connection": "close"}
    )
    await response(scope, receive, send)


class BodyLimitMiddleware:
    def __init__(self, app: ASGIApp, *, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.max_bytes
        for name, value in scope["headers"]:
            if name != b"content-length":
                continue
            if not value.isdigit():
                await _refuse(scope, receive, send, 400, "Content-Length is not a whole number")
                return
            if int(value) > limit:
                await _refuse(scope, receive, send, 413, BodyTooLarge(limit).detail)
                return
            break
        received = 0

        async def limited() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge(limit)
            return message

        await self.app(scope, limited, send)
