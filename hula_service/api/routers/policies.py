"""GET /v1/policies, GET /v1/policies/{name}, POST /v1/policies/{name}/decide."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request, Response
from starlette.concurrency import run_in_threadpool

from hula_service.api.deps import ServiceDep, service_of
from hula_service.api.errors import InvalidInput
from hula_service.api.http.bodies import json_body, read_json
from hula_service.api.http.problems import problem_responses
from hula_service.api.http.responses import json_response
from hula_service.api.models import (
    ActionSpace,
    BodyLimits,
    CalibrationPoint,
    DecideRequest,
    DecideResponse,
    ObservationSpec,
    PolicyDetail,
    PolicyList,
    PolicyName,
    PolicySummary,
    WorldInfo,
    model_of,
)
from hula_service.api.registry import ServedPolicy
from hula_service.policies.continuous import ContinuousPolicy
from hula_service.policies.envpolicy import EnvDQNPolicy
from hula_service.policies.policy import Policy

THREADED_BATCH = 256
"""Batches of more observations are decided in a worker thread: the forward pass releases the
GIL, so the event loop goes on answering meanwhile (under 256, the hop costs more than it
frees)."""
router = APIRouter(prefix="/policies", tags=["policies"])
NamePath = Annotated[PolicyName, Path(description="A served policy's name")]


def _summary(served: ServedPolicy) -> PolicySummary:
    p = served.policy
    return PolicySummary(
        name=served.name,
        kind=p.kind,
        algorithm=p.algo,  # type: ignore[arg-type]
        world=p.name,
        observation=ObservationSpec.model_validate(p.observation_spec()),
        actions=p.action_names,
        action_space=ActionSpace.model_validate(served.decider.action_space()),
        digest=served.digest,
    )


# Routes are matched in order: the busiest first.
@router.post(
    "/{name}/decide",
    response_model=DecideResponse,
    responses=problem_responses(401, 404, 413, 415, 422, 429),
    summary="Decide for one observation or a batch (stateless)",
    description="The observation's shape and range are the policy's (`GET /v1/policies/{name}`"
    " gives them): another answers 422. At most `HULA_RATE_LIMIT_PER_S` requests a second per "
    "key (429 with `Retry-After` beyond).",
    openapi_extra=json_body(DecideRequest),
)
async def decide(name: NamePath, request: Request) -> Response:
    service = service_of(request)
    served = service.registry.get_policy(name)
    limits = BodyLimits(
        observation_numbers=served.decider.numbers,
        max_batch=service.settings.max_batch,
        served=f"the {name!r} policy",
    )
    body = await read_json(request, DecideRequest, limits)
    if body.threshold is not None and served.policy.algo == "penalty":
        msg = "a penalty policy decides its own calls; leave the threshold out"
        raise InvalidInput.at(["body", "threshold"], msg)
    batch = body.observations is not None
    observations = body.observations if batch else body.observation
    limit = service.settings.max_batch
    if batch and len(observations or ()) > limit:
        msg = f"at most {limit} observations in one request"
        raise InvalidInput.at(["body", "observations"], msg, "too_long")
    decider = served.decider
    if not batch:
        one = decider.one(observations)
        ask = decider.wants_ask(one, body.threshold)
        service.metrics.decided(name, "decide", "ask" if ask else "act")
        decision = decider.decision_out(one, ask)
        return json_response({"policy": name, "threshold": body.threshold, "decisions": [decision]})
    if len(observations or ()) > THREADED_BATCH:
        _, v = await run_in_threadpool(
            decider.many, observations, threshold=body.threshold, field="observations"
        )
    else:
        _, v = decider.many(observations, threshold=body.threshold, field="observations")
    asks = int(v.wants_ask.sum())
    if asks:
        service.metrics.decided(name, "decide", "ask", asks)
    if len(v.moves) > asks:
        service.metrics.decided(name, "decide", "act", len(v.moves) - asks)
    decisions = decider.decisions_out(v)
    return json_response({"policy": name, "threshold": body.threshold, "decisions": decisions})


@router.get(
    "", response_model=PolicyList, responses=problem_responses(401), summary="The served policies"
)
async def list_policies(service: ServiceDep) -> PolicyList:
    return PolicyList(policies=[_summary(s) for s in service.registry.values()])


@router.get(
    "/{name}",
    response_model=PolicyDetail,
    responses=problem_responses(401, 404, 422),
    summary="A policy: world, observations, actions, training and its calibration of thresholds",
)
async def get_policy(name: NamePath, service: ServiceDep) -> PolicyDetail:
    served = service.registry.get_policy(name)
    policy = served.policy
    world_info, env = None, None
    if isinstance(policy, EnvDQNPolicy | ContinuousPolicy):
        env = policy.env_spec.to_json()
    if isinstance(policy, Policy):
        world = policy.world
        world_info = model_of(WorldInfo, world, horizon=served.horizon, map=world.draw())
    return PolicyDetail(
        **_summary(served).model_dump(),
        world_info=world_info,
        env=env,
        training=policy.stats,
        settings=policy.settings,
        call_steps=served.decider.call_steps,
        calibration=[
            CalibrationPoint.model_validate(p, from_attributes=True) for p in served.calibration
        ],
    )
