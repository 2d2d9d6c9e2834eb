"""Per-request bookkeeping: a request id, one JSON log line, and the HTTP metrics.

The log line has the client's address (``client``; behind a proxy, the proxy's), and names
the caller's key (``key``) on /v1, where the API key middleware has put
the caller's identity into the request's state, and ``hula_key_requests_total`` counts each
key's requests by status.
"""

from __future__ import annotations

import logging
import os
import random
import re
import time
from typing import Any

from prometheus_client import Counter
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from hula_service.api.auth import identity_of
from hula_service.api.logs import ACCESS_LOGGER, emit
from hula_service.api.metrics import Metrics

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


class AccessMiddleware:
    """Outermost middleware: sees every answer, errors and refusals included."""

    def __init__(self, app: ASGIApp, *, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics
        self.by_key = Counter(
            "hula_key_requests",
            "Requests that need a key (/v1, /metrics) by the key's name and the answer's status",
            ["key", "status"],
            registry=metrics.registry,
        )

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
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
                self.by_key.labels(identity.name, str(status)).inc()
            emit(log, "request", fields)
