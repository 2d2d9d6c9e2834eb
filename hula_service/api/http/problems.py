"""RFC 9457 problem details: every error the service answers is ``application/problem+json``."""

from __future__ import annotations

import logging
import re
import sqlite3
from collections.abc import Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect, HTTPConnection
from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from starlette.websockets import WebSocketClose

from hula_service.api.errors import ServiceError, Unavailable, ValidationFailed, phrase
from hula_service.api.store.health import RETRY_AFTER_S, storage_kind

PROBLEM_JSON = "application/problem+json"
MAX_LISTED_ERRORS = 20
"""The most validation errors a 422 lists; its detail counts the rest."""
log = logging.getLogger("hula.service")
WEBSOCKET_DENIAL = "websocket.http.response"
"""The ASGI extension that lets a WebSocket handshake be refused with an HTTP answer."""
POLICY_VIOLATION = 1008
"""The WebSocket close code of a handshake refused where the server has no denial answers."""


class ErrorDetail(BaseModel):
    """One reason a request was refused: where in the request, and why."""

    loc: list[str | int] = Field(description="Path to the field, e.g. ['body', 'observation', 0]")
    msg: str
    type: str


class Problem(BaseModel):
    """An error answer (RFC 9457) with a machine-readable ``code``."""

    type: str = "about:blank"
    title: str
    status: int
    detail: str
    code: str = Field(description="Stable error code, e.g. 'unknown_session' or 'step_conflict'")
    instance: str | None = Field(None, description="The request path")
    request_id: str | None = None
    errors: list[ErrorDetail] | None = Field(
        None, description=f"Why, field by field: the first {MAX_LISTED_ERRORS} reasons"
    )


def problem_response(
    request: HTTPConnection | None,
    *,
    status: int,
    code: str,
    detail: str,
    title: str | None = None,
    headers: Mapping[str, str] | None = None,
) -> JSONResponse:
    """An answer of problem details that no :class:`ServiceError` stands for."""
    return _answer(request, problem_body(status, code, detail, title=title), status, headers)


def error_response(request: HTTPConnection | None, exc: ServiceError) -> JSONResponse:
    """``exc`` answered as problem details, with its headers."""
    return _answer(request, problem_of(exc), exc.status, exc.headers)


def _answer(
    request: HTTPConnection | None,
    body: dict[str, Any],
    status: int,
    headers: Mapping[str, str] | None,
) -> JSONResponse:
    if request is not None:
        body["instance"] = request.url.path
        rid = request.scope.get("state", {}).get("request_id")
        if rid:
            body["request_id"] = rid
    return JSONResponse(body, status_code=status, headers=headers, media_type=PROBLEM_JSON)


async def refuse(scope: Scope, receive: Receive, send: Send, response: Response) -> None:
    """Answer a request, or refuse a WebSocket handshake, with ``response``, from a middleware.

    Starlette sends a response on a WebSocket scope as the handshake's denial (the
    ``websocket.http.response`` extension); where the server has no such extension, the
    handshake is closed before it is accepted (1008, policy violation), which it answers 403.
    """
    if scope["type"] == "websocket" and WEBSOCKET_DENIAL not in scope.get("extensions", {}):
        await WebSocketClose(code=POLICY_VIOLATION)(scope, receive, send)
        return
    await response(scope, receive, send)


def problem_of(exc: ServiceError) -> dict[str, Any]:
    """The problem details of ``exc``, as an answer or a WebSocket's message carries them."""
    body = {**(exc.extra or {}), **problem_body(exc.status, exc.code, exc.detail, title=exc.title)}
    if exc.errors is not None:
        body["errors"] = [
            {
                "loc": list(e.get("loc", ())),
                "msg": str(e.get("msg", "")),
                "type": str(e.get("type", "")),
            }
            for e in exc.errors
        ]
    return body


def problem_body(
    status: int, code: str, detail: str, *, title: str | None = None
) -> dict[str, Any]:
    """The members every problem has (the title: the status's phrase, unless given)."""
    return {
        "type": "about:blank",
        "title": title or phrase(status),
        "status": status,
        "detail": detail,
        "code": code,
    }


def _slug(status: int) -> str:
    return phrase(status).lower().replace(" ", "_").replace("-", "_")


async def _service_error(request: Request, exc: Exception) -> JSONResponse:
    if not isinstance(exc, ServiceError):  # pragma: no cover - registered for ServiceError only
        raise exc
    return error_response(request, exc)


async def _http_error(request: Request, exc: Exception) -> JSONResponse:
    if not isinstance(exc, StarletteHTTPException):  # pragma: no cover
        raise exc
    detail = exc.detail if isinstance(exc.detail, str) else phrase(exc.status_code)
    code = getattr(exc, "code", None) or _slug(exc.status_code)
    headers = exc.headers
    allowed = _allowed(request) if exc.status_code == 405 else None
    if allowed:
        headers = {**(headers or {}), "Allow": ", ".join(allowed)}
    return problem_response(
        request, status=exc.status_code, code=code, detail=detail, headers=headers
    )


