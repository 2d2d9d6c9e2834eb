"""The application factory: ``create_app(settings)``; uvicorn workers use :func:`app_from_env`."""

from __future__ import annotations

import asyncio
import gc
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import APIRouter, FastAPI
from fastapi.routing import APIRoute
from fastapi.telemetry import TelemetryConfig
from fastapi_offline import FastAPIOffline

from hula_service import __version__
from hula_service.service.access import AccessMiddleware
from hula_service.service.auth import SECURITY, SECURITY_SCHEMES, ApiKeyMiddleware
from hula_service.service.bodies import body_schemas
from hula_service.service.bodylimit import BodyLimitMiddleware
from hula_service.service.db import SessionStore
from hula_service.service.deps import Service
from hula_service.service.metrics import Metrics
from hula_service.service.problems import PROBLEM_JSON, install_problem_handlers, phrase
from hula_service.service.registry import Registry, load_registry
from hula_service.service.routers import health, policies, sessions
from hula_service.service.settings import Settings
from hula_service.service.writer import Storage

DESCRIPTION = """\
Decisions of trained HULA policies for robots that may ask a human expert for help.

A **session** holds a budget of expert calls and a variance threshold (or a target number of
calls per episode, which the service turns into a threshold). Each step answers `act` with the
policy's move, or `ask` while budget is left and the variance is at or above the threshold.
A step carries its index: sending the same index and observation again is a safe retry.

Errors are `application/problem+json` (RFC 9457) with a stable `code`.
"""


DOCS_URL = "/docs"
DOCS_STATIC_URL = "/docs/static"
"""Swagger UI's script, stylesheet and icon, served from the installed ``fastapi-offline``
package (MIT; Swagger UI 5): the docs work without internet access, where FastAPI's default
takes them from a CDN. (``swagger-ui-bundle`` ships Swagger UI 4, which cannot render the
OpenAPI 3.1 schema FastAPI writes.)"""
SWAGGER_UI_PARAMETERS: dict[str, Any] = {"validatorUrl": None}
"""No badge from the public validator: the page asks nothing of any other host."""

_NO_TELEMETRY: TelemetryConfig = {"tracing": False, "metrics": False, "logs": False}
"""Off, FastAPI skips OpenTelemetry entirely; otherwise it looks up the providers per request."""


def create_app(settings: Settings | None = None, *, registry: Registry | None = None) -> FastAPI:
    """Build the service; loads the policies and opens the session database now."""
    settings = settings if settings is not None else Settings()
    registry = registry if registry is not None else load_registry(settings.policies_dir)
    keyring = settings.keyring()
    store = SessionStore(
        settings.database_path,
        busy_timeout_ms=settings.db_busy_timeout_ms,
        min_free_bytes=settings.db_min_free_bytes,
    )
    store.initialize()
    storage = Storage(store)
    metrics = Metrics()

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        # The storage check, the WAL checkpoints and the writer run in threads of their own.
        await asyncio.to_thread(
            store.start_background,
            settings.db_check_every_s,
            integrity_every_s=settings.db_integrity_check_s,
        )
        storage.start()
        yield
        await asyncio.to_thread(storage.close)
        store.close()

    # FastAPI with its documented self-hosted docs: get_swagger_ui_html on /docs with the
    # assets under DOCS_STATIC_URL. ReDoc stays off.
    app = FastAPIOffline(
        docs_url=DOCS_URL,
        redoc_url=None,
        static_url=DOCS_STATIC_URL,
        title="HULA service",
        version=__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
        swagger_ui_parameters=SWAGGER_UI_PARAMETERS,
        telemetry=None if settings.opentelemetry else _NO_TELEMETRY,
    )
    app.state.service = Service(
        settings=settings,
        registry=registry,
        store=store,
        metrics=metrics,
        storage=storage,
        keyring=keyring,
    )
    install_problem_handlers(app)

    mount(app, health.router)
    mount(app, policies.router, prefix="/v1")
    mount(app, sessions.router, prefix="/v1")

    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    app.add_middleware(ApiKeyMiddleware, keyring=keyring)
    app.add_middleware(AccessMiddleware, metrics=metrics)  # added last: outermost
    _tidy_openapi(app)
    return app


_ROUTE_OPTIONS = (
    "response_model",
    "status_code",
    "tags",
    "dependencies",
    "summary",
    "description",
    "response_description",
    "responses",
    "deprecated",
    "operation_id",
    "response_model_include",
    "response_model_exclude",
    "response_model_by_alias",
    "response_model_exclude_unset",
    "response_model_exclude_defaults",
    "response_model_exclude_none",
    "include_in_schema",
    "response_class",
    "name",
    "callbacks",
    "openapi_extra",
)


def _operation_id(route: APIRoute) -> str:
    return route.name  # the handler's name: create_session, post_step, decide, ...


def mount(app: FastAPI, router: APIRouter, *, prefix: str = "") -> None:
    """Add a router's routes to the app itself, as ``include_router`` used to.

    ``include_router`` now keeps the router nested, and matching through it costs about 40 µs
    a request here (a tenth of a decision). The routes are the same, options and all; their
    OpenAPI operation ids are the handlers' names.
    """
    for route in router.routes:
        if not isinstance(route, APIRoute):
            raise TypeError(f"cannot mount {route!r}: only API routes are supported")
        options = {name: getattr(route, name) for name in _ROUTE_OPTIONS}
        options["generate_unique_id_function"] = _operation_id
        app.router.add_api_route(
            prefix + route.path, route.endpoint, methods=sorted(route.methods or ()), **options
        )


def _tidy_openapi(app: FastAPI) -> None:
    """Errors as ``application/problem+json`` with the Problem schema; API keys on /v1.

    Every /v1 operation can answer 401, and every one with a body 400 (unreadable) and 413.
    """
    build = app.openapi
    problem = {PROBLEM_JSON: {"schema": {"$ref": "#/components/schemas/Problem"}}}

    def is_problem(response: dict[str, Any]) -> bool:
        refs = [c.get("schema", {}).get("$ref", "") for c in response.get("content", {}).values()]
        return any(r.endswith(("/Problem", "/HTTPValidationError")) for r in refs)

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = build()
        for route, item in schema.get("paths", {}).items():
            for op in item.values():
                responses = op.setdefault("responses", {})
                implied = ["401"] if route.startswith("/v1/") else []
                if route.startswith("/v1/"):
                    op["security"] = SECURITY
                if "requestBody" in op:
                    implied += ["400", "413"]
                for status in implied:
                    responses.setdefault(status, {"description": phrase(int(status))})
                for status, response in responses.items():
                    if status in implied or (
                        status.isdigit() and int(status) >= 400 and is_problem(response)
                    ):
                        response["content"] = problem
        components = schema.setdefault("components", {})
        components["securitySchemes"] = SECURITY_SCHEMES
        for name, body in body_schemas().items():
            components.setdefault("schemas", {}).setdefault(name, body)
        for unused in ("HTTPValidationError", "ValidationError"):
            schema["components"].get("schemas", {}).pop(unused, None)
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def app_from_env() -> FastAPI:
    """The factory ``hula serve`` gives uvicorn: settings from ``HULA_`` variables."""
    settings = Settings()
    refusal = settings.exposure_error()
    if refusal is not None:
        raise RuntimeError(refusal)
    app = create_app(settings)
    # What start-up made (torch, the policies, the app) lives as long as the process. Left to
    # the collector, each full collection walks those ~200k objects: ~75 ms, mid-request.
    gc.collect()
    gc.freeze()
    return app
