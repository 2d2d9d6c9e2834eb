"""API keys for /v1: ``Authorization: Bearer KEY`` or ``X-API-Key: KEY``, checked in constant time.

An ASGI middleware rather than a route dependency: it answers before routing (an unknown /v1
path without a key is 401, not 404) and costs a fraction of a FastAPI dependency per request.
It puts the caller's :class:`~hula_service.api.security.keys.Identity` (the key's name and role)
into the request's state, where the handlers check what the role may do and whose session it
is, and the access log takes the name. The schemes are documented in the OpenAPI schema by
:data:`SECURITY_SCHEMES`. ``/metrics`` (and ``/docs``, ``/openapi.json``) need a key too, unless
``HULA_PUBLIC_METRICS`` (``HULA_PUBLIC_DOCS``) says otherwise; ``/metrics`` then answers an admin
key only (its handler refuses the other roles, 403). WebSocket scopes pass through: the stream
checks the key of its handshake itself (:func:`authenticate`).

Without keys, :class:`LoopbackHostMiddleware` answers only requests for a loopback host name.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Mapping
from typing import Any

from starlette.datastructures import Headers
from starlette.requests import HTTPConnection, Request
from starlette.types import ASGIApp, Receive, Scope, Send

from hula_service.api.errors import ServiceError, Unauthorized
from hula_service.api.http.logs import emit_at
from hula_service.api.http.problems import error_response, refuse
from hula_service.api.security.keys import LOCAL, Identity, Keyring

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
    """Identifies the caller on every path under ``prefix`` and on the ``also`` paths (a path
    ending in ``/``: every path under it); refuses unknown keys (401)."""

    def __init__(
        self,
        app: ASGIApp,
        *,
        keyring: Keyring,
        prefix: str = "/v1/",
        also: tuple[str, ...] = (),
    ) -> None:
        self.app = app
        self.keyring = keyring
        self.prefix = prefix
        self.exact = frozenset(p for p in also if not p.endswith("/"))
        self.prefixes = (prefix, *(p for p in also if p.endswith("/")))

    def guards(self, path: str) -> bool:
        """Whether ``path`` needs a key (when there are keys)."""
        return path in self.exact or path.startswith(self.prefixes)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and self.guards(scope["path"]):
            headers = Headers(scope=scope)
            try:
                identity = authenticate(headers, self.keyring)
            except Unauthorized as exc:
                self._log_refusal(scope, headers, exc)
                response = error_response(Request(scope), exc)
                await response(scope, receive, send)
                return
            scope.setdefault("state", {})[IDENTITY] = identity
        await self.app(scope, receive, send)

    @staticmethod
    def _log_refusal(scope: Scope, headers: Headers, exc: Unauthorized) -> None:
        given = presented_key(headers)
        fields: dict[str, Any] = {
            "reason": "missing key" if given is None else "unknown key",
            "method": scope["method"],
            "path": scope["path"],
            "client": _client(scope),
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
            "client": _client(scope),
            "request_id": scope.get("state", {}).get("request_id"),
            "key": identity.name,
            "role": identity.role,
        },
    )


LOOPBACK_HOST_NAMES = frozenset({"localhost", "127.0.0.1", "[::1]"})
"""The ``Host`` names a keyless service answers, with any port."""


class MisdirectedHost(ServiceError, status=400, code="invalid_host"):
    """A ``Host`` that is not a loopback name, to a service without keys."""


def host_name(host: str) -> str | None:
    """The name in a ``Host`` header, its port aside (``[::1]:8000`` -> ``[::1]``); ``None``
    where the port is not a number."""
    host = host.strip().lower()
    if host.startswith("["):
        end = host.find("]") + 1
        name, rest = (host[:end], host[end:]) if end else (host, "")
    else:
        name, colon, port = host.partition(":")
        rest = colon + port
    if rest and not (rest.startswith(":") and rest[1:].isdigit()):
        return None
    return name


class LoopbackHostMiddleware:
    """Answers only requests for a loopback host name (400 otherwise; a WebSocket handshake is
    denied with the same 400): without keys, a web page whose name an attacker points at
    127.0.0.1 (DNS rebinding) cannot drive the API or open a stream."""

    def __init__(self, app: ASGIApp, *, names: frozenset[str] = LOOPBACK_HOST_NAMES) -> None:
        self.app = app
        self.names = names

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] in ("http", "websocket"):
            host = Headers(scope=scope).get("host")
            if host is None or host_name(host) not in self.names:
                shown = "no Host header" if host is None else f"the Host {host[:100]!r}"
                exc = MisdirectedHost(
                    f"{shown} is not a loopback name: without API keys the service answers "
                    "only requests for localhost, 127.0.0.1 or [::1]"
                )
                emit_at(
                    log,
                    logging.WARNING,
                    "host refused",
                    {
                        "host": None if host is None else host[:100],
                        "path": scope["path"],
                        "client": _client(scope),
                        "request_id": scope.get("state", {}).get("request_id"),
                    },
                )
                # a handshake's scope is no Request: its refusal, a denial (or close) before
                # accepting; a request's, the 400
                await refuse(scope, receive, send, error_response(HTTPConnection(scope), exc))
                return
        await self.app(scope, receive, send)


def _client(scope: Scope) -> str | None:
    client = scope.get("client")
    return str(client[0]) if client else None
