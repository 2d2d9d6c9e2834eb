"""A session's step stream (``/v1/sessions/{id}/stream``), shared by the sync and the async
shells (:class:`~hula_client.client.StepStream` and
:class:`~hula_client.async_client.AsyncStepStream`): no I/O here.

A message is a step's body, as ``POST .../steps`` takes it; the answer is read exactly as that
route's answer is (:class:`~hula_client._session.SessionState` numbers the steps, and an error
answer raises its :class:`~hula_client.errors.APIError`). When the connection drops, the shell
opens a new one and sends the same step again, which the service answers from what it stored:
nothing is spent twice.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any, Generic, TypeVar

import httpx
from websockets.exceptions import ConnectionClosed

from hula_client import _calls as calls
from hula_client._calls import Call, ObservationLike
from hula_client._core import Core
from hula_client._session import SessionState
from hula_client.errors import APIError, HulaError, RequestTimedOut, ServiceUnreachable
from hula_client.images import ImageLike, ImageType
from hula_client.models import StepResult

if TYPE_CHECKING:
    from hula_client._operations import SessionOperations

S = TypeVar("S", bound="SessionOperations[Any]")

PROBLEM_JSON = "application/problem+json"
DROPPED = (ConnectionClosed, OSError, TimeoutError)
"""What a connection that failed (or an answer that did not come in time) raises."""


class StreamCore:
    """Where a session's stream goes, and how its messages and answers are made and read."""

    def __init__(self, core: Core, state: SessionState) -> None:
        self._core = core
        self._state = state
        base = httpx.URL(core.base_url)
        scheme = "wss" if base.scheme == "https" else "ws"
        path = f"/v1/sessions/{calls.segment('session_id', state.info.id)}/stream"
        self.url = str(
            base.copy_with(scheme=scheme, raw_path=base.raw_path.rstrip(b"/") + path.encode())
        )
        self.headers = {k: v for k, v in core.headers.items() if k.lower() != "accept"}
        timeout = core.timeout
        self.open_timeout_s = timeout.connect
        self.read_timeout_s = timeout.read
        self.attempts = core.retry.attempts

    def attempt(
        self,
        observation: ObservationLike,
        index: int | None,
        image: ImageLike | None = None,
        image_type: ImageType | None = None,
    ) -> StreamAttempt:
        """The tries of one step: the index is fixed now, so every try sends the same step
        (and its ``image`` goes, over HTTP, to the help request it opens)."""
        call = self._state.step(observation, index=index, image=image, image_type=image_type)
        return StreamAttempt(self._core, self.url, call)

    def refused(self, status: int, headers: Any, body: bytes | bytearray) -> HulaError:
        """The error for a handshake the service answered with ``status`` (401, 403, 404, ...)."""
        response = httpx.Response(
            status, headers=headers, content=bytes(body), request=httpx.Request("GET", self.url)
        )
        return calls.api_error(response)


class StreamShell(Generic[S]):
    """What both shells of a step stream start from: the session, and its :class:`StreamCore`."""

    def __init__(self, session: S) -> None:
        self.session = session
        self._stream = StreamCore(session.client._core, session._state)


class StreamAttempt:
    """One step over the stream: its message, reading its answer, waiting between tries."""

    def __init__(self, core: Core, url: str, call: Call[StepResult]) -> None:
        self._core = core
        self._url = url
        self.call = call
        """The step's call: its body is the message, its reader reads the answer, and its
        follow-up (the image, if it opened a help request) goes over HTTP."""
        self.message = json.dumps(call.body)
        self.tries = 0

    def result(self, reply: str | bytes) -> StepResult:
        """The step's answer (a problem message raises its error)."""
        text = reply.decode() if isinstance(reply, bytes) else reply
        status = 200
        try:
            data = json.loads(text)
        except ValueError:
            data = None
        problem = isinstance(data, dict) and "type" in data and isinstance(data.get("status"), int)
        if problem:
            status = int(data["status"])
        response = httpx.Response(
            status,
            content=text.encode(),
            headers={"content-type": PROBLEM_JSON if problem else "application/json"},
            request=httpx.Request("POST", self._url),
        )
        return self.call.read(response)

    def wait_after(self, error: BaseException) -> float | None:
        """Seconds to wait before sending the step again (on a new connection, if ``error``
        is the connection's), or ``None``: raise. An error answer is sent again where an HTTP
        step's would be (429, 503), a failed connection always (the step is idempotent)."""
        self.tries += 1
        retry = self._core.retry
        if self.tries >= retry.attempts:
            return None
        if isinstance(error, APIError) and not retry.retries_status(
            error.status_code, idempotent=True
        ):
            return None
        return retry.delay(self.tries, self._core.rng)

    def retry_after(self, error: BaseException) -> float:
        """:meth:`wait_after`'s seconds; where the step is not sent again, raises: an error
        answer as it is, a failed connection as the client's error."""
        wait = self.wait_after(error)
        if wait is not None:
            return wait
        if isinstance(error, APIError):
            raise error
        raise self.failure(error) from error

    def failure(self, error: BaseException) -> HulaError:
        kind = RequestTimedOut if isinstance(error, TimeoutError) else ServiceUnreachable
        tries = f" ({self.tries} tries)" if self.tries > 1 else ""
        return kind(f"stream {self._url}: {error!r}{tries}")
