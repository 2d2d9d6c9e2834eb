"""Per-request bookkeeping: a request id, one JSON log line, and the HTTP metrics.

The log line has the client's address (``client``; behind a proxy, the proxy's), and names
the caller's key (``key``) on /v1, where the API key middleware has put
the caller's identity into the request's state, and ``hula_key_requests_total`` counts each
key's requests by status (:func:`key_requests`).

A WebSocket (a step stream) gets a request id too, sent back in its handshake's answer (or its
refusal), and one line when it closes (``"msg": "stream"``): the handshake's status (101
accepted, or the refusal's), its duration, the steps it answered (``steps``; ``problems``
of them answered with an error) and its close code (``close_code``: the server's, e.g. 4409,
or the client's, 1000; 1005 or 1006 where the connection dropped). Each streamed step counts in
``hula_key_requests_total`` as a request, with its answer's status (200, or the problem's).
"""

from __future__ import annotations

import logging
import os
import random
import re
import time
import weakref
from dataclasses import dataclass
from typing import Any

from prometheus_client import Counter
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from hula_service.api.http.logs import ACCESS_LOGGER, emit
from hula_service.api.metrics import Metrics
from hula_service.api.security.auth import identity_of

REQUEST_ID_HEADER = b"x-request-id"
_GOOD_ID = re.compile(rb"^[A-Za-z0-9._-]{1,128}$")
log = logging.getLogger(ACCESS_LOGGER)


class _Ids:
    """Request ids: 128 random bits each, from a generator seeded from the OS once per process.

    Not ``os.urandom`` per request: its system call lets go of the GIL, and the event loop
    then waits for the writer thread to hand it back (up to the 5 ms switch interval), a
    stall on every request. An id need only be unique, not unguessable.
    """

    def __init__(self) -> None:
        self.reseed()
        os.register_at_fork(after_in_child=self.reseed)  # a forked worker: ids of its own

    def reseed(self) -> None:
        self._rng = random.Random(os.urandom(32))

    def new(self) -> str:
        return f"{self._rng.getrandbits(128):032x}"


_ids = _Ids()


def _request_id(scope: Scope) -> str:
    for name, value in scope["headers"]:
        if name == REQUEST_ID_HEADER and _GOOD_ID.match(value):
            return str(value.decode("ascii"))
    return _ids.new()


class KeyRequests:
    """``hula_key_requests_total``: each key's requests (/v1, /metrics; a stream's steps) by the
    answer's status."""

    def __init__(self, metrics: Metrics) -> None:
        self.counter = Counter(
            "hula_key_requests",
            "Requests that need a key (/v1, /metrics; each step of a stream) by the key's name "
            "and the answer's status",
            ["key", "status"],
            registry=metrics.registry,
        )
        self._children: dict[tuple[str, int], Any] = {}

    def count(self, key: str, status: int) -> None:
        child = self._children.get((key, status))
        if child is None:  # labels() takes a lock and builds a key: once per series
            child = self._children[(key, status)] = self.counter.labels(key, str(status))
        child.inc()


_key_requests: weakref.WeakKeyDictionary[Metrics, KeyRequests] = weakref.WeakKeyDictionary()


def key_requests(metrics: Metrics) -> KeyRequests:
    """The per-key request counter of ``metrics``' registry (made on first use)."""
    found = _key_requests.get(metrics)
    if found is None:
        found = _key_requests[metrics] = KeyRequests(metrics)
    return found


STREAM_TALLY = "stream_tally"
"""The key of a WebSocket's :class:`StreamTally` in its ASGI scope's ``state``."""


@dataclass
class StreamTally:
    """What a stream answered, for its access line: steps, and those answered with a problem."""

    steps: int = 0
    problems: int = 0
    close_code: int | None = None
    """Where the stream found the connection closed (a failed send) without a close message."""


def stream_tally(scope: Scope) -> StreamTally:
    """The tally of a WebSocket's scope (the access middleware's, or a fresh one without it)."""
    state = scope.setdefault("state", {})
    tally = state.get(STREAM_TALLY)
    if not isinstance(tally, StreamTally):
        tally = state[STREAM_TALLY] = StreamTally()
    return tally


class AccessMiddleware:
    """Outermost middleware: sees every answer, errors and refusals included."""

    def __init__(self, app: ASGIApp, *, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics
        self.by_key = key_requests(metrics)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "websocket":
            await self._stream(scope, receive, send)
            return
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        rid = _request_id(scope)
        scope.setdefault("state", {})["request_id"] = rid
        status = 500

        async def send_with_id(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
                message["headers"] = [
                    *message.get("headers", []),
                    (REQUEST_ID_HEADER, rid.encode()),
                ]
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            seconds = time.perf_counter() - start
            route = scope.get("route")
            template = getattr(route, "path", None) or "unmatched"
            method = scope["method"]
            client = scope.get("client")
            self.metrics.observe_request(method, template, status, seconds)
            fields: dict[str, Any] = {
                "method": method,
                "path": scope["path"],
                "status": status,
                "duration_ms": round(seconds * 1000, 3),
                "request_id": rid,
                "client": client[0] if client else None,
            }
            identity = identity_of(scope)
            if identity is not None:
                fields["key"] = identity.name
                self.by_key.count(identity.name, status)
            emit(log, "request", fields)

    async def _stream(self, scope: Scope, receive: Receive, send: Send) -> None:
        """A WebSocket: its request id, and its line once it closes."""
        start = time.perf_counter()
        rid = _request_id(scope)
        state = scope.setdefault("state", {})
        state["request_id"] = rid
        tally = state[STREAM_TALLY] = StreamTally()
        id_header = (REQUEST_ID_HEADER, rid.encode())
        status = 500  # nothing answered: the handler failed before the handshake was
        close_code: int | None = None

        async def send_with_id(message: Message) -> None:
            nonlocal status, close_code
            kind = message["type"]
            if kind in ("websocket.accept", "websocket.http.response.start"):
                status = 101 if kind == "websocket.accept" else message["status"]
                message["headers"] = [*message.get("headers", []), id_header]
            elif kind == "websocket.close":
                if close_code is None:
                    close_code = int(message.get("code", 1000))
                if status == 500:  # closed before it was accepted: the server answers 403
                    status = 403
            await send(message)

        async def receive_close() -> Message:
            nonlocal close_code
            message = await receive()
            if message["type"] == "websocket.disconnect" and close_code is None:
                close_code = int(message.get("code", 1005))
            return message

        failed = False
        try:
            await self.app(scope, receive_close, send_with_id)
        except BaseException:
            failed = True
            raise
        finally:
            if close_code is None and status == 101:  # not closed by a message either way
                # dropped while an answer was sent (the stream saw it), or closed by the server
                # as the handler returned (1000) or failed (1011)
                close_code = tally.close_code or (1011 if failed else 1000)
            client = scope.get("client")
            fields: dict[str, Any] = {
                "method": "GET",
                "path": scope["path"],
                "status": status,
                "duration_ms": round((time.perf_counter() - start) * 1000, 3),
                "request_id": rid,
                "client": client[0] if client else None,
                "steps": tally.steps,
                "problems": tally.problems,
                "close_code": close_code,
            }
            identity = identity_of(scope)
            if identity is not None:
                fields["key"] = identity.name
                if status != 101:  # a refused handshake counts as a request; a stream's steps do
                    self.by_key.count(identity.name, status)
            emit(log, "stream", fields)
