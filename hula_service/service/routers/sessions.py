"""Sessions: a policy, a budget of expert calls and a threshold, stepped one observation at a time.

The handlers call SQLite on the event loop: each call is one short transaction (well under a
millisecond), and FastAPI's thread pool would cost two thread hops a request (the handler and
the response's serialization), more than the transaction itself.
"""

from __future__ import annotations

import time
from datetime import UTC, datetime
from typing import Annotated

from fastapi import APIRouter, Path, Request, Response

from hula_service.service.bodies import json_body, read_json
from hula_service.service.calibration import for_target
from hula_service.service.db import SessionRow
from hula_service.service.decisions import MOVE_NAMES
from hula_service.service.deps import ServiceDep, service_of
from hula_service.service.errors import Conflict, InvalidInput
from hula_service.service.models import (
    ExpertRecord,
    ExpertReport,
    Outcome,
    SessionCreate,
    SessionEnd,
    SessionId,
    SessionOut,
    StepIndex,
    StepRequest,
    StepResponse,
)
from hula_service.service.problems import problem_responses
from hula_service.service.registry import Registry, ServedPolicy
from hula_service.service.responses import json_response

router = APIRouter(prefix="/sessions", tags=["sessions"])
IdPath = Annotated[SessionId, Path(description="The session's id")]
IndexPath = Annotated[StepIndex, Path(description="The step's index")]


def _time(t: float) -> datetime:
    return datetime.fromtimestamp(t, UTC)


def _out(row: SessionRow) -> SessionOut:
    outcome = None
    if row.outcome is not None:
        outcome = Outcome(
            episode_return=row.outcome[0], success=row.outcome[1], steps=row.outcome[2]
        )
    return SessionOut(
        id=row.id,
        policy=row.policy,
        status=row.status,
        budget=row.budget,
        budget_left=row.budget_left,
        threshold=row.threshold,
        target_calls=row.target_calls,
        expected_calls=row.expected_calls,
        steps=row.steps,
        asks=row.asks,
        expert_reports=row.expert_reports,
        created_at=_time(row.created_at),
        updated_at=_time(row.updated_at),
        expires_at=_time(row.expires_at) if row.status != "ended" else None,
        outcome=outcome,
    )


def _served(registry: Registry, name: str) -> ServedPolicy:
    served = registry.get(name)
    if served is None:
        raise Conflict(f"this session's policy {name!r} is no longer served")
    return served


# Routes are matched in order: the busiest first.
@router.post(
    "/{session_id}/steps",
    response_model=StepResponse,
    responses=problem_responses(401, 404, 409, 410, 413, 415, 422, 503),
    summary="Decide one step: act, or ask the expert while budget is left",
    openapi_extra=json_body(StepRequest),
)
async def post_step(session_id: IdPath, request: Request) -> Response:
    service = service_of(request)
    body = await read_json(request, StepRequest)
    config = service.store.session_config(session_id)
    served = _served(service.registry, config.policy)
    decider = served.decider
    one = decider.one(body.observation)
    step = service.store.record_step(
        session_id,
        body.index,
        observation=one.observation,
        wants_ask=decider.wants_ask(one, config.threshold),
        action=one.move,
        variance=one.variance,
        q_values=one.q_values,
        now=time.time(),
        ttl=service.settings.session_ttl_s,
    )
    metrics = service.metrics
    if not step.replayed:
        metrics.decided(served.name, "step", step.decision)
        if step.decision == "ask":
            metrics.asks.labels(served.name).inc()
        if step.exhausted:
            metrics.budget_exhausted.labels(served.name).inc()
    return json_response(
        {
            "session_id": session_id,
            "index": step.index,
            "decision": step.decision,
            "action": step.action,
            "action_name": MOVE_NAMES[step.action],
            "variance": step.variance,
            "q_values": step.q_values,
            "budget_left": step.budget_left,
            "budget_exhausted": step.exhausted,
            "replayed": step.replayed,
        }
    )


@router.post(
    "",
    status_code=201,
    response_model=SessionOut,
    responses=problem_responses(401, 404, 413, 415, 422, 503),
    summary="Start a session",
    openapi_extra=json_body(SessionCreate),
)
async def create_session(request: Request, response: Response, service: ServiceDep) -> SessionOut:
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
        point = for_target(served.calibration, body.target_calls)
        threshold, expected = point.threshold, point.mean_calls
    elif body.threshold is None:
        raise InvalidInput.at(
            ["body", "threshold"], "a HULA policy needs 'threshold' or 'target_calls'"
        )
    row = service.store.create_session(
        policy=served.name,
        budget=body.budget,
        threshold=threshold,
        target_calls=body.target_calls,
        expected_calls=expected,
        now=time.time(),
        ttl=service.settings.session_ttl_s,
    )
    service.metrics.sessions_created.labels(served.name).inc()
    response.headers["Location"] = f"/v1/sessions/{row.id}"
    return _out(row)


@router.get(
    "/{session_id}",
    response_model=SessionOut,
    responses=problem_responses(401, 404, 422),
    summary="A session's budget, counts, status and outcome",
)
async def get_session(session_id: IdPath, service: ServiceDep) -> SessionOut:
    return _out(service.store.get_session(session_id, now=time.time()))


@router.post(
    "/{session_id}/steps/{index}/expert",
    response_model=ExpertRecord,
    responses=problem_responses(401, 404, 409, 410, 413, 415, 422, 503),
    summary="Record the action the expert gave for an asked step",
    openapi_extra=json_body(ExpertReport),
)
async def report_expert(
    session_id: IdPath, index: IndexPath, request: Request, service: ServiceDep
) -> ExpertRecord:
    body = await read_json(request, ExpertReport)
    config = service.store.session_config(session_id)
    row = service.store.record_expert(
        session_id, index, action=body.action, now=time.time(), ttl=service.settings.session_ttl_s
    )
    if not row.replayed:
        service.metrics.expert_reports.labels(config.policy).inc()
    return ExpertRecord(
        session_id=session_id,
        index=row.index,
        action=row.action,
        action_name=MOVE_NAMES[row.action],
        recorded_at=_time(row.recorded_at),
        replayed=row.replayed,
    )


@router.post(
    "/{session_id}/end",
    response_model=SessionOut,
    responses=problem_responses(401, 404, 409, 410, 413, 415, 422, 503),
    summary="End a session with the episode's outcome",
    openapi_extra=json_body(SessionEnd),
)
async def end_session(session_id: IdPath, request: Request, service: ServiceDep) -> SessionOut:
    body = await read_json(request, SessionEnd)
    row, replayed = service.store.end_session(
        session_id,
        episode_return=body.episode_return,
        success=body.success,
        steps=body.steps,
        now=time.time(),
    )
    if not replayed:
        service.metrics.sessions_ended.labels(row.policy).inc()
    return _out(row)
