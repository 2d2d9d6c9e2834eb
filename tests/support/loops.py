"""What the tests of the connection watch share (hula_service.api.http.deadlines and
connections): a server protocol that upgrades as uvicorn's does, and the event loops to run
them on."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import cast

from hula_service.api.http import deadlines


class Upgrading(asyncio.Protocol):
    """Hands its transport to an echoing protocol once told ``UPGRADE``, as uvicorn does to its
    WebSocket protocol."""

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.Transport, transport)  # uvloop's is none by class

    def data_received(self, data: bytes) -> None:
        if data.startswith(b"UPGRADE"):
            self.transport.set_protocol(Echo(self.transport))


class Echo(asyncio.Protocol):
    def __init__(self, transport: asyncio.Transport) -> None:
        self.transport = transport

    def data_received(self, data: bytes) -> None:
        self.transport.write(data)


LOOPS: list[Callable[[], asyncio.AbstractEventLoop]] = [deadlines.new_event_loop]
if deadlines._LOOP is not deadlines._AsyncioLoop:
    LOOPS.append(deadlines._AsyncioLoop)  # the fallback without uvloop too
