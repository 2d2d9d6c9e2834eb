"""Sessions: a policy, a budget of expert calls and a threshold, stepped one observation at a time.

Each session belongs to the key that created it (its name, the owner). A robot key sees only
its own sessions: another's answer 404, as an unknown id does, so that a key cannot learn which
ids exist (the refusal is logged). What a role may do at all is checked first (403). A step is
:mod:`hula_service.api.steps`'s, which the step stream shares: this route only reads its body.
The handlers never wait for the database on the event loop: writes go to the worker's writer,
which commits the steps waiting at a moment together; reads to a reader thread
(:mod:`hula_service.api.store.writer`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from datetime import UTC, datetime
from functools import partial
from typing import Annotated, Any, TypeVar

from fastapi import APIRouter, Path, Query, Request, Response
from pydantic import BaseModel

from hula_service.api import steps
from hula_service.api.deps import Service, ServiceDep, caller, service_of
from hula_service.api.errors import HelpExpired, InvalidInput, SessionEnded, UnknownStep
from hula_service.api.experts import help_requests as hr
from hula_service.api.experts.helpdesk import counted
from hula_service.api.experts.notify import POLL_S
from hula_service.api.http.bodies import json_body, read_json
from hula_service.api.http.problems import problem_responses
from hula_service.api.http.responses import json_response
from hula_service.api.models import (
    ExpertRecord,
    ExpertReport,
    ExpertWait,
    Outcome,
    SessionCreate,
    SessionEnd,
    SessionId,
    SessionOut,
    StepIndex,
    StepRequest,
    StepResponse,
    model_of,
)
from hula_service.api.security.keys import Action, Identity
from hula_service.api.store.rows import SessionConfig, SessionRow
from hula_service.evaluate.calibration import for_target

router = APIRouter(prefix="/sessions", tags=["sessions"])
IdPath = Annotated[SessionId, Path(description="The session's id")]
Handler = TypeVar("Handler", bound=Callable[..., Any])
IndexPath = Annotated[StepIndex, Path(description="The step's index")]
MAX_WAIT_S = 30.0
"""The longest long poll for an expert's answer."""


def _time(t: float) -> datetime:
    return datetime.fromtimestamp(t, UTC)


def _out(row: SessionRow) -> SessionOut:
    outcome = None
    if row.outcome is not None:
        outcome = Outcome(
            episode_return=row.outcome[0], success=row.outcome[1], steps=row.outcome[2]
        )
    return model_of(
        SessionOut,
        row,
        created_at=_time(row.created_at),
        updated_at=_time(row.updated_at),
        expires_at=_time(row.expires_at) if row.status != "ended" else None,
        outcome=outcome,
    )


async def _session(
    request: Request, service: Service, session_id: str, action: Action
) -> tuple[Identity, SessionConfig]:
    """The caller and the session, if the caller's role may do ``action`` (else 403) and the
    caller may see it: another key's session is "no session", like an id that does not
    exist."""
    identity = caller(request, service, action)
    config = await service.storage.config(session_id)
    _check_sees(request, identity, config.owner, session_id)
    return identity, config


def _check_sees(request: Request, identity: Identity, owner: str | None, session_id: str) -> None:
    """Another key's session is "no session" (404), like an id that does not exist (logged)."""
    steps.check_sees(steps.Caller(identity, request.scope), owner, session_id)


def _session_change(
    path: str, body: type[BaseModel], response: type[BaseModel], summary: str
) -> Callable[[Handler], Handler]:
    """The route of a change to a session: a JSON ``body`` in, and the problems any of them
    can answer (its key, its role, the session unknown, conflicting, ended or expired, the body,
    the rate, the storage)."""
    return router.post(
        path,
        response_model=response,
        responses=problem_responses(401, 403, 404, 409, 410, 413, 415, 422, 429, 503),
        summary=summary,
        openapi_extra=json_body(body),
    )


# Routes are matched in order: the busiest first.
@_session_change(
    "/{session_id}/steps",
    StepRequest,
    StepResponse,
    "Decide one step: act, or ask the expert while budget is left",
)
async def post_step(session_id: IdPath, request: Request) -> Response:
    """An adapter of :mod:`hula_service.api.steps`, which the step stream shares."""
    service = service_of(request)
    admitted = await steps.admit(service, steps.caller_of(request, service.keyring), session_id)
    body = await read_json(request, StepRequest)  # after admit: sized by the policies served
    return json_response(await steps.take(service, admitted, body))


@router.post(
    "",
    status_code=201,
    response_model=SessionOut,
    responses=problem_responses(401, 403, 404, 413, 415, 422, 429, 503),
    summary="Start a session",
    openapi_extra=json_body(SessionCreate),
)
async def create_session(request: Request, response: Response, service: ServiceDep) -> SessionOut:
    identity = caller(request, service, "create")
    body = await read_json(request, SessionCreate)
    served = service.registry.get_policy(body.policy)
    threshold, expected = body.threshold, None
    if served.policy.algo == "penalty":
        if body.threshold is not None or body.target_calls is not None:
            field = "threshold" if body.threshold is not None else "target_calls"
            raise InvalidInput.at(
                ["body", field], "a penalty policy decides its own calls; leave it out"
            )
    elif body.target_calls is not None:
        if not served.calibration:
            raise InvalidInput.at(
                ["body", "target_calls"],
                "this policy has no calibration: give 'threshold' (an environment's policy is "
                "calibrated by `hula calibrate DIR`, then the service restarted)",
            )
        point = for_target(served.calibration, body.target_calls)
        threshold, expected = point.threshold, point.mean_calls
    elif body.threshold is None:
        raise InvalidInput.at(
            ["body", "threshold"], "a HULA policy needs 'threshold' or 'target_calls'"
        )
    row = await service.storage.write(
        service.store.create_op(
            policy=served.name,
            budget=body.budget,
            threshold=threshold,
            target_calls=body.target_calls,
            expected_calls=expected,
            now=time.time(),
            ttl=service.settings.session_ttl_s,
            owner=identity.name,
            key=identity.name,
            expert=body.expert,
            expert_timeout_s=body.expert_timeout_s if body.expert == "service" else None,
        )
    )
    # What never changes about it, kept: its steps on this worker read nothing before theirs.
    service.store.remember_config(row.config)
    service.metrics.sessions_created.labels(served.name).inc()
    response.headers["Location"] = f"/v1/sessions/{row.id}"
    return _out(row)


