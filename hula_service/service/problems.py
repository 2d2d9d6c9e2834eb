"""RFC 9457 problem details: every error the service answers is ``application/problem+json``."""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping, Sequence
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from hula_service.service.errors import ServiceError

PROBLEM_JSON = "application/problem+json"
log = logging.getLogger("hula.service")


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
    errors: list[ErrorDetail] | None = None


def problem_response(
    request: Request | None,
    *,
    status: int,
    code: str,
    detail: str,
    title: str | None = None,
    errors: Sequence[dict[str, Any]] | None = None,
    headers: Mapping[str, str] | None = None,
) -> JSONResponse:
    body: dict[str, Any] = {
        "type": "about:blank",
        "title": title or phrase(status),
        "status": status,
        "detail": detail,
        "code": code,
    }
    if request is not None:
        body["instance"] = request.url.path
        rid = request.scope.get("state", {}).get("request_id")
        if rid:
            body["request_id"] = rid
    if errors is not None:
        body["errors"] = [
            {
                "loc": list(e.get("loc", ())),
                "msg": str(e.get("msg", "")),
                "type": str(e.get("type", "")),
            }
            for e in errors
        ]
    return JSONResponse(body, status_code=status, headers=headers, media_type=PROBLEM_JSON)


_PHRASES = {413: "Content Too Large", 422: "Unprocessable Content"}  # RFC 9110 names


def phrase(status: int) -> str:
    if status in _PHRASES:
        return _PHRASES[status]
    try:
        return HTTPStatus(status).phrase
    except ValueError:
        return "Error"


def _slug(status: int) -> str:
    return phrase(status).lower().replace(" ", "_").replace("-", "_")


async def _service_error(request: Request, exc: Exception) -> JSONResponse:
    if not isinstance(exc, ServiceError):  # pragma: no cover - registered for ServiceError only
        raise exc
    return problem_response(
        request,
        status=exc.status,
        code=exc.code,
        detail=exc.detail,
        title=exc.title,
        errors=exc.errors,
        headers=exc.headers,
    )


async def _http_error(request: Request, exc: Exception) -> JSONResponse:
    if not isinstance(exc, StarletteHTTPException):  # pragma: no cover
        raise exc
    detail = exc.detail if isinstance(exc.detail, str) else phrase(exc.status_code)
    code = getattr(exc, "code", None) or _slug(exc.status_code)
    return problem_response(
        request, status=exc.status_code, code=code, detail=detail, headers=exc.headers
    )


def _location(loc: Sequence[Any]) -> str:
    return ".".join(str(part) for part in loc) or "request"


_UNION_TAG = re.compile(r"^\d+-d$")  # see models._nested


def _readable(error: dict[str, Any]) -> dict[str, Any]:
    loc = [p for p in error.get("loc", ()) if not (isinstance(p, str) and _UNION_TAG.match(p))]
    msg, kind = str(error.get("msg", "")), error.get("type", "")
    if kind == "json_invalid":  # FastAPI puts the character offset into loc, pydantic the line
        reason = (error.get("ctx") or {}).get("error", msg)
        where = f" at character {loc[1]}" if len(loc) > 1 else ""
        loc, msg = ["body"], f"invalid JSON{where}: {reason}"
    return {"loc": loc, "msg": msg, "type": kind}


async def _validation_error(request: Request, exc: Exception) -> JSONResponse:
    if not isinstance(exc, RequestValidationError):  # pragma: no cover
        raise exc
    errors = [_readable(e) for e in exc.errors()]
    first = errors[0] if errors else {"loc": [], "msg": "invalid request"}
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return problem_response(
        request,
        status=422,
        code="validation_failed",
        detail=f"{_location(first['loc'])}: {first['msg']}{more}",
        errors=errors,
    )


async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
    log.error("unhandled error", exc_info=exc)
    return problem_response(
        request, status=500, code="internal_error", detail="the service failed to answer"
    )


def install_problem_handlers(app: FastAPI) -> None:
    app.add_exception_handler(ServiceError, _service_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(Exception, _unexpected)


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
