"""A session's steps over one WebSocket: ``/v1/sessions/{id}/stream``.

For a robot that steps a session many times a second: one connection instead of a request per
step. Each message is a step, ``{"index": i, "observation": [...]}`` as the body of ``POST
.../steps``, answered by one message, the same answer that route gives, with the same budget,
idempotency and errors: a retried index (after a dropped connection, say) gets the stored
decision and spends nothing. Both are adapters of :mod:`hula_service.api.steps`, which checks
the caller and the session, decides, and stores each step; this module only carries them.

- The key is checked at the handshake (the same headers as HTTP); a refusal is the HTTP answer
  to the handshake (401, 403, 404, 410 with problem details), where the server supports that,
  and is logged as HTTP's refusals are (logger ``hula.auth``).
- An error is a message holding problem details (``status``, ``code``, ``detail``). A step
  that can be sent again (422 a bad message, 409 a reused index with another observation, 429,
  503) leaves the stream open; one that ends the session's stepping (ended, expired, unknown,
  full, its policy removed) is followed by closing with code 4000 + the status (4409, 4410).
- Steps are answered in order, one at a time, each once it is committed: a client that sends
  faster than steps commit finds its messages waiting in the connection (back-pressure).
- Each step counts in ``hula_key_requests_total`` with its answer's status; the stream's access
  line, when it closes, has its steps and close code (:mod:`hula_service.api.http.access`).
"""

from __future__ import annotations

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from pydantic_core import to_json

from hula_service.api import steps
from hula_service.api.deps import service_of
from hula_service.api.errors import ServiceError, StepConflict
from hula_service.api.http.access import key_requests, stream_tally
from hula_service.api.http.bodies import parse_json, served_limits
from hula_service.api.http.problems import (
    WEBSOCKET_DENIAL,
    error_response,
    problem_of,
    validation_failed,
)
from hula_service.api.models import SessionId, StepRequest

router = APIRouter(prefix="/sessions", tags=["sessions"])
CLOSE_BASE = 4000
"""A stream closed by an error closes with this plus the error's HTTP status."""


def _recoverable(exc: ServiceError) -> bool:
    """Whether the stream stays open after ``exc``: the same step (or the next) may succeed."""
    return exc.status in (422, 429, 503) or isinstance(exc, StepConflict)


async def _refuse(websocket: WebSocket, exc: ServiceError) -> None:
    if WEBSOCKET_DENIAL in websocket.scope.get("extensions", {}):
        await websocket.send_denial_response(error_response(websocket, exc))
    else:  # the server cannot answer the handshake with HTTP: close it with the status
        await websocket.close(code=CLOSE_BASE + exc.status, reason=exc.detail[:120])


@router.websocket("/{session_id}/stream")
async def stream_steps(websocket: WebSocket, session_id: SessionId) -> None:
    service = service_of(websocket)
    try:
        caller = steps.caller_of(websocket, service.keyring)
        admitted = await steps.admit(service, caller, session_id)
    except ServiceError as exc:
        await _refuse(websocket, exc)
        return
    await websocket.accept()
    limits = served_limits(websocket)
    tally = stream_tally(websocket.scope)
    requests, key = key_requests(service.metrics), caller.identity.name
    try:
        while True:
            raw = await _receive(websocket)
            try:
                body = parse_json(raw, StepRequest, limits)
                answer = await steps.take(service, admitted, body)
            except RequestValidationError as exc:
                error: ServiceError = validation_failed(exc)
            except ServiceError as exc:
                error = exc
            else:
                tally.steps += 1  # taken (and stored) even where its answer cannot be sent
                requests.count(key, 200)
                await websocket.send_text(to_json(answer).decode())
                continue
            tally.steps += 1
            tally.problems += 1
            requests.count(key, error.status)
            await websocket.send_text(to_json(problem_of(error)).decode())
            if not _recoverable(error):
                await websocket.close(code=CLOSE_BASE + error.status, reason=error.code)
                return
    except WebSocketDisconnect as exc:
        tally.close_code = exc.code
        return


async def _receive(websocket: WebSocket) -> bytes:
    """The next message's bytes, text or binary (a closed connection raises
    :class:`WebSocketDisconnect`)."""
    message = await websocket.receive()
    if message["type"] == "websocket.disconnect":
        raise WebSocketDisconnect(message.get("code", 1000), message.get("reason"))
    text = message.get("text")
    return text.encode() if text is not None else message.get("bytes") or b""
