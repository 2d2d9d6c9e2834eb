"""The application factory: ``create_app(settings)``; uvicorn workers use :func:`app_from_env`."""

from __future__ import annotations

import asyncio
import gc
import os
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import numpy as np
from fastapi import FastAPI
from fastapi.routing import APIRoute
from fastapi.telemetry import TelemetryConfig
from fastapi_offline import FastAPIOffline
from uvicorn.middleware.proxy_headers import ProxyHeadersMiddleware

from hula_envs.cells import OUTSIDE_CODE, WINDOW_CODES
from hula_service import __version__
from hula_service.api.deps import Service
from hula_service.api.errors import phrase
from hula_service.api.experts.helpdesk import settling
from hula_service.api.experts.notify import Changes
from hula_service.api.http import connections
from hula_service.api.http.access import AccessMiddleware
from hula_service.api.http.bodies import body_schemas
from hula_service.api.http.bodylimit import BodyLimitMiddleware
from hula_service.api.http.deadlines import DeadlineMiddleware
from hula_service.api.http.deadlines import configure as configure_deadline
from hula_service.api.http.headers import SecurityHeadersMiddleware
from hula_service.api.http.problems import PROBLEM_JSON, install_problem_handlers
from hula_service.api.metrics import Metrics
from hula_service.api.registry import PolicyFolder, Registry, load_registry, watching
from hula_service.api.retention import purging
from hula_service.api.routers import console, experts, health, images, policies, sessions, stream
from hula_service.api.security.auth import (
    SECURITY,
    SECURITY_SCHEMES,
    ApiKeyMiddleware,
    LoopbackHostMiddleware,
)
from hula_service.api.security.limits import DecideRateLimit, Limits
from hula_service.api.security.origins import OriginMiddleware
from hula_service.api.settings import Settings
from hula_service.api.store.factory import open_store
from hula_service.api.store.writer import Storage
from hula_service.policies.policy import Policy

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


def create_app(
    settings: Settings | None = None,
    *,
    registry: Registry | None = None,
    loopback_hosts: bool = False,
) -> FastAPI:
    """Build the service; loads the policies and opens the session database now.

    ``loopback_hosts``: answer only requests whose ``Host`` is a loopback name (400 otherwise),
    as :func:`app_from_env` does without keys.
    """
    settings = settings if settings is not None else Settings()
    folder = None  # the policies folder, watched: only where this app loaded it
    if registry is None and settings.policies_dir is not None:
        folder = PolicyFolder.load(settings.policies_dir, allow_unlearned=settings.allow_unlearned)
        registry = folder.registry
    elif registry is None:
        registry = load_registry(None, allow_unlearned=settings.allow_unlearned)
    keyring = settings.keyring()
    store = open_store(
        settings,
        limits=Limits(
            max_open_sessions_per_key=settings.max_open_sessions_per_key,
            max_steps_per_session=settings.max_steps_per_session,
            rate_per_s=settings.rate_limit_per_s,
            burst=settings.rate_limit_burst,
            session_ttl_s=settings.session_ttl_s,
        ),
    )
    store.initialize()
    service = Service(
        settings=settings,
        registry=registry,
        store=store,
        metrics=Metrics(),
        storage=Storage(store),
        keyring=keyring,
        help_changes=Changes(),
    )

    @asynccontextmanager
    async def lifespan(running: FastAPI) -> AsyncIterator[None]:
        # The storage check, the WAL checkpoints and the writer run in threads of their own.
        await asyncio.to_thread(
            store.start_background,
            settings.db_check_every_s,
            integrity_every_s=settings.db_integrity_check_s,
        )
        service.storage.start()
        async with (
            purging(store, older_than_days=settings.retention_days, every_s=settings.purge_every_s),
            settling(service),
            watching(folder, every_s=settings.policies_check_s),
        ):
            yield
        await asyncio.to_thread(service.storage.close)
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
    app.state.service = service
    app.state.policy_folder = folder  # None: the policies are not watched
    install_problem_handlers(app)

    # Matched in this order, and each router passed over costs a request tens of microseconds
    # (FastAPI matches an included router's routes one by one): the robots' steps and decisions
    # first, the rest after them, the probes that a load balancer sends every few seconds last.
    routers = (
        (sessions.router, "/v1"),
        (policies.router, "/v1"),
        (stream.router, "/v1"),
        (experts.router, "/v1"),
        (images.router, "/v1"),
        (console.router, ""),
        (health.router, ""),
    )
    for router, prefix in routers:
        # operation ids are the handlers' names: create_session, post_step, decide, ...
        app.include_router(router, prefix=prefix, generate_unique_id_function=_operation_id)

    app.add_middleware(
        BodyLimitMiddleware,
        max_bytes=settings.max_body_bytes,
        image_bytes=settings.max_image_bytes,
    )
    app.add_middleware(  # inside the API key middleware: it reads the caller's identity
        DecideRateLimit,
        rate_per_s=settings.rate_limit_per_s,
        burst=settings.rate_limit_burst,
        workers=settings.workers,
    )
    app.add_middleware(ApiKeyMiddleware, keyring=keyring, also=guarded_paths(settings))
    # Streams opened by other sites' pages: refused at the handshake (no browser rule does).
    app.add_middleware(OriginMiddleware, allowed=settings.allowed_origins)
    if loopback_hosts:
        app.add_middleware(LoopbackHostMiddleware)
    # no-store and nosniff on every HTTP answer, the refusals of the middleware inside included
    app.add_middleware(SecurityHeadersMiddleware, cacheable=(DOCS_STATIC_URL + "/",))
    app.add_middleware(AccessMiddleware, metrics=service.metrics)  # added last: outermost
    _tidy_openapi(app, keys=bool(keyring), loopback_hosts=loopback_hosts)
    return app


