"""Help requests: the expert's side of sessions created with ``expert: "service"``.

Only keys whose role may ``help`` (expert and admin) use these routes; a robot key gets 403.
An expert key scoped to tenants lists, watches, reads and answers only the requests of the
sessions of its tenants' robot keys: any other request answers 404, as one that does not exist.
Claims are atomic (one transaction under SQLite's write lock, across workers): of two experts
claiming one request, one gets 200 and the other 409.
"""

from __future__ import annotations

import time
from collections.abc import AsyncIterator, Callable
from functools import partial
from typing import Annotated, Any, Literal, TypeVar

from fastapi import APIRouter, Depends, Path, Query, Request
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import BaseModel

from hula_service.api.deps import Service, ServiceDep, caller
from hula_service.api.experts import help_requests as hr
from hula_service.api.experts.helpdesk import help_out
from hula_service.api.experts.notify import POLL_S
from hula_service.api.http.bodies import json_body, read_json
from hula_service.api.http.problems import problem_responses
from hula_service.api.models import HelpAnswer, HelpClaim, HelpRequestList, HelpRequestOut
from hula_service.api.security.keys import Identity

router = APIRouter(prefix="/help-requests", tags=["experts"])
MAX_WAIT_S = 30.0
"""The longest long poll: well inside the idle timeouts of the proxies in front."""
MAX_LISTED = 500
Handler = TypeVar("Handler", bound=Callable[..., Any])
StateFilter = Literal["pending", "open", "claimed", "answered", "expired", "cancelled", "all"]
RequestId = Annotated[str, Path(pattern=r"^[0-9a-f]{32}$", description="The request's id")]
Wait = Annotated[
    float,
    Query(
        ge=0, le=MAX_WAIT_S, description="Seconds to wait for a match (long poll); 0: answer now"
    ),
]


async def expert(request: Request, service: ServiceDep) -> Identity:
    """The caller, if their role may answer help requests (before any response starts)."""
    return caller(request, service, "help")


ExpertDep = Annotated[Identity, Depends(expert)]


def _states(state: StateFilter) -> tuple[hr.State, ...]:
    if state == "pending":
        return hr.PENDING
    if state == "all":
        return hr.STATES
    return (state,)


@router.get(
    "",
    response_model=HelpRequestList,
    responses=problem_responses(401, 403, 422, 503),
    summary="Help requests, the longest waiting first",
)
async def list_help_requests(
    who: ExpertDep,
    service: ServiceDep,
    state: Annotated[StateFilter, Query(description="pending: open or claimed")] = "pending",
    wait: Wait = 0.0,
    limit: Annotated[int, Query(ge=1, le=MAX_LISTED)] = 100,
) -> HelpRequestList:
    states, store = _states(state), service.store
    give_up = time.monotonic() + min(wait, service.settings.long_poll_max_s)
    while True:
        now = time.time()
        rows = await service.storage.read(
            partial(
                store.read,
                partial(hr.listing, states=states, now=now, limit=limit, owners=who.owners),
            )
        )
        left = give_up - time.monotonic()
        if rows or left <= 0:
            return HelpRequestList(requests=[help_out(r, service.registry) for r in rows])
        await service.help_changes.wait(min(POLL_S, left))


@router.get(
    "/events",
    response_class=EventSourceResponse,
    responses=problem_responses(401, 403, 503),
    summary="Server-sent events: each pending request on connecting, then every change",
)
async def help_request_events(
    who: ExpertDep, request: Request, service: ServiceDep
) -> AsyncIterator[ServerSentEvent]:
    store, owners = service.store, who.owners
    cursor = await service.storage.read(partial(store.read, hr.latest))
    now = time.time()
    pending = await service.storage.read(
        partial(
            store.read, lambda c: hr.listing(c, hr.PENDING, now, limit=MAX_LISTED, owners=owners)
        )
    )
    for row in pending:
        yield ServerSentEvent(
            data=help_out(row, service.registry), event="request", id=str(row.seq)
        )
    while not await request.is_disconnected():
        await service.help_changes.wait(POLL_S)
        while True:  # every change since the last look, a page at a time
            changes = partial(
                hr.changes_since, after=cursor, now=time.time(), limit=MAX_LISTED, owners=owners
            )
            rows = await service.storage.read(partial(store.read, changes))
            for row in rows:
                cursor = (row.seq, row.id)
                yield ServerSentEvent(
                    data=help_out(row, service.registry), event="request", id=str(row.seq)
                )
            if len(rows) < MAX_LISTED:
                break


