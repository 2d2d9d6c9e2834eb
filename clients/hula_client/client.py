"""The synchronous client, :class:`HulaClient`, and its :class:`Session`: a shell that sends
what :mod:`hula_client._core` builds over an ``httpx.Client``, and hands back the answers."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from typing import TypeVar, Unpack

import httpx
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

from hula_client._calls import Call, ObservationLike
from hula_client._closing import Closing
from hula_client._core import Answer, ClientOptions, Core
from hula_client._operations import ClientOperations, SessionOperations, SyncShell
from hula_client._stream import DROPPED, StreamAttempt, StreamShell
from hula_client.errors import APIError
from hula_client.images import ImageLike, ImageType
from hula_client.models import StepResult

T = TypeVar("T")


class HulaClient(ClientOperations, SyncShell, Closing):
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
        return self._followed(call, exchange.result())

    def _followed(self, call: Call[T], answer: T) -> T:
        """``answer``, once ``call``'s follow-up (if any) is made: that one's answer; where
        making or sending it fails, ``call.follow_failed``'s error, which keeps ``answer``."""
        if call.follow is None:
            return answer
        try:
            after = call.follow(answer)
            return answer if after is None else self._run(after)
        except Exception as exc:
            if call.follow_failed is None:
                raise
            raise call.follow_failed(answer, exc) from exc

    def _try(self, request: httpx.Request) -> Answer:
        try:
            return self._http.send(request)
        except httpx.HTTPError as exc:
            return exc

    def close(self) -> None:
        self._http.close()


class Session(SessionOperations[HulaClient], SyncShell):
    """One episode's session; it numbers the steps itself, so each can be retried safely."""

    def _run(self, call: Call[T]) -> T:
        return self.client._run(call)

    def stream(self) -> StepStream:
        """The session's steps over one WebSocket: ``with session.stream() as stream:
        stream.step(observation)``, answered as :meth:`step` is, without a request each."""
        return StepStream(self)


class StepStream(StreamShell[Session], Closing):
    """A session's step stream; a dropped connection is opened again and the step resent."""

    _ws: ClientConnection | None = None

    def __init__(self, session: Session) -> None:
        super().__init__(session)
        self._open_ws = contextlib.ExitStack()  # websockets' connect() is a context manager

    def step(
        self,
        observation: ObservationLike,
        *,
        index: int | None = None,
        image: ImageLike | None = None,
        image_type: ImageType | None = None,
    ) -> StepResult:
        """Decide the next step (or step ``index``), as :meth:`Session.step` does; its
        ``image`` goes over HTTP to the help request the step opens, if it opens one."""
        attempt = self._stream.attempt(observation, index, image, image_type)
        return self.session.client._followed(attempt.call, self._send(attempt))

    def _send(self, attempt: StreamAttempt) -> StepResult:
        while True:
            try:
                ws = self._ws or self._open()
                ws.send(attempt.message)
                return attempt.result(ws.recv(timeout=self._stream.read_timeout_s))
            except APIError as exc:  # an error answer: the stream may still be open
                self.session.client._sleep(attempt.retry_after(exc))
            except DROPPED as exc:
                self.close()
                self.session.client._sleep(attempt.retry_after(exc))

    def _open(self) -> ClientConnection:
        try:
            self._ws = self._open_ws.enter_context(
                connect(
                    self._stream.url,
                    additional_headers=self._stream.headers,
                    open_timeout=self._stream.open_timeout_s,
                    compression=None,  # steps are small: deflating costs more than it saves
                )
            )
        except InvalidStatus as exc:
            r = exc.response
            raise self._stream.refused(r.status_code, list(r.headers.raw_items()), r.body) from None
        return self._ws

    def close(self) -> None:
        self._ws = None
        self._open_ws.close()
