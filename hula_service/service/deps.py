"""The FastAPI dependency of every handler: the service's parts, as one object.

A coroutine: FastAPI runs a plain-function dependency in its thread pool. One object rather
than one dependency per part, since each dependency costs time on every request. The two hot
paths (decide and steps) take the ``Request`` and call :func:`service_of` instead: resolving
even this one dependency costs FastAPI about 33 µs a request, a quarter of a decision.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, cast

from fastapi import Depends, Request

from hula_service.service.db import SessionStore
from hula_service.service.metrics import Metrics
from hula_service.service.registry import Registry
from hula_service.service.settings import Settings


@dataclass(frozen=True)
class Service:
    """What a request handler works with."""

    settings: Settings
    registry: Registry
    store: SessionStore
    metrics: Metrics


def service_of(request: Request) -> Service:
    return cast(Service, request.app.state.service)


async def get_service(request: Request) -> Service:
    return service_of(request)


ServiceDep = Annotated[Service, Depends(get_service)]
