"""The synchronous client, :class:`HulaClient`, and its :class:`Session`: a shell that sends
what :mod:`hula_client._core` builds over an ``httpx.Client``, and hands back the answers."""

from __future__ import annotations

import time
from collections.abc import Callable
from types import TracebackType
from typing import Self, TypeVar, Unpack

import httpx

from hula_client._calls import Call
from hula_client._core import Answer, ClientOptions, Core
from hula_client._operations import ClientOperations, SessionOperations, SyncShell
from hula_client._session import SessionState
from hula_client.models import SessionInfo

T = TypeVar("T")


class HulaClient(ClientOperations, SyncShell):
    """A client of the HULA service (options: :class:`~hula_client._core.ClientOptions`).

    ``transport`` replaces the network (``httpx.MockTransport`` in tests) and ``sleep`` the
    waits between tries. Failed calls raise :class:`~hula_client.errors.HulaError`;
    connection errors, 429 and 5xx answers are retried as ``retry`` says.
    """

    def __init__(
        self,
        *,
        transport: httpx.BaseTransport | None = None,
        sleep: Callable[[float], None] = time.sleep,
        **options: Unpack[ClientOptions],
    ) -> None:
        self._core = Core(**options)
        self._sleep = sleep
        self._http = httpx.Client(transport=transport)
        self._session_class = Session

    def _run(self, call: Call[T]) -> T:
        exchange = self._core.exchange(call)
        while (wait := exchange.wait_after(self._try(exchange.request))) is not None:
            self._sleep(wait)
        return exchange.result()

    def _try(self, request: httpx.Request) -> Answer:
        try:
            return self._http.send(request)
        except httpx.HTTPError as exc:
            return exc

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class Session(SessionOperations, SyncShell):
    """One episode's session; it numbers the steps itself, so each can be retried safely."""

    def __init__(
        self, client: HulaClient, info: SessionInfo, *, next_index: int | None = None
    ) -> None:
        self.client = client
        self._state = SessionState(info, next_index=next_index)

    def _run(self, call: Call[T]) -> T:
        return self.client._run(call)
