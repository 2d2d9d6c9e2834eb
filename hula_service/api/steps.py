"""One step of a session, the same on every channel: ``POST .../steps`` and the step stream.

A channel only carries steps: it finds who is calling (:func:`caller_of`), parses each step's
body, and sends the answer or the problem. What a step is, is here, once, so that a check added
here holds on both channels:

- :func:`admit`, once per HTTP step and once per stream (at its handshake): the caller's role
  may step (else 403), the session is one the caller may see (another key's, or another
  tenant's, is 404, as an id that does not exist), and its policy is still served (else 410).
  Each refusal of a caller is logged at WARNING (logger ``hula.auth``), as the HTTP API key
  middleware logs its own; a stream's handshake without a valid key is logged here.
- :func:`take`, once per step: the policy's decision, computed once
  (:meth:`~hula_service.api.decisions.Decider.step`); the store, one operation in the writer's
  group transaction, which also checks that the session is open and the limits (the key's
  rate, the session's steps) and spends the budget; then the metrics.

A step of a session whose configuration this worker knows (it created the session, or
stepped it before) enters the database once: that one transaction.
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from starlette.requests import HTTPConnection
from starlette.types import Scope

from hula_service.api.deps import Service
from hula_service.api.errors import Forbidden, PolicyRemoved, Unauthorized, UnknownSession
from hula_service.api.http.logs import emit_at
from hula_service.api.models import StepRequest
from hula_service.api.registry import Registry, ServedPolicy
from hula_service.api.security.auth import (
    AUTH_LOGGER,
    IDENTITY,
    authenticate,
    identity_of,
    log_forbidden,
    presented_key,
)
from hula_service.api.security.keys import Identity, Keyring
from hula_service.api.store.rows import SessionConfig

log = logging.getLogger(AUTH_LOGGER)


@dataclass(frozen=True)
class Caller:
    """Who takes steps, as their channel authenticated them: the key's identity (its name, the
    owner of the sessions it creates; its role; an expert's tenants), and the request's or the
    handshake's ASGI scope, whose path, client and request id the refusals' log lines name."""

    identity: Identity
    scope: Scope


@dataclass(frozen=True)
class Admitted:
    """A caller :func:`admit` let step a session: what :func:`take` needs for each step."""

    caller: Caller
    config: SessionConfig


def caller_of(conn: HTTPConnection, keyring: Keyring) -> Caller:
    """The caller of a request or a handshake: the identity the API key middleware found (an
    HTTP request), else the key in its headers (a stream's handshake, which that middleware
    does not see), which the access log then names. A missing or unknown key raises
    :class:`Unauthorized`, logged as the middleware logs it."""
    scope = conn.scope
    identity = identity_of(scope)
    if identity is None:
        try:
            identity = authenticate(conn.headers, keyring)
        except Unauthorized:
            _log_unauthenticated(scope, conn.headers)
            raise
        scope.setdefault("state", {})[IDENTITY] = identity
    return Caller(identity, scope)


async def admit(service: Service, caller: Caller, session_id: str) -> Admitted:
    """Whether ``caller`` may step session ``session_id``: 403 for a role that may not step,
    404 for a session that does not exist or is not the caller's to see, 410 where its policy is
    no longer served. Reads the session's configuration (from the cache where it is known)."""
    identity = caller.identity
    if not identity.may("step"):
        log_forbidden(_as_request(caller.scope), identity, "step")
        raise Forbidden(
            f"key {identity.name!r} has the role {identity.role!r}, which may not step sessions"
        )
    config = await service.storage.config(session_id)
    check_sees(caller, config.owner, session_id)
    session_policy(service.registry, config.policy)
    return Admitted(caller, config)