def _operation_id(route: APIRoute) -> str:
    return route.name  # the handler's name: create_session, post_step, decide, ...


def guarded_paths(settings: Settings) -> tuple[str, ...]:
    """The paths outside /v1 that need a key when there are keys (``HULA_PUBLIC_*``)."""
    paths: tuple[str, ...] = () if settings.public_metrics else ("/metrics",)
    if not settings.public_docs:
        paths += (DOCS_URL, DOCS_URL + "/", "/openapi.json")
    return paths


def _session_links(id_at: str, index_at: str | None = None) -> dict[str, Any]:
    """OpenAPI links to the operations on a session, its id at ``id_at`` in the answer."""
    links: dict[str, Any] = {}
    for name, operation in (
        ("GetSession", "get_session"),
        ("PostStep", "post_step"),
        ("ReportExpert", "report_expert"),
        ("EndSession", "end_session"),
    ):
        parameters = {"session_id": id_at}
        if operation == "report_expert" and index_at is not None:
            parameters["index"] = index_at
        links[name] = {"operationId": operation, "parameters": parameters}
    return links


LINKS: dict[str, dict[str, dict[str, Any]]] = {
    "create_session": {"201": _session_links("$response.body#/id")},
    "post_step": {"200": _session_links("$response.body#/session_id", "$response.body#/index")},
    "list_policies": {
        "200": {
            "GetPolicy": {
                "operationId": "get_policy",
                "parameters": {"name": "$response.body#/policies/0/name"},
            },
            "Decide": {
                "operationId": "decide",
                "parameters": {"name": "$response.body#/policies/0/name"},
            },
        }
    },
}
"""What follows from an answer (OpenAPI links), by operation id and status."""


def _policy_rules(registry: Registry) -> dict[str, Any]:
    """Which policy names a session may name, and what each kind of policy needs."""
    hula = [n for n, s in registry.items() if s.policy.algo != "penalty"]
    penalty = [n for n, s in registry.items() if s.policy.algo == "penalty"]
    branches: list[dict[str, Any]] = []
    if hula:  # a threshold or a target number of calls
        branches.append(
            {
                "properties": {"policy": {"enum": hula}},
                "anyOf": [
                    {"required": ["threshold"], "properties": {"threshold": {"type": "number"}}},
                    {
                        "required": ["target_calls"],
                        "properties": {"target_calls": {"type": "number"}},
                    },
                ],
            }
        )
    if penalty:  # neither
        none = {"type": "null"}
        branches.append(
            {"properties": {"policy": {"enum": penalty}, "threshold": none, "target_calls": none}}
        )
    return {"anyOf": branches} if branches else {}


