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
from starlette.requests import HTTPConnection

from hula_service.api.errors import Forbidden, Unauthorized
from hula_service.api.experts.notify import Changes
from hula_service.api.metrics import Metrics
from hula_service.api.registry import Registry
from hula_service.api.security.auth import identity_of, log_forbidden
from hula_service.api.security.keys import LOCAL, Action, Identity, Keyring
from hula_service.api.settings import Settings
from hula_service.api.store.sessions import Store as SessionStore
from hula_service.api.store.writer import Storage


@dataclass(frozen=True)
class Service:
    """What a request handler works with."""

    settings: Settings
    registry: Registry
    store: SessionStore
    metrics: Metrics
    storage: Storage
    keyring: Keyring
    help_changes: Changes


def service_of(conn: HTTPConnection) -> Service:
    """The service of a request's (or a WebSocket's) app."""
    return cast(Service, conn.app.state.service)


async def get_service(request: Request) -> Service:
    return service_of(request)


ServiceDep = Annotated[Service, Depends(get_service)]

_VERBS: dict[Action, str] = {
    "create": "create sessions",
    "read": "read sessions",
    "step": "step sessions",
    "report": "report expert actions",
    "end": "end sessions",
    "help": "answer help requests",
}


def caller(request: Request, service: Service, action: Action) -> Identity:
    """Who sent ``request``, refused (403) if their role may not do ``action`` at all."""
    identity = identity_of(request.scope)
    if identity is None:  # the API key middleware did not see this request
        if len(service.keyring):
            raise Unauthorized("an API key is required", headers={"WWW-Authenticate": "Bearer"})
        identity = LOCAL
    if not identity.may(action):
        log_forbidden(request.scope, identity, action)
        raise Forbidden(
            f"key {identity.name!r} has the role {identity.role!r}, which may not {_VERBS[action]}"
        )
    return identity
