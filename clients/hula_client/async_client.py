"""The asyncio client, :class:`AsyncHulaClient`, and its :class:`AsyncSession`: a shell that
awaits what :mod:`hula_client._core` builds on an ``httpx.AsyncClient``."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import TypeVar, Unpack

import httpx
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import InvalidStatus

from hula_client._calls import Call, ObservationLike
from hula_client._closing import AsyncClosing
from hula_client._core import Answer, ClientOptions, Core
from hula_client._operations import AsyncShell, ClientOperations, SessionOperations
from hula_client._stream import DROPPED, StreamAttempt, StreamShell
from hula_client.errors import APIError
from hula_client.images import ImageLike, ImageType
from hula_client.models import StepResult

T = TypeVar("T")


class AsyncHulaClient(ClientOperations, AsyncShell, AsyncClosing):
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
        return await self._followed(call, tries.result())

    async def _followed(self, call: Call[T], answer: T) -> T:
        """:meth:`HulaClient._followed <hula_client.HulaClient._followed>`, awaited."""
        if call.follow is None:
            return answer
        try:
            after = call.follow(answer)
            return answer if after is None else await self._run(after)
        except Exception as exc:
            if call.follow_failed is None:
                raise
            raise call.follow_failed(answer, exc) from exc

    async def _answer(self, request: httpx.Request) -> Answer:
        try:
            response = await self._http.send(request)
        except httpx.HTTPError as exc:
            return exc
        return response

    async def aclose(self) -> None:
        await self._http.aclose()


class AsyncSession(SessionOperations[AsyncHulaClient], AsyncShell):
    """:class:`~hula_client.Session` for the asyncio client: its methods return coroutines."""

    async def _run(self, call: Call[T]) -> T:
        return await self.client._run(call)

    def stream(self) -> AsyncStepStream:
        """The session's steps over one WebSocket: ``async with session.stream() as stream:
        await stream.step(observation)``."""
        return AsyncStepStream(self)


class AsyncStepStream(StreamShell[AsyncSession], AsyncClosing):
    """:class:`~hula_client.client.StepStream` for the asyncio client."""

    _ws: ClientConnection | None = None

    async def step(
        self,
        observation: ObservationLike,
        *,
        index: int | None = None,
        image: ImageLike | None = None,
        image_type: ImageType | None = None,
    ) -> StepResult:
        """Decide the next step (or step ``index``), as :meth:`AsyncSession.step` does; its
        ``image`` goes over HTTP to the help request the step opens, if it opens one."""
        attempt = self._stream.attempt(observation, index, image, image_type)
        return await self.session.client._followed(attempt.call, await self._send(attempt))

    async def _send(self, attempt: StreamAttempt) -> StepResult:
        while True:
            try:
                ws = self._ws or await self._open()
                await ws.send(attempt.message)
                reply = await asyncio.wait_for(ws.recv(), self._stream.read_timeout_s)
                return attempt.result(reply)
            except APIError as exc:  # an error answer: the stream may still be open
                await self.session.client._pause(attempt.retry_after(exc))
            except DROPPED as exc:
                await self.aclose()
                await self.session.client._pause(attempt.retry_after(exc))

    async def _open(self) -> ClientConnection:
        try:
            self._ws = await connect(
                self._stream.url,
                additional_headers=self._stream.headers,
                open_timeout=self._stream.open_timeout_s,
                compression=None,  # steps are small: deflating each costs more than it saves
            )
        except InvalidStatus as exc:
            r = exc.response
            raise self._stream.refused(r.status_code, list(r.headers.raw_items()), r.body) from None
        return self._ws

    async def aclose(self) -> None:
        if self._ws is not None:
            ws, self._ws = self._ws, None
            await ws.close()
