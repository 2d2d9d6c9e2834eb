"""A deadline for every request to arrive whole (``HULA_TIMEOUT_REQUEST_S``).

uvicorn times out a keep-alive connection idle after an answer, but not one that sends nothing
after it opens, or half a request (headers or body a byte at a time: "slowloris"); such a
connection would be held for ever. Two parts, both through public interfaces:

- :class:`DeadlineH11` and :class:`DeadlineHttpTools`, the HTTP protocols ``hula serve`` hands
  uvicorn (its ``http`` option takes an ``asyncio.Protocol`` class): each wraps uvicorn's own
  protocol and arms a timer when a connection opens and when the first byte of a request
  arrives. When it fires, the connection is closed.
- :class:`DeadlineMiddleware`, the outermost ASGI middleware: it tells a connection's timer that
  its request has arrived (the head, and then the whole body), so that the time the application
  takes to answer is never counted.

The two meet through the connection's addresses, which uvicorn puts in the ASGI scope
(``client``, ``server``); uvicorn's proxy-header rewriting of ``client`` therefore runs inside
this middleware, not in uvicorn (see :func:`hula_service.api.app.app_from_env`).
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any, ClassVar

from starlette.types import ASGIApp, Message, Receive, Scope, Send
from uvicorn.protocols.http.h11_impl import H11Protocol
from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

log = logging.getLogger("hula.deadlines")

Addresses = tuple[tuple[str, int], tuple[str, int]]

_seconds: float = 0.0  # set by configure() in each worker before it serves; 0: no deadline
_open: dict[Addresses, _DeadlineProtocol] = {}  # this worker's connections, by their addresses


def configure(seconds: float) -> None:
    """Give this process's connections ``seconds`` to deliver each request (0: for ever)."""
    if seconds < 0:
        raise ValueError(f"a request deadline must be 0 (none) or more seconds, not {seconds}")
    global _seconds
    _seconds = float(seconds)


def _address(info: Any) -> tuple[str, int] | None:
    """``(host, port)`` of a socket address, as uvicorn writes it in the scope."""
    if isinstance(info, (tuple, list)) and len(info) >= 2:
        return (str(info[0]), int(info[1]))
    return None  # a Unix socket: no port to tell connections apart


class _DeadlineProtocol(asyncio.Protocol):
    """uvicorn's HTTP protocol with a timer for the request on its way in."""

    inner: ClassVar[type[asyncio.Protocol]]

    def __init__(self, **kwargs: Any) -> None:
        self._protocol = self.inner(**kwargs)
        self._loop: asyncio.AbstractEventLoop = kwargs.get("_loop") or asyncio.get_event_loop()
        self._transport: asyncio.Transport | None = None
        self._key: Addresses | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._between_requests = True

    # -- the timer -------------------------------------------------------------------------

    def arm(self) -> None:
        if self._timer is None and self._key is not None:
            self._timer = self._loop.call_later(_seconds, self._expire)

    def disarm(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def request_started(self) -> None:
        self._between_requests = False

    def request_answered(self) -> None:
        self._between_requests = True

    def _expire(self) -> None:
        self._timer = None
        transport = self._transport
        if transport is None or transport.is_closing():
            return
        client = self._key[0] if self._key else None
        log.info("closed a connection from %s: no whole request in %g s", client, _seconds)
        transport.close()  # no answer, as nginx's client_header_timeout: the client may be gone

    # -- asyncio.Protocol, passed on to uvicorn's protocol ---------------------------------

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        if _seconds > 0:
            client = _address(transport.get_extra_info("peername"))
            server = _address(transport.get_extra_info("sockname"))
            if client is not None and server is not None:
                self._transport = transport  # type: ignore[assignment]
                self._key = (client, server)
                _open[self._key] = self
                self.arm()
        self._protocol.connection_made(transport)

    def data_received(self, data: bytes) -> None:
        if self._between_requests:
            self.arm()  # the first byte of a request: a no-op while the timer runs
        self._protocol.data_received(data)

    def eof_received(self) -> bool | None:
        return self._protocol.eof_received()

    def connection_lost(self, exc: Exception | None) -> None:
        self.disarm()
        if self._key is not None and _open.get(self._key) is self:
            del _open[self._key]
        self._transport = None
        self._protocol.connection_lost(exc)

    def pause_writing(self) -> None:
        self._protocol.pause_writing()

    def resume_writing(self) -> None:
        self._protocol.resume_writing()


class DeadlineH11(_DeadlineProtocol):
    """uvicorn's h11 protocol (``HULA_HTTP=h11``) with the request deadline."""

    inner = H11Protocol


class DeadlineHttpTools(_DeadlineProtocol):
    """uvicorn's httptools protocol (``HULA_HTTP=httptools``) with the request deadline."""

    inner = HttpToolsProtocol


PROTOCOLS: dict[str, type[asyncio.Protocol]] = {"h11": DeadlineH11, "httptools": DeadlineHttpTools}


def _has_body(scope: Scope) -> bool:
    for name, value in scope["headers"]:
        if name == b"content-length":
            return value.strip() not in (b"0", b"")
        if name == b"transfer-encoding":
            return True
    return False


class DeadlineMiddleware:
    """Stops a connection's request timer once the request is in (outermost middleware)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        connection = None
        if scope["type"] == "http" and _open:
            client, server = scope.get("client"), scope.get("server")
            if client is not None and server is not None:
                connection = _open.get(((client[0], client[1]), (server[0], server[1])))
        if connection is None:
            await self.app(scope, receive, send)
            return
        connection.request_started()
        if not _has_body(scope):
            connection.disarm()  # the head is all there is
        timed = connection

        async def receive_body() -> Message:
            message = await receive()
            if message["type"] != "http.request" or not message.get("more_body", False):
                timed.disarm()  # the whole body is in (or the client left)
            return message

        async def send_answer(message: Message) -> None:
            if message["type"] == "http.response.start":
                timed.disarm()  # an answer before the whole body (413, 401): the clock stops
            elif message["type"] == "http.response.body" and not message.get("more_body", False):
                timed.request_answered()
            await send(message)

        await self.app(scope, receive_body, send_answer)
