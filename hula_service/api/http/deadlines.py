"""A deadline for every request to arrive whole (``HULA_TIMEOUT_REQUEST_S``).

uvicorn times out a keep-alive connection idle after an answer, but has no timeout for one that
sends nothing after it opens, or half a request (headers or body a byte at a time: "slowloris");
such a connection would be held for ever. Two parts, both through public interfaces:

- :func:`new_event_loop`, the event loop ``hula serve`` hands uvicorn (its ``loop`` setting takes
  a loop factory as ``"module:callable"``): uvloop's (asyncio's without uvloop), whose
  ``create_server`` wraps each connection's protocol, whatever it is, in a :class:`_Watch`. The
  watch arms a timer when the connection opens and when the first byte of a request arrives;
  when it fires, the connection is closed, unless its transport has been handed to another
  protocol (``transport.get_protocol()``): a WebSocket upgrade is no request on its way in any
  more, and a step stream lives as long as its robot does.
- :class:`DeadlineMiddleware`, the outermost ASGI middleware: it tells a connection's watch that
  its request has arrived (the head, and then the whole body), so that the time the application
  takes to answer is never counted (long polls, server-sent events), that it is answered,
  and that a WebSocket handshake has arrived, which ends the deadline.

The watch also keeps each connection's place in the book of :mod:`hula_service.api.http.connections`
(the cap per client address, ``HULA_MAX_CONNECTIONS_PER_CLIENT``): it tells it when a connection
opens (which may close another, idle one, or refuse this one: closed at once, and never passed
to uvicorn's protocol), when a request's first bytes arrive and when it is answered, when it
becomes a stream, and when it goes (for a stream, when its application call ends: its
transport's callbacks go to uvicorn's WebSocket protocol from the upgrade on).

Why there: the application is called only once the headers are in, so no ASGI middleware can
time them; uvicorn's protocol classes and their constructor are its internals, while asyncio's
``create_server(protocol_factory)`` and ``Protocol``/``Transport`` are public and stable, and the
watch knows nothing of uvicorn but them. Other servers were no better: Hypercorn's
``read_timeout`` and keep-alive timer restart with every read (a byte a second holds them), and
Granian's http1 header-read timeout would come with a change of server under all that uvicorn
does for the service (its h11 header cap, per-worker concurrency limit, WebSocket handshake
denials, graceful stop), for a timer that fits in this module.

The two parts meet through the connection's addresses, which uvicorn puts in the ASGI scope
(``client``, ``server``); uvicorn's proxy-header rewriting of ``client`` therefore runs inside
this middleware, not in uvicorn (see :func:`hula_service.api.app.app_from_env`).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from hula_service.api.http import connections

log = logging.getLogger("hula.deadlines")

LOOP = "hula_service.api.http.deadlines:new_event_loop"
"""uvicorn's ``loop`` setting for :func:`new_event_loop`."""

Addresses = tuple[tuple[str, int], tuple[str, int]]

_seconds: float = 0.0  # set by configure() in each worker before it serves; 0: no deadline
_open: dict[Addresses, _Watch] = {}  # this worker's watched connections, by their addresses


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


