"""JSON request bodies, parsed and validated by pydantic-core in one go.

FastAPI would read a body with ``json.loads``, parse its Content-Type with ``email.message`` and
validate the Python objects through its parameter machinery: about 35 µs a request here, more
than a decision takes. ``model_validate_json`` makes the same checks in a few µs. This is
FastAPI's documented pattern for bodies it does not read itself: a route takes the ``Request``,
declares its body with ``openapi_extra=json_body(Model)`` (so the OpenAPI schema is the same),
and calls :func:`read_json`, whose validation errors are the usual 422 problems under ``body``.
Every route with a body reads it this way, so all of them answer a non-JSON body alike (415).
"""

from __future__ import annotations

from typing import Any, TypeVar

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError
from pydantic.json_schema import models_json_schema

from hula_service.service.errors import UnsupportedMediaType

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


async def read_json(request: Request, model: type[M]) -> M:
    """The request's body validated as ``model``; 415 unless it is sent as JSON, else 422."""
    if not is_json(request.headers.get("content-type")):
        raise UnsupportedMediaType("send the body as JSON, with 'Content-Type: application/json'")
    raw = await request.body()
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:
        errors = [{**e, "loc": ("body", *e["loc"])} for e in exc.errors(include_url=False)]
        raise RequestValidationError(errors, body=raw) from None
