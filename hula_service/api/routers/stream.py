"""A session's steps over one WebSocket: ``/v1/sessions/{id}/stream``.

For a robot that steps a session many times a second: one connection instead of a request per
step. Each message is a step, ``{"index": i, "observation": [...]}`` as the body of ``POST
.../steps``, answered by one message, the same answer that route gives, with the same budget,
idempotency and errors: a retried index (after a dropped connection, say) gets the stored
decision and spends nothing.

- The key is checked at the handshake (the same headers as HTTP); a refusal is the HTTP answer
  to the handshake (401, 403, 404 with problem details), where the server supports that.
- An error is a message holding problem details (``status``, ``code``, ``detail``). A step
  that can be sent again (422 a bad message, 409 a reused index with another observation, 429,
  503) leaves the stream open; one that ends the session's stepping (ended, expired, unknown,
  full) is followed by closing with code 4000 + the status (4409, 4410, 4404).
- Steps are answered in order, one at a time, each once it is committed: a client that sends
  faster than steps commit finds its messages waiting in the connection (back-pressure).
"""

from __future__ import annotations

import logging

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from pydantic_core import to_json

from hula_service.api.auth import authenticate
from hula_service.api.bodies import parse_json, served_limits
from hula_service.api.deps import service_of
from hula_service.api.errors import Forbidden, ServiceError, StepConflict, UnknownSession
from hula_service.api.models import SessionId, StepRequest
from hula_service.api.problems import problem_of, problem_response, validation_failed
from hula_service.api.routers.sessions import session_policy, take_step

router = APIRouter(prefix="/sessions", tags=["sessions"])
log = logging.getLogger("hula.service")
DENIAL = "websocket.http.response"
"""The ASGI extension that lets a handshake be refused with an HTTP answer."""
CLOSE_BASE = 4000
"""A stream closed by an error closes with this plus the error's HTTP status."""


def _recoverable(exc: ServiceError) -> bool:
    """Whether the stream stays open after ``exc``: the same step (or the next) may succeed."""
    return exc.status in (422, 429, 503) or isinstance(exc, StepConflict)


async def _refuse(websocket: WebSocket, exc: ServiceError) -> None:
    if DENIAL in websocket.scope.get("extensions", {}):
        response = problem_response(
            None, status=exc.status, code=exc.code, detail=exc.detail, headers=exc.headers
        )
        await websocket.send_denial_response(response)
    else:  # the server cannot answer the handshake with HTTP: close it with the status
        await websocket.close(code=CLOSE_BASE + exc.status, reason=exc.detail[:120])


@router.websocket("/{session_id}/stream")
async def stream_steps(websocket: WebSocket, session_id: SessionId) -> None:
    service = service_of(websocket)
    try:
        identity = authenticate(websocket.headers, service.keyring)
        if not identity.may("step"):
            raise Forbidden(
                f"key {identity.name!r} has the role {identity.role!r}, which may not step sessions"
            )
        config = await service.storage.config(session_id)
        if not identity.sees(config.owner):
            raise UnknownSession(f"no session {session_id!r}")
        session_policy(service.registry, config.policy)  # 410 where it is no longer served
    except ServiceError as exc:
        await _refuse(websocket, exc)
        return
    await websocket.accept()
    limits = served_limits(websocket)
    try:
        while True:
            raw = await _receive(websocket)
            try:
                session_policy(service.registry, config.policy)  # removed meanwhile: 410
                body = parse_json(raw, StepRequest, limits)
                answer = await take_step(service, identity, config, body)
            except RequestValidationError as exc:
                error: ServiceError = validation_failed(exc)
            except ServiceError as exc:
                error = exc
            else:
                await websocket.send_text(to_json(answer).decode())
                continue
            await websocket.send_text(to_json(problem_of(error)).decode())
            if not _recoverable(error):
                await websocket.close(code=CLOSE_BASE + error.status, reason=error.code)
                return
    except WebSocketDisconnect:
        return


async def _receive(websocket: WebSocket) -> bytes:
    """The next message's bytes, text or binary (a closed connection raises
    :class:`WebSocketDisconnect`)."""
    message = await websocket.receive()
    if message["type"] == "websocket.disconnect":
        raise WebSocketDisconnect(message.get("code", 1000), message.get("reason"))
    text = message.get("text")
    return text.encode() if text is not None else message.get("bytes") or b""
