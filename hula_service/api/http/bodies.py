"""JSON request bodies, parsed and validated by pydantic-core in one go.

FastAPI would read a body with ``json.loads``, parse its Content-Type with ``email.message`` and
validate the Python objects through its parameter machinery: about 35 µs a request here, more
than a decision takes. ``model_validate_json`` makes the same checks in a few µs. This is
FastAPI's documented pattern for bodies it does not read itself: a route takes the ``Request``,
declares its body with ``openapi_extra=json_body(Model)`` (so the OpenAPI schema is the same),
and calls :func:`read_json`, whose validation errors are the usual 422 problems under ``body``.
Every route with a body reads it this way, so all of them answer a non-JSON body alike (415).

Before the body is parsed its bytes are counted: a valid body has no more object members than
its model has fields (a few more are let through to be named as errors) and no more commas than
numbers its observations can hold (the policy's shape and ``HULA_MAX_BATCH``), since none of
the strings a request may hold contains ``:`` or ``,``. A 1 MB body of 200000 bad items is
refused there in well under a millisecond, where validating it item by item took seconds.
"""

from __future__ import annotations

from typing import Any, TypeVar

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError
from pydantic.json_schema import models_json_schema
from starlette.requests import HTTPConnection

from hula_service.api.errors import UnsupportedMediaType
from hula_service.api.models import STATIC_LIMITS, BodyLimits, RequestBody

M = TypeVar("M", bound=BaseModel)
REF_TEMPLATE = "#/components/schemas/{model}"
_documented: dict[str, type[BaseModel]] = {}


def json_body(model: type[BaseModel]) -> dict[str, Any]:
    """A route's ``openapi_extra``: the request body is ``model`` as JSON, required."""
    _documented[model.__name__] = model
    schema = {"$ref": REF_TEMPLATE.format(model=model.__name__)}
    return {"requestBody": {"required": True, "content": {"application/json": {"schema": schema}}}}


def body_schemas() -> dict[str, Any]:
    """The component schemas of every model declared through :func:`json_body`."""
    if not _documented:
        return {}
    _, top = models_json_schema(
        [(m, "validation") for m in _documented.values()], ref_template=REF_TEMPLATE
    )
    schemas: dict[str, Any] = top.get("$defs", {})
    return schemas


def is_json(content_type: str | None) -> bool:
    """``application/json`` or ``application/*+json``, parameters (charset) aside."""
    if not content_type:
        return False
    media = content_type.partition(";")[0].strip().lower()
    return media == "application/json" or (
        media.startswith("application/") and media.endswith("+json")
    )


def served_limits(conn: HTTPConnection) -> BodyLimits:
    """The limits of any body this service takes: the served policies' largest observation."""
    service = getattr(conn.app.state, "service", None)
    if service is None:
        return STATIC_LIMITS
    return BodyLimits(
        observation_numbers=service.registry.observation_numbers,
        max_batch=service.settings.max_batch,
    )


def _too_long(msg: str) -> RequestValidationError:
    return RequestValidationError([{"loc": ("body",), "msg": msg, "type": "too_long"}])


def check_size(raw: bytes, model: type[RequestBody], limits: BodyLimits) -> None:
    """Refuse (422) a body with more members or values than any valid one (see the module)."""
    members, most = raw.count(b":"), model.max_members()
    if members > most:
        raise _too_long(
            f"{members} ':' separators, at most {most}: the body has too many fields "
            f"({model.__name__} has {len(model.model_fields)})"
        )
    values, most = raw.count(b","), model.max_values(limits)
    if values > most:
        batch = f", at most {limits.max_batch} of them" if model.batched else ""
        raise _too_long(
            f"{values} ',' separators, at most {most}: the body holds more values than a "
            f"{model.__name__} can (observations of {limits.served} hold at most "
            f"{limits.observation_numbers} numbers{batch})"
        )


async def read_json(request: Request, model: type[M], limits: BodyLimits | None = None) -> M:
    """The request's body validated as ``model``; 415 unless it is sent as JSON, else 422.

    A :class:`RequestBody`'s size is checked first, under ``limits`` (by default: any served
    policy's observation, ``HULA_MAX_BATCH``).
    """
    if not is_json(request.headers.get("content-type")):
        raise UnsupportedMediaType("send the body as JSON, with 'Content-Type: application/json'")
    raw = await request.body()
    return parse_json(raw, model, served_limits(request) if limits is None else limits)


def parse_json(raw: bytes, model: type[M], limits: BodyLimits) -> M:
    """``raw`` validated as ``model`` (a body, or a stream's message), sized first; raises
    :class:`RequestValidationError` with the fields' locations under ``body``."""
    if issubclass(model, RequestBody):
        check_size(raw, model, limits)
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:
        errors = [{**e, "loc": ("body", *e["loc"])} for e in exc.errors(include_url=False)]
        raise RequestValidationError(errors, body=raw) from None
