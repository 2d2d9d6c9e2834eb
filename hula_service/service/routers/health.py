"""Operations endpoints, open without a key: /healthz, /readyz and /metrics."""

from __future__ import annotations

from fastapi import APIRouter, Response

from hula_service.service.deps import ServiceDep
from hula_service.service.models import Health, Readiness

router = APIRouter(tags=["operations"])


@router.get("/healthz", response_model=Health, summary="The process is alive")
async def healthz() -> Health:
    return Health(status="ok")


@router.get(
    "/readyz",
    response_model=Readiness,
    responses={503: {"model": Readiness, "description": "Not ready"}},
    summary="Policies are loaded and the database answers",
)
async def readyz(service: ServiceDep, response: Response) -> Readiness:
    database = service.store.ping()
    ready = database and len(service.registry) > 0
    if not ready:
        response.status_code = 503
    return Readiness(
        status="ready" if ready else "not_ready", policies=len(service.registry), database=database
    )


@router.get(
    "/metrics",
    response_class=Response,
    responses={
        200: {
            "content": {"text/plain": {"schema": {"type": "string"}}},
            "description": "Prometheus text format",
        }
    },
    summary="Prometheus metrics",
)
async def metrics(service: ServiceDep) -> Response:
    m = service.metrics
    return Response(m.render(), media_type=m.content_type)