def _allowed(request: Request) -> list[str]:
    """Every method the API documents at this path. Starlette's 405 names only the first
    route's methods, where one path has a route per method."""
    methods: set[str] = set()
    path, root = request.url.path, request.scope.get("root_path", "")
    if root and path.startswith(root):  # the schema's paths leave the mount point out
        path = path[len(root) :]
    for template, operations in request.app.openapi().get("paths", {}).items():
        if re.fullmatch(re.sub(r"\\{[^/]+?\\}", "[^/]+", re.escape(template)), path):
            methods |= {m.upper() for m in operations}
    if "GET" in methods:
        methods.add("HEAD")  # as Starlette answers HEAD wherever GET is
    return sorted(methods)


def _location(loc: Sequence[Any]) -> str:
    return ".".join(str(part) for part in loc) or "request"


_UNION_TAG = re.compile(r"^(\d+-d|as-move|as-command)$")  # models._nested's, models.ActionIn's


def _readable(error: dict[str, Any]) -> dict[str, Any]:
    loc = [p for p in error.get("loc", ()) if not (isinstance(p, str) and _UNION_TAG.match(p))]
    msg, kind = str(error.get("msg", "")), error.get("type", "")
    if kind == "json_invalid":  # FastAPI puts the character offset into loc, pydantic the line
        reason = (error.get("ctx") or {}).get("error", msg)
        where = f" at character {loc[1]}" if len(loc) > 1 else ""
        loc, msg = ["body"], f"invalid JSON{where}: {reason}"
    return {"loc": loc, "msg": msg, "type": kind}


def validation_failed(exc: RequestValidationError) -> ServiceError:
    """A request's validation errors as one 422 ``validation_failed`` problem: the first
    error in the detail, and at most :data:`MAX_LISTED_ERRORS` listed."""
    found = exc.errors()
    errors = [_readable(e) for e in found[:MAX_LISTED_ERRORS]]
    first = errors[0] if errors else {"loc": [], "msg": "invalid request"}
    more = ""
    if len(found) > MAX_LISTED_ERRORS:
        more = f" (and {len(found) - 1} more; {len(found) - MAX_LISTED_ERRORS} not listed)"
    elif len(found) > 1:
        more = f" (and {len(found) - 1} more)"
    return ValidationFailed(f"{_location(first['loc'])}: {first['msg']}{more}", errors=errors)


async def _validation_error(request: Request, exc: Exception) -> JSONResponse:
    if not isinstance(exc, RequestValidationError):  # pragma: no cover
        raise exc
    return await _service_error(request, validation_failed(exc))


async def _storage_error(request: Request, exc: Exception) -> JSONResponse:
    """A SQLite error that escaped the store: storage trouble is 503, never 500."""
    if not isinstance(exc, sqlite3.Error):  # pragma: no cover
        raise exc
    kind = storage_kind(exc)
    if kind is None:
        return await _unexpected(request, exc)
    log.error("session database error", exc_info=exc)
    answer = Unavailable(
        f"the session database failed ({kind}); try again", retry_after_s=RETRY_AFTER_S[kind]
    )
    return await _service_error(request, answer)


async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
    log.error("unhandled error", exc_info=exc)
    return problem_response(
        request, status=500, code="internal_error", detail="the service failed to answer"
    )


async def _server_error(request: Request, exc: Exception) -> JSONResponse:
    """The 500 of Starlette's ServerErrorMiddleware, which re-raises: uvicorn logs it.

    Only an exception from an outer middleware gets here (:class:`UnexpectedErrors` takes
    the rest); logging it here too would log its traceback twice.
    """
    return problem_response(
        request, status=500, code="internal_error", detail="the service failed to answer"
    )


class UnexpectedErrors:
    """Innermost middleware: an exception no handler took is a 500 problem, logged once here.

    An ``Exception`` handler runs in Starlette's ServerErrorMiddleware, which answers and then
    re-raises: uvicorn logged the same traceback a second time and closed the connection, so a
    client's next request on it failed as well. Here the exception is answered and ends. One
    raised after the answer has started is left to propagate (nothing more can be sent).
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def tracked(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, receive, tracked)
        except ClientDisconnect:
            # gone before its body was in (or cut off by the request deadline): no one to answer
            log.info("the client left before its request's body was in: %s", scope["path"])
        except Exception as exc:
            if started:
                raise
            response = await _unexpected(Request(scope), exc)
            await response(scope, receive, send)


def install_problem_handlers(app: FastAPI) -> None:
    """The problem handlers, and :class:`UnexpectedErrors` (call before adding middleware, so
    that it is the innermost)."""
    app.add_exception_handler(ServiceError, _service_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(sqlite3.Error, _storage_error)
    app.add_exception_handler(Exception, _server_error)
    app.add_middleware(UnexpectedErrors)


def problem_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries for the problem answers a route can give."""
    return {
        status: {
            "model": Problem,
            "description": phrase(status),
            "content": {PROBLEM_JSON: {"schema": {"$ref": "#/components/schemas/Problem"}}},
        }
        for status in statuses
    }