class _Watch(asyncio.Protocol):
    """A connection's protocol, passed every call, with a timer for the request on its way in
    and the connection's place in the book of :mod:`hula_service.api.http.connections`."""

    __slots__ = (
        "_inner",
        "_key",
        "_loop",
        "_refused",
        "_requests",
        "_slot",
        "_timed",
        "_timer",
        "_transport",
    )

    def __init__(self, inner: asyncio.Protocol, loop: asyncio.AbstractEventLoop) -> None:
        self._inner = inner
        self._loop = loop
        self._transport: asyncio.BaseTransport | None = None
        self._key: Addresses | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._timed = False  # a deadline applies (none once upgraded)
        self._requests = 0  # in flight, as the middleware tells: 0 between requests
        self._slot: connections.Slot | None = None
        self._refused = False  # closed at once for its client's cap: passed to nobody

    # -- the timer, and what the middleware tells it ---------------------------------------

    def arm(self) -> None:
        if self._timer is None and self._timed:
            self._timer = self._loop.call_later(_seconds, self._expire)

    def disarm(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def request_started(self) -> None:
        self._requests += 1
        if self._slot is not None:
            connections.busy(self._slot)

    def request_done(self) -> None:
        """A request is answered (or its application call is over), once per request."""
        self._requests = max(self._requests - 1, 0)
        if self._requests == 0 and self._slot is not None:
            connections.idle(self._slot)

    def upgraded(self) -> None:
        """The connection is a WebSocket now: no more requests, no more deadline; it stays
        in the book (never closed for room) until :meth:`stream_ended`."""
        self.disarm()
        self._timed = False
        self._forget()
        if self._slot is not None:
            connections.upgraded(self._slot)

    def stream_ended(self) -> None:
        if self._slot is not None:
            connections.release(self._slot)
            self._slot = None

    def _forget(self) -> None:
        if self._key is not None and _open.get(self._key) is self:
            del _open[self._key]

    def _expire(self) -> None:
        self._timer = None
        transport = self._transport
        if transport is None or transport.is_closing():
            self._timed = False  # closed: connection_lost() is on its way
            return
        if transport.get_protocol() is not self:  # handed to another protocol: upgraded
            self.upgraded()  # not ours to cut; the book forgets it once it is closed
            return
        client = self._key[0] if self._key else None
        log.info("closed a connection from %s: no whole request in %g s", client, _seconds)
        transport.close()  # no answer, as nginx's client_header_timeout: the client may be gone

    # -- asyncio.Protocol, passed on ---------------------------------------------------------

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        counted = connections.active()
        if _seconds > 0 or counted:
            client = _address(transport.get_extra_info("peername"))
            server = _address(transport.get_extra_info("sockname"))
            if client is not None and server is not None:
                if counted:
                    self._slot = connections.admit(client[0], transport, self, self._loop)
                    if self._slot is None:
                        self._refused = True
                        transport.close()  # its client holds its cap, none of them idle
                        return
                self._transport = transport
                self._key = (client, server)
                _open[self._key] = self
                self._timed = _seconds > 0
                self.arm()
        self._inner.connection_made(transport)

    def data_received(self, data: bytes) -> None:
        if self._refused:
            return
        if self._requests == 0:  # the first bytes of a request (or more of them)
            self.arm()  # a no-op while the timer runs
            if self._slot is not None:
                connections.busy(self._slot)  # on its way in: not to be closed for room
        self._inner.data_received(data)

    def eof_received(self) -> bool | None:
        if self._refused:
            return None
        return self._inner.eof_received()

    def connection_lost(self, exc: Exception | None) -> None:
        self.disarm()
        self._forget()
        self.stream_ended()
        self._transport = None
        if not self._refused:
            self._inner.connection_lost(exc)

    def pause_writing(self) -> None:
        if not self._refused:
            self._inner.pause_writing()

    def resume_writing(self) -> None:
        if not self._refused:
            self._inner.resume_writing()


def _watching(
    factory: Callable[[], asyncio.BaseProtocol], loop: asyncio.AbstractEventLoop
) -> Callable[[], asyncio.BaseProtocol]:
    def watched() -> asyncio.BaseProtocol:
        protocol = factory()
        if isinstance(protocol, asyncio.Protocol):  # uvicorn's are; a buffered one is left be
            return _Watch(protocol, loop)
        return protocol

    return watched


class _AsyncioLoop(asyncio.SelectorEventLoop):
    """asyncio's selector loop, its servers' connections watched."""

    async def create_server(  # type: ignore[override]  # every overload's arguments, passed on
        self, protocol_factory: Callable[[], asyncio.BaseProtocol], *args: Any, **kwargs: Any
    ) -> asyncio.AbstractServer:
        return await super().create_server(_watching(protocol_factory, self), *args, **kwargs)


_LOOP: type[asyncio.AbstractEventLoop] = _AsyncioLoop
try:
    from uvloop import Loop as _UvLoopBase
except ImportError:  # no uvloop (Windows): asyncio's loop, as uvicorn's "auto" picks
    pass
else:

    class _UvLoop(_UvLoopBase):
        """uvloop's loop (uvicorn's choice where it is installed), its servers' connections
        watched."""

        async def create_server(  # type: ignore[override]  # as _AsyncioLoop's
            self, protocol_factory: Callable[[], asyncio.BaseProtocol], *args: Any, **kwargs: Any
        ) -> asyncio.AbstractServer:
            return await super().create_server(_watching(protocol_factory, self), *args, **kwargs)

    _LOOP = _UvLoop


def new_event_loop() -> asyncio.AbstractEventLoop:
    """A new event loop whose servers keep the request deadline (uvicorn's ``loop``)."""
    return _LOOP()


def _has_body(scope: Scope) -> bool:
    for name, value in scope["headers"]:
        if name == b"content-length":
            return value.strip() not in (b"0", b"")
        if name == b"transfer-encoding":
            return True
    return False


class DeadlineMiddleware:
    """Stops a connection's request timer once the request is in, and tells its watch when it
    is answered and when a stream ends (outermost middleware)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        connection = None
        if scope["type"] in ("http", "websocket") and _open:
            client, server = scope.get("client"), scope.get("server")
            if client is not None and server is not None:
                connection = _open.get(((client[0], client[1]), (server[0], server[1])))
        if connection is None:
            await self.app(scope, receive, send)
            return
        if scope["type"] == "websocket":
            connection.upgraded()  # the handshake is in; the stream is the robot's business
            try:
                await self.app(scope, receive, send)
            finally:
                connection.stream_ended()
            return
        connection.request_started()
        if not _has_body(scope):
            connection.disarm()  # the head is all there is
        timed = connection
        done = False

        def answered() -> None:
            nonlocal done
            if not done:
                done = True
                timed.request_done()

        async def receive_body() -> Message:
            message = await receive()
            if message["type"] != "http.request" or not message.get("more_body", False):
                timed.disarm()  # the whole body is in (or the client left)
            return message

        async def send_answer(message: Message) -> None:
            if message["type"] == "http.response.start":
                timed.disarm()  # an answer before the whole body (413, 401): the clock stops
            await send(message)
            if message["type"] == "http.response.body" and not message.get("more_body", False):
                answered()

        try:
            await self.app(scope, receive_body, send_answer)
        finally:
            answered()  # an answer uvicorn gave (a 500), or none: the request is over all the same