def _observation_schemas(registry: Registry, max_batch: int) -> tuple[list[Any], list[Any]]:
    """The observations of the served policies, one and a batch: each shape, and a position's
    whole numbers within its map. Which one a request may send depends on the policy it names
    (in the path, or its session's), which a schema cannot tie to the body."""
    one: list[Any] = []
    for served in registry.values():
        if not isinstance(served.policy, Policy):  # an environment's: its stored space
            env_schema = served.decider.schema()
            if env_schema not in one:
                one.append(env_schema)
            continue
        world, kind = served.policy.world, served.policy.kind
        shape = list(world.observation_shape)
        schema: dict[str, Any]
        if world.observation == "position" and kind == "tabular":
            schema = {
                "type": "array",
                "prefixItems": [
                    {"type": "integer", "minimum": 0, "maximum": world.rows - 1},
                    {"type": "integer", "minimum": 0, "maximum": world.cols - 1},
                ],
                "items": False,
                "minItems": 2,
                "maxItems": 2,
            }
        else:
            schema = {"type": "number"}
            if world.observation == "window" and kind == "dqn":  # the cells' codes
                schema = {"type": "number", "enum": sorted({OUTSIDE_CODE, *WINDOW_CODES.values()})}
            for side in reversed(shape):
                schema = {"type": "array", "items": schema, "minItems": side, "maxItems": side}
        if schema not in one:
            one.append(schema)
    batch = [{"type": "array", "items": o, "maxItems": max_batch} for o in one]
    return one, batch


def _examples(registry: Registry) -> dict[str, list[dict[str, Any]]]:
    """An example of each request body, for a served policy (a HULA one where there is)."""
    if not registry:
        return {}
    served = next(
        (s for s in registry.values() if s.policy.algo != "penalty"), next(iter(registry.values()))
    )
    if isinstance(served.policy, Policy):
        observation = np.asarray(served.policy.world.observation_table[0], dtype=float).tolist()
    else:
        observation = served.decider.example()
    create: dict[str, Any] = {"policy": served.name, "budget": 10}
    if served.policy.algo != "penalty":
        create["target_calls"] = 1.0
    actions: list[dict[str, Any]] = [{"action": 1}]
    box = next((s.decider.box for s in registry.values() if s.decider.box is not None), None)
    if box is not None:  # a continuous policy's: a command (its safe one)
        actions.append({"action": box.safe.tolist()})
    return {
        "SessionCreate": [create],
        "StepRequest": [{"index": 0, "observation": observation}],
        "ExpertReport": actions,
        "HelpAnswer": actions,
        "SessionEnd": [{"episode_return": 0.9, "success": True, "steps": 12}],
        "DecideRequest": [{"observation": observation}, {"observations": [observation]}],
    }


def _action_schema(schema: dict[str, Any], registry: Registry) -> None:
    """An expert's action as the served policies take it: a move below the most moves of a
    discrete one, a command of at most the most numbers of a continuous one; neither where no
    policy takes it."""
    moves = [s.policy.n_moves for s in registry.values() if s.decider.box is None]
    sizes = [s.decider.box.size for s in registry.values() if s.decider.box is not None]
    move, command = schema.pop("oneOf")
    branches = []
    if moves:
        branches.append({**move, "maximum": max(moves) - 1})
    if sizes:
        branches.append({**command, "maxItems": max(sizes)})
    schema["oneOf"] = branches


