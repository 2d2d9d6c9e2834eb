"""The asyncio client, :class:`AsyncHulaClient`, and its :class:`AsyncSession`: a shell that
awaits what :mod:`hula_client._core` builds on an ``httpx.AsyncClient``."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from types import TracebackType
from typing import Self, TypeVar, Unpack

import httpx

from hula_client._calls import Call
from hula_client._core import Answer, ClientOptions, Core
from hula_client._operations import AsyncShell, ClientOperations, SessionOperations
from hula_client._session import SessionState
from hula_client.models import SessionInfo

T = TypeVar("T")


class AsyncHulaClient(ClientOperations, AsyncShell):
    """:class:`~hula_client.HulaClient`'s operations, each returning a coroutine.

    Use it as ``async with AsyncHulaClient(...) as client``, or call :meth:`aclose`.
    """

    def __init__(
        self,
        *,
        transport: httpx.AsyncBaseTransport | None = None,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
        **options: Unpack[ClientOptions],
    ) -> None:
        self._core = Core(**options)
        self._pause = sleep
        self._http = httpx.AsyncClient(transport=transport)
        self._session_class = AsyncSession

    async def _run(self, call: Call[T]) -> T:
        tries = self._core.exchange(call)
        answer = await self._answer(tries.request)
        while (pause := tries.wait_after(answer)) is not None:
            await self._pause(pause)
            answer = await self._answer(tries.request)
        return tries.result()

    async def _answer(self, request: httpx.Request) -> Answer:
        try:
            response = await self._http.send(request)
        except httpx.HTTPError as exc:
            return exc
        return response

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.aclose()


class AsyncSession(SessionOperations, AsyncShell):
    """:class:`~hula_client.Session` for the asyncio client: its methods return coroutines."""

    def __init__(
        self, client: AsyncHulaClient, info: SessionInfo, *, next_index: int | None = None
    ) -> None:
        self.client = client
        self._state = SessionState(info, next_index=next_index)

    async def _run(self, call: Call[T]) -> T:
        return await self.client._run(call)