async def take(service: Service, admitted: Admitted, body: StepRequest) -> dict[str, Any]:
    """Decide and store one step of an admitted caller's session: the answer (``StepResponse``'s
    fields), or the service's error (410 for a policy removed since, 409 for an ended session or
    a reused index with another observation, 429, 503, ...)."""
    config = admitted.config
    served = session_policy(service.registry, config.policy)  # removed since: 410
    decider = served.decider
    verdict = decider.step(body.observation, config.threshold)
    one = verdict.answer
    step = await service.storage.write(
        service.store.step_op(
            config.id,
            body.index,
            observation=one.observation,
            wants_ask=verdict.wants_ask,
            action=one.move,
            variance=one.variance,
            q_values=one.q_values,
            now=time.time(),
            ttl=service.settings.session_ttl_s,
            key=admitted.caller.identity.name,
            command=one.command,
            call_steps=decider.call_steps,
        )
    )
    metrics = service.metrics
    if not step.replayed:
        metrics.decided(served.name, "step", step.decision)
        if step.decision == "ask":
            metrics.asks.labels(served.name).inc()
        if step.exhausted:
            metrics.budget_exhausted.labels(served.name).inc()
        if step.help_request is not None:
            metrics.help_opened.labels(served.name).inc()
            service.help_changes.changed()
    action = step.action if step.command is None else step.command  # the stored one (a replay's)
    answer = {
        "session_id": config.id,
        "index": step.index,
        "decision": step.decision,
        "action": action,
        "action_name": decider.action_name(action),
        "variance": step.variance,
        "q_values": step.q_values,
        "budget_left": step.budget_left,
        "budget_exhausted": step.exhausted,
        "replayed": step.replayed,
        "help_request": step.help_request,
    }
    if decider.box is not None:  # continuous actions: the twins' disagreement, the calls
        answer["disagreement"] = one.disagreement  # of the same observation (a replay's too)
        answer.update(decider.call_fields(step.index, step.decision, step.call_index))
    return answer


async def step(
    service: Service, caller: Caller, session_id: str, body: StepRequest
) -> dict[str, Any]:
    """One step, its body in hand: :func:`admit`, then :func:`take`."""
    return await take(service, await admit(service, caller, session_id), body)


def session_policy(registry: Registry, name: str) -> ServedPolicy:
    """The served policy of a session, by its name; 410 ``policy_removed`` where it is gone."""
    served = registry.get(name)
    if served is None:  # removed from the policies folder since the session started
        raise PolicyRemoved(
            f"this session's policy {name!r} is no longer served (removed from the policies "
            "folder): start a new session with a served policy"
        )
    return served


def check_sees(caller: Caller, owner: str | None, session_id: str) -> None:
    """Another key's (or tenant's) session is "no session" (404), like an id that does not
    exist; the refusal is logged, with the key, not answered any differently."""
    identity = caller.identity
    if identity.sees(owner):
        return
    scope = caller.scope
    emit_at(
        log,
        logging.WARNING,
        "authorization refused",
        {
            "reason": "another key's or tenant's session",
            "method": scope.get("method", "GET"),
            "path": scope["path"],
            "client": _client(scope),
            "request_id": scope.get("state", {}).get("request_id"),
            "key": identity.name,
            "role": identity.role,
            "session_id": session_id,
        },
    )
    raise UnknownSession(f"no session {session_id!r}")


# --- the audit lines of a handshake ---------------------------------------------------------------


def _as_request(scope: Scope) -> Scope:
    """``scope`` with an HTTP method, as :func:`log_forbidden` names it (a handshake is a GET)."""
    return scope if "method" in scope else {**scope, "method": "GET"}


def _log_unauthenticated(scope: Scope, headers: Mapping[str, str]) -> None:
    """The line the API key middleware logs for a request without a valid key: its fields."""
    given = presented_key(headers)
    fields: dict[str, Any] = {
        "reason": "missing key" if given is None else "unknown key",
        "method": scope.get("method", "GET"),
        "path": scope["path"],
        "client": _client(scope),
        "request_id": scope.get("state", {}).get("request_id"),
        "key": None,
    }
    if given is not None:  # which stale key a robot still sends, without the key itself
        fields["key_sha256_prefix"] = hashlib.sha256(given.encode()).hexdigest()[:12]
    emit_at(log, logging.WARNING, "authentication failed", fields)


def _client(scope: Scope) -> str | None:
    client = scope.get("client")
    return str(client[0]) if client else None