def _tidy_openapi(app: FastAPI, *, keys: bool, loopback_hosts: bool) -> None:
    """Errors as ``application/problem+json`` with the Problem schema; API keys where needed.

    With keys, every /v1 operation can answer 401 (and so can /metrics, /docs unless public);
    without, the schema has no security scheme (``components.securitySchemes`` absent) and no
    operation declares one, and with ``loopback_hosts`` each can answer 400
    (a Host that is not loopback). Every operation with a body can answer 400 (unreadable)
    and 413. The served policies' names are the ``enum`` of the policy parameters; the request
    bodies have examples, and the session operations OpenAPI links.
    """
    build = app.openapi
    problem = {PROBLEM_JSON: {"schema": {"$ref": "#/components/schemas/Problem"}}}
    service: Service = app.state.service
    guarded = guarded_paths(service.settings) if keys else ()
    built_for = [-1]  # the registry's version the cached schema describes

    def is_problem(response: dict[str, Any]) -> bool:
        refs = [c.get("schema", {}).get("$ref", "") for c in response.get("content", {}).values()]
        return any(r.endswith(("/Problem", "/HTTPValidationError")) for r in refs)

    def openapi() -> dict[str, Any]:
        # Built again once the policies served change (a reload): their names, observations.
        registry = service.registry.snapshot()
        if app.openapi_schema is not None and built_for[0] == registry.version:
            return app.openapi_schema
        app.openapi_schema = None  # else FastAPI's own build answers its cached one
        names = list(registry)
        example_policy = _examples(registry).get("SessionCreate", [{}])[0].get("policy")
        schema = build()
        for route, item in schema.get("paths", {}).items():
            secured = keys and (route.startswith("/v1/") or route in guarded)
            for op in item.values():
                responses = op.setdefault("responses", {})
                implied = ["401"] if secured else []
                if secured:
                    op["security"] = SECURITY
                else:
                    for status in ("401", "403"):  # the caller is the local admin
                        responses.pop(status, None)
                if loopback_hosts:
                    implied.append("400")
                if "requestBody" in op:
                    implied += ["400", "413"]
                for status in implied:
                    responses.setdefault(status, {"description": phrase(int(status))})
                for status, response in responses.items():
                    if status in implied or (
                        status.isdigit() and int(status) >= 400 and is_problem(response)
                    ):
                        response["content"] = problem
                for status, links in LINKS.get(op.get("operationId", ""), {}).items():
                    if status in responses:
                        responses[status]["links"] = links
                for parameter in op.get("parameters", ()):
                    policy = route.startswith("/v1/policies/") and parameter["name"] == "name"
                    if policy and names:
                        parameter["schema"]["enum"] = names
                        parameter["example"] = example_policy
        components = schema.setdefault("components", {})
        if keys:  # without keys no scheme at all: /docs then shows no Authorize button
            components["securitySchemes"] = SECURITY_SCHEMES
        else:
            components.pop("securitySchemes", None)
        bodies = components.setdefault("schemas", {})
        for name, body in body_schemas().items():
            bodies.setdefault(name, body)
        for name, examples in _examples(registry).items():
            if name in bodies:
                bodies[name]["examples"] = examples
        if registry:
            one, batch = _observation_schemas(registry, service.settings.max_batch)
            null = {"type": "null"}
            bodies["StepRequest"]["properties"]["observation"]["anyOf"] = one
            decide = bodies["DecideRequest"]["properties"]
            decide["observation"]["anyOf"] = [*one, null]
            decide["observations"]["anyOf"] = [*batch, null]
            for name in ("ExpertReport", "HelpAnswer"):  # each policy then checks its own
                if name in bodies:
                    _action_schema(bodies[name]["properties"]["action"], registry)
        if "SessionCreate" in bodies:
            create = bodies["SessionCreate"]
            if names:
                create["properties"]["policy"]["enum"] = names
            create.update(_policy_rules(registry))
        for unused in ("HTTPValidationError", "ValidationError"):
            bodies.pop(unused, None)
        app.openapi_schema = schema
        built_for[0] = registry.version
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def app_from_env() -> FastAPI:
    """The factory ``hula serve`` gives uvicorn: settings from ``HULA_`` variables.

    Outermost, the request deadline (:mod:`hula_service.api.http.deadlines`), which finds a
    connection by the addresses uvicorn gives; inside it uvicorn's proxy headers (trusting
    ``FORWARDED_ALLOW_IPS``, by default loopback, as uvicorn does), which may rewrite them.
    """
    settings = Settings()
    refusal = settings.exposure_error()
    if refusal is not None:
        raise RuntimeError(refusal)
    configure_deadline(settings.timeout_request_s)
    connections.configure(
        settings.max_connections_per_client, worker_limit=settings.limit_concurrency
    )
    app = create_app(settings, loopback_hosts=not settings.keyring())
    trusted = os.environ.get("FORWARDED_ALLOW_IPS", "127.0.0.1,::1")
    app.add_middleware(ProxyHeadersMiddleware, trusted_hosts=trusted)
    app.add_middleware(DeadlineMiddleware)  # added last: outermost
    # What start-up made (torch, the policies, the app) lives as long as the process. Left to
    # the collector, each full collection walks those ~200k objects: ~75 ms, mid-request.
    gc.collect()
    gc.freeze()
    return app