@router.get(
    "/{request_id}",
    response_model=HelpRequestOut,
    responses=problem_responses(401, 403, 404, 422, 503),
    summary="One help request",
)
async def get_help_request(
    request_id: RequestId, who: ExpertDep, service: ServiceDep
) -> HelpRequestOut:
    now = time.time()
    row = await service.storage.read(
        partial(service.store.read, lambda c: hr.get(c, request_id, now, who.owners))
    )
    return help_out(row, service.registry)


def _change(
    path: str, summary: str, body: type[BaseModel] | None = None
) -> Callable[[Handler], Handler]:
    """The route of a change to a request (with a JSON ``body``, if it takes one)."""
    statuses = (401, 403, 404, 409, 422, 503) + ((413, 415) if body else ())
    return router.post(
        path,
        response_model=HelpRequestOut,
        responses=problem_responses(*sorted(statuses)),
        summary=summary,
        openapi_extra=json_body(body) if body else None,
    )


def _claimed(service: Service, row: hr.HelpRow) -> None:
    """Count the time from opening to this claim (an expert taking the request up)."""
    if row.claimed_at is not None:
        seconds = row.claimed_at - row.created_at
        service.metrics.help_claim_seconds.labels(row.policy).observe(seconds)


@_change(
    "/{request_id}/claim",
    "Hold a request for a lease while you answer it (renews your own claim)",
    HelpClaim,
)
async def claim_help_request(
    request_id: RequestId, who: ExpertDep, request: Request, service: ServiceDep
) -> HelpRequestOut:
    body = await read_json(request, HelpClaim)
    row, took = await service.storage.write(  # the clock read in the transaction, not before
        lambda c: hr.claim(c, request_id, who, lease_s=body.lease_s, now=time.time())
    )
    if took:
        _claimed(service, row)
    service.help_changes.changed()
    return help_out(row, service.registry)


@_change(
    "/{request_id}/answer",
    "Answer with a move (or a command, held for the whole call); the robot waiting gets it",
    HelpAnswer,
)
async def answer_help_request(
    request_id: RequestId, who: ExpertDep, request: Request, service: ServiceDep
) -> HelpRequestOut:
    body = await read_json(request, HelpAnswer)
    now = time.time()
    pending = await service.storage.read(
        partial(service.store.read, lambda c: hr.get(c, request_id, now, who.owners))
    )
    action = service.registry.check_action(pending.policy, body.action)
    ttl = service.settings.session_ttl_s
    row, replayed = await service.storage.write(  # the clock read in the transaction
        lambda c: hr.answer(c, request_id, who, action=action, now=time.time(), ttl=ttl)
    )
    if not replayed and row.answered_at is not None:
        metrics = service.metrics
        if row.claimed_at == row.answered_at:  # answered without a claim first
            _claimed(service, row)
        metrics.help_answer_seconds.labels(row.policy).observe(row.answered_at - row.created_at)
        metrics.help_answered.labels(row.policy).inc()
        metrics.expert_reports.labels(row.policy).inc()
        service.help_changes.changed()
    return help_out(row, service.registry)


@_change("/{request_id}/release", "Give your claim back: the request is open to the others again")
async def release_help_request(
    request_id: RequestId, who: ExpertDep, service: ServiceDep
) -> HelpRequestOut:
    row = await service.storage.write(lambda c: hr.release(c, request_id, who, now=time.time()))
    service.help_changes.changed()
    return help_out(row, service.registry)
