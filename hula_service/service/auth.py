"""API keys for /v1: ``Authorization: Bearer KEY`` or ``X-API-Key: KEY``, checked in constant time.

An ASGI middleware rather than a route dependency: it answers before routing (an unknown /v1
path without a key is 401, not 404) and costs a fraction of a FastAPI dependency per request.
The schemes are documented in the OpenAPI schema by :data:`SECURITY_SCHEMES`.
"""

from __future__ import annotations

import hmac
from collections.abc import Mapping, Sequence
from typing import Any

from pydantic import SecretStr
from starlette.datastructures import Headers
from starlette.requests import Request
from starlette.types import ASGIApp, Receive, Scope, Send

from hula_service.service.errors import Unauthorized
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


def key_matches(given: str, keys: Sequence[SecretStr]) -> bool:
    """Compares against every key, so the time taken does not tell which one was close."""
    candidate = given.encode()
    found = False
    for key in keys:
        found |= hmac.compare_digest(candidate, key.get_secret_value().encode())
    return found


def presented_key(headers: Mapping[str, str]) -> str | None:
    auth = headers.get("authorization")
    if auth is not None:
        scheme, _, token = auth.partition(" ")
        if scheme.lower() == "bearer" and token.strip():
            return token.strip()
    return headers.get("x-api-key")


def check_api_key(headers: Mapping[str, str], keys: Sequence[SecretStr]) -> None:
    """Nothing to check without keys; else raise :class:`Unauthorized` unless one matches."""
    if not keys:
        return
    given = presented_key(headers)
    challenge = {"WWW-Authenticate": "Bearer"}
    if given is None:
        raise Unauthorized(
            "an API key is required: send 'Authorization: Bearer KEY' or 'X-API-Key: KEY'",
            headers=challenge,
        )
    if not key_matches(given, keys):
        raise Unauthorized("the API key is not valid", headers=challenge)


class ApiKeyMiddleware:
    """Guards every path under ``prefix`` when keys are set."""

    def __init__(self, app: ASGIApp, *, keys: Sequence[SecretStr], prefix: str = "/v1/") -> None:
        self.app = app
        self.keys = tuple(keys)
        self.prefix = prefix

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if self.keys and scope["type"] == "http" and scope["path"].startswith(self.prefix):
            try:
                check_api_key(Headers(scope=scope), self.keys)
            except Unauthorized as exc:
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
        await self.app(scope, receive, send)
