"""Operations endpoints, open without a key: /healthz, /readyz (both also for ``HEAD``) and
/metrics, which needs an admin key where there are keys (another role's key answers 403),
unless ``HULA_PUBLIC_METRICS``; without keys (a loopback-only service) it is open.

``/readyz`` is ready when a write would succeed: the database file is still the one opened,
the disk has more than ``HULA_DB_MIN_FREE_BYTES`` free, and the latest write probe (every
``HULA_DB_CHECK_EVERY_S`` seconds, in a background thread) committed without waiting long for
the lock. It reads what the background check found, so it never waits for the database.
"""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse
from pydantic import Field

from hula_service.api.deps import Service, ServiceDep
from hula_service.api.errors import Forbidden
from hula_service.api.http.problems import problem_responses
from hula_service.api.models import Health, Readiness
from hula_service.api.security.auth import identity_of, log_forbidden

router = APIRouter(tags=["operations"])


class NotReady(Readiness):
    detail: str | None = Field(None, description="Why not: the database, or no policies")


@router.get("/healthz", response_model=Health, summary="The process is alive")
async def healthz() -> Health:
    return Health(status="ok")


@router.head(
    "/healthz",
    response_class=Response,
    responses={200: {"description": "The process is alive", "content": {}}},
    summary="The process is alive (no body)",
)
async def healthz_head() -> Response:
    return Response(status_code=200)


@router.get(
    "/readyz",
    response_model=Readiness,
    responses={503: {"model": NotReady, "description": "Not ready"}},
    summary="Policies are loaded and a write to the session database would succeed",
)
async def readyz(service: ServiceDep) -> Readiness | Response:
    body = await _readiness(service)
    if body.status == "ready":
        return Readiness(status="ready", policies=body.policies, database=True)
    return JSONResponse(body.model_dump(), status_code=503)


@router.head(
    "/readyz",
    response_class=Response,
    responses={
        200: {"description": "Ready", "content": {}},
        503: {"description": "Not ready", "content": {}},
    },
    summary="Ready, as GET /readyz says, without a body",
)
async def readyz_head(service: ServiceDep) -> Response:
    body = await _readiness(service)
    return Response(status_code=200 if body.status == "ready" else 503)


async def _readiness(service: Service) -> NotReady:
    store = service.store
    if store.checking:
        problem = store.health.not_ready(background=True)
    else:  # no background check (an app used without its lifespan): probe now, off the loop
        problem = await service.storage.read(store.check)
    policies = len(service.registry)
    if problem is None and policies > 0:
        return NotReady(status="ready", policies=policies, database=True, detail=None)
    return NotReady(
        status="not_ready",
        policies=policies,
        database=problem is None,
        detail=problem if problem is not None else "no policies are served",
    )


@router.get(
    "/metrics",
    response_class=Response,
    responses={
        200: {
            "content": {"text/plain": {"schema": {"type": "string"}}},
            "description": "Prometheus text format",
        },
        **problem_responses(401, 403),
    },
    summary="Prometheus metrics (an admin key, where there are keys)",
)
async def metrics(request: Request, service: ServiceDep) -> Response:
    # The API key middleware identified the caller, unless /metrics is public
    # (HULA_PUBLIC_METRICS) or there are no keys (the caller is the local admin).
    identity = identity_of(request.scope)
    if identity is not None and identity.role != "admin":
        log_forbidden(request.scope, identity, "read /metrics")
        raise Forbidden(
            f"key {identity.name!r} has the role {identity.role!r}: /metrics needs an admin key "
            "(a Prometheus scrape sends one as its bearer token)"
        )
    m = service.metrics
    return Response(m.render(), media_type=m.content_type)
