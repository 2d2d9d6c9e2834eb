"""Refuse request bodies over a size limit: by Content-Length up front, and as they stream.

One upload has a limit of its own: a help request's image (``PUT .../image``, the only ``PUT``
whose path ends so), which may be larger, or smaller, than any JSON body
(``HULA_MAX_IMAGE_BYTES``)."""

from __future__ import annotations

from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from hula_service.api.http.problems import problem_response


class BodyTooLarge(HTTPException):
    """Raised from ``receive`` once the streamed body passes the limit (answered 413)."""

    code = "payload_too_large"

    def __init__(self, limit: int, *, image: bool = False) -> None:
        detail = (
            f"the image is larger than the {limit} bytes an image may be (HULA_MAX_IMAGE_BYTES): "
            "send it smaller (fewer pixels, or JPEG)"
            if image
            else f"request body is larger than the limit of {limit} bytes"
        )
        super().__init__(413, detail)
        if image:
            self.code = "image_too_large"


def is_image_upload(scope: Scope) -> bool:
    """Whether the request uploads a help request's image."""
    return scope.get("method") == "PUT" and str(scope["path"]).endswith("/image")


async def _refuse(
    scope: Scope, receive: Receive, send: Send, status: int, detail: str, code: str | None = None
) -> None:
    code = code or ("payload_too_large" if status == 413 else "bad_request")
    response = problem_response(
        Request(scope), status=status, code=code, detail=detail, headers={"Connection": "close"}
    )
    await response(scope, receive, send)


class BodyLimitMiddleware:
    def __init__(self, app: ASGIApp, *, max_bytes: int, image_bytes: int | None = None) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.image_bytes = image_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        image = self.image_bytes is not None and is_image_upload(scope)
        limit = self.image_bytes if image and self.image_bytes is not None else self.max_bytes
        for name, value in scope["headers"]:
            if name != b"content-length":
                continue
            if not value.isdigit():
                await _refuse(scope, receive, send, 400, "Content-Length is not a whole number")
                return
            if int(value) > limit:
                refusal = BodyTooLarge(limit, image=image)
                await _refuse(scope, receive, send, 413, refusal.detail, refusal.code)
                return
            break
        received = 0

        async def limited() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge(limit, image=image)
            return message

        await self.app(scope, limited, send)