@router.get(
    "/{session_id}",
    response_model=SessionOut,
    responses=problem_responses(401, 403, 404, 422, 503),
    summary="A session's budget, counts, status and outcome",
)
async def get_session(session_id: IdPath, request: Request, service: ServiceDep) -> SessionOut:
    identity = caller(request, service, "read")
    row = await service.storage.read(
        partial(service.store.get_session, session_id, now=time.time())
    )
    _check_sees(request, identity, row.owner, session_id)
    return _out(row)


@_session_change(
    "/{session_id}/steps/{index}/expert",
    ExpertReport,
    ExpertRecord,
    "Record the action the expert gave for an asked step (or a step of its call)",
)
async def report_expert(
    session_id: IdPath, index: IndexPath, request: Request, service: ServiceDep
) -> ExpertRecord:
    identity, config = await _session(request, service, session_id, "report")
    body = await read_json(request, ExpertReport)
    action = service.registry.check_action(config.policy, body.action)
    row = await service.storage.write(
        service.store.expert_op(
            session_id,
            index,
            action=action,
            now=time.time(),
            ttl=service.settings.session_ttl_s,
            key=identity.name,
        )
    )
    if not row.replayed:
        service.metrics.expert_reports.labels(config.policy).inc()
    return ExpertRecord(
        session_id=session_id,
        index=row.index,
        action=row.action,
        action_name=service.registry.action_name(config.policy, row.action),
        recorded_at=_time(row.recorded_at),
        replayed=row.replayed,
    )


@_session_change(
    "/{session_id}/end", SessionEnd, SessionOut, "End a session with the episode's outcome"
)
async def end_session(session_id: IdPath, request: Request, service: ServiceDep) -> SessionOut:
    identity, _ = await _session(request, service, session_id, "end")
    body = await read_json(request, SessionEnd)
    row, replayed = await service.storage.write(
        service.store.end_op(
            session_id,
            episode_return=body.episode_return,
            success=body.success,
            steps=body.steps,
            now=time.time(),
            key=identity.name,
        )
    )
    if not replayed:
        service.metrics.sessions_ended.labels(row.policy).inc()
        service.help_changes.changed()  # its pending help requests were cancelled
    return _out(row)


@router.get(
    "/{session_id}/steps/{index}/expert",
    response_model=ExpertWait,
    responses={
        202: {"model": ExpertWait, "description": "Not answered yet (open or claimed)"},
        **problem_responses(401, 403, 404, 409, 410, 422, 503),
    },
    summary="Wait for the human expert's answer to a step's help request (long poll)",
)
async def wait_for_expert(
    session_id: IdPath,
    index: IndexPath,
    request: Request,
    response: Response,
    service: ServiceDep,
    wait: Annotated[
        float,
        Query(ge=0, le=MAX_WAIT_S, description="Seconds to wait for the answer; 0: answer now"),
    ] = 0.0,
) -> ExpertWait:
    """200 with the expert's move once answered, 202 while it waits, 410 once it expired (the
    call is refunded: act on your own), 409 if the session ended first."""
    _, config = await _session(request, service, session_id, "read")
    give_up = time.monotonic() + min(wait, service.settings.long_poll_max_s)
    while True:
        row = await service.storage.read(
            partial(
                service.store.read,
                partial(hr.for_step, session_id=session_id, index=index, now=time.time()),
            )
        )
        if row is None:
            raise UnknownStep(f"step {index} of session {session_id} has no help request")
        if row.state == "expired":  # settled first: what committed before wins
            settled, row, budget_left = await service.storage.write(
                lambda c: hr.settle_step(c, session_id, index, time.time())
            )
            counted(service, settled)
            if row is not None and row.state == "expired":
                raise HelpExpired(
                    f"no expert answered step {index} by its deadline; the call was refunded: "
                    "act on your own",
                    extra={"budget_left": budget_left},
                )
            continue
        if row.state == "cancelled":
            raise SessionEnded(f"session {session_id} ended before step {index} was answered")
        left = give_up - time.monotonic()
        if row.state == "answered" or left <= 0:
            break
        await service.help_changes.wait(min(POLL_S, left))
    if row.state != "answered":
        response.status_code = 202
    return ExpertWait(
        session_id=session_id,
        index=index,
        state=row.state,
        action=row.answer,
        action_name=None
        if row.answer is None
        else service.registry.action_name(config.policy, row.answer),
        answered_by=row.answered_by,
        deadline=_time(row.deadline),
    )
