"""API keys for /v1: ``Authorization: Bearer KEY`` or ``X-API-Key: KEY``, checked in constant time.

An ASGI middleware rather than a route dependency: it answers before routing (an unknown /v1
path without a key is 401, not 404) and costs a fraction of a FastAPI dependency per request.
It puts the caller's :class:`~hula_service.service.keys.Identity` (the key's name and role)
into the request's state, where the handlers check what the role may do and whose session it
is, and the access log takes the name. The schemes are documented in the OpenAPI schema by
:data:`SECURITY_SCHEMES`.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Mapping
from typing import Any

from starlette.datastructures import Headers
from starlette.requests import Request
from starlette.types import ASGIApp, Receive, Scope, Send

from hula_service.service.errors import Unauthorized
from hula_service.service.keys import LOCAL, Identity, Keyring
from hula_service.service.logs import emit_at
from hula_service.service.problems import problem_response

SECURITY_SCHEMES: dict[str, Any] = {
    "bearer": {"type": "http", "scheme": "bearer", "description": "Authorization: Bearer KEY"},
    "apiKey": {
        "type": "apiKey",
        "in": "header",
        "name": "X-API-Key",
        "description": "X-API-Key: KEY",
    },
}
SECURITY: list[dict[str, list[str]]] = [{"bearer": []}, {"apiKey": []}]
"""Either scheme will do."""
IDENTITY = "identity"
"""The key of the caller's :class:`Identity` in the ASGI scope's ``state``."""
AUTH_LOGGER = "hula.auth"
log = logging.getLogger(AUTH_LOGGER)


def presented_key(headers: Mapping[str, str]) -> str | None:
    auth = headers.get("authorization")
    if auth is not None:
        scheme, _, token = auth.partition(" ")
        if scheme.lower() == "bearer" and token.strip():
            return token.strip()
    return headers.get("x-api-key")


def authenticate(headers: Mapping[str, str], keyring: Keyring) -> Identity:
    """The caller: :data:`LOCAL` without keys; else raise :class:`Unauthorized` unless known."""
    if not keyring:
        return LOCAL
    given = presented_key(headers)
    challenge = {"WWW-Authenticate": "Bearer"}
    if given is None:
        raise Unauthorized(
            "an API key is required: send 'Authorization: Bearer KEY' or 'X-API-Key: KEY'",
            headers=challenge,
        )
    identity = keyring.identify(given)
    if identity is None:
        raise Unauthorized("the API key is not valid", headers=challenge)
    return identity


def identity_of(scope: Scope) -> Identity | None:
    found = scope.get("state", {}).get(IDENTITY)
    return found if isinstance(found, Identity) else None


class ApiKeyMiddleware:
    """Identifies the caller on every path under ``prefix``; refuses unknown keys (401)."""

    def __init__(self, app: ASGIApp, *, keyring: Keyring, prefix: str = "/v1/") -> None:
        self.app = app
        self.keyring = keyring
        self.prefix = prefix

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["path"].startswith(self.prefix):
            headers = Headers(scope=scope)
            try:
                identity = authenticate(headers, self.keyring)
            except Unauthorized as exc:
                self._log_refusal(scope, headers, exc)
                response = problem_response(
                    Request(scope),
                    status=exc.status,
                    code=exc.code,
                    detail=exc.detail,
                    title=exc.title,
                    headers=exc.headers,
                )
                await response(scope, receive, send)
                return
            scope.setdefault("state", {})[IDENTITY] = identity
        await self.app(scope, receive, send)

    @staticmethod
    def _log_refusal(scope: Scope, headers: Headers, exc: Unauthorized) -> None:
        given = presented_key(headers)
        client = scope.get("client")
        fields: dict[str, Any] = {
            "reason": "missing key" if given is None else "unknown key",
            "method": scope["method"],
            "path": scope["path"],
            "client": client[0] if client else None,
            "request_id": scope.get("state", {}).get("request_id"),
            "key": None,
        }
        if given is not None:
            # Which stale key a robot still sends, without writing the key itself down.
            fields["key_sha256_prefix"] = hashlib.sha256(given.encode()).hexdigest()[:12]
        emit_at(log, logging.WARNING, "authentication failed", fields)


def log_forbidden(scope: Scope, identity: Identity, action: str) -> None:
    """The auth failure log of a valid key whose role may not do ``action`` (403)."""
    emit_at(
        log,
        logging.WARNING,
        "authorization refused",
        {
            "reason": f"role {identity.role} may not {action}",
            "method": scope["method"],
            "path": scope["path"],
            "request_id": scope.get("state", {}).get("request_id"),
            "key": identity.name,
            "role": identity.role,
        },
    )
