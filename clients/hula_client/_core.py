"""The client's core, shared by :class:`~hula_client.HulaClient` and
:class:`~hula_client.AsyncHulaClient`: no I/O here.

:class:`Core` turns a :class:`~hula_client._calls.Call` into the ``httpx.Request`` to send
(URL, headers, body, timeout) and starts an :class:`Exchange`, which decides after each try
whether to send the same request again, after how long, or to stop and read the answer. A
shell only sends ``exchange.request``, hands what came back (a response or an httpx error) to
``exchange.wait_after``, sleeps as told, and finally returns ``exchange.result()``.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from typing import Generic, TypedDict, TypeVar

import httpx

from hula_client._calls import Call
from hula_client.errors import (
    HulaError,
    InvalidArgument,
    InvalidArgumentType,
    RequestTimedOut,
    ServiceUnreachable,
)
from hula_client.retry import Retry, retry_after

T = TypeVar("T")
DEFAULT_URL = "http://127.0.0.1:8000"
USER_AGENT = "hula-client/0.1"
Answer = httpx.Response | httpx.HTTPError
"""What one try brings back: a response (any status), or the httpx error raised instead."""


class ClientOptions(TypedDict, total=False):
    """The keyword arguments both clients take, besides ``transport`` and ``sleep``."""

    base_url: str
    api_key: str | None
    """Sent as ``Authorization: Bearer <key>``."""
    timeout: float | httpx.Timeout
    """Seconds per request (or an ``httpx.Timeout``)."""
    retry: Retry | None
    headers: Mapping[str, str] | None
    """More headers for every request."""
    seed: int | None
    """Seeds the client's own random numbers (the jitter of its waits)."""


class Core:
    """Where the requests go and how they are sent again: everything but the sending."""

    def __init__(
        self,
        *,
        base_url: str = DEFAULT_URL,
        api_key: str | None = None,
        timeout: float | httpx.Timeout = 10.0,
        retry: Retry | None = None,
        headers: Mapping[str, str] | None = None,
        seed: int | None = None,
    ) -> None:
        self.base_url = _base_url(base_url)
        self.retry = retry if retry is not None else Retry()
        if not isinstance(self.retry, Retry):
            raise InvalidArgumentType(f"retry is a hula_client.Retry, got {retry!r}")
        self.rng = random.Random(seed)
        """The jitter's source: this client's alone, so a seed makes its waits repeatable."""
        self.timeout = _timeout(timeout)
        self.headers = {
            "User-Agent": USER_AGENT,
            "Accept": "application/json, application/problem+json",
        }
        if api_key:
            self.headers["Authorization"] = f"Bearer {api_key}"
        self.headers.update(headers or {})

    def request(self, call: Call[T]) -> httpx.Request:
        """The request that sends ``call``, with this client's headers and timeout."""
        timeout = self.timeout.as_dict()
        read = timeout.get("read")
        if call.holds_s and read is not None:
            timeout["read"] = read + call.holds_s
        if call.content is not None:  # bytes as they are (an image), of their own type
            kind = call.content_type or "application/octet-stream"
            headers = {**self.headers, "Content-Type": kind}
            return httpx.Request(
                call.method,
                self.base_url + call.path,
                content=call.content,
                headers=headers,
                extensions={"timeout": timeout},
            )
        return httpx.Request(
            call.method,
            self.base_url + call.path,
            json=call.body,
            headers=self.headers,
            extensions={"timeout": timeout},
        )

    def exchange(self, call: Call[T]) -> Exchange[T]:
        return Exchange(call, self.request(call), retry=self.retry, rng=self.rng)


class Exchange(Generic[T]):
    """One call's tries. Every try sends the very same request (a step keeps its index)."""

    def __init__(
        self, call: Call[T], request: httpx.Request, *, retry: Retry, rng: random.Random
    ) -> None:
        self.call = call
        self.request = request
        self.attempts = 0
        self._retry = retry
        self._rng = rng
        self._answer: Answer | None = None

    def wait_after(self, answer: Answer) -> float | None:
        """Seconds to wait before sending the request again, or ``None``: :meth:`result`."""
        self.attempts += 1
        self._answer = answer
        retry, call = self._retry, self.call
        if self.attempts >= retry.attempts:
            return None
        if isinstance(answer, httpx.HTTPError):
            if not retry.retries_error(answer, idempotent=call.idempotent):
                return None
            return retry.delay(self.attempts, self._rng)
        status = answer.status_code
        if answer.is_success or status in call.final:
            return None
        if not retry.retries_status(status, idempotent=call.idempotent):
            return None
        after = retry_after(answer.headers.get("retry-after"))
        if after is not None and after > retry.max_retry_after_s:
            return None  # a long wait is the caller's to decide: raise now
        return retry.delay(self.attempts, self._rng, after)

    def result(self) -> T:
        """The final answer, read; or the error it is (or the failure to get one)."""
        answer = self._answer
        if answer is None:
            raise HulaError("result() before any answer")  # a shell's bug
        if isinstance(answer, httpx.HTTPError):
            kind = (
                RequestTimedOut
                if isinstance(answer, httpx.TimeoutException)
                else ServiceUnreachable
            )
            tries = f" ({self.attempts} tries)" if self.attempts > 1 else ""
            raise kind(f"{self.call.method} {self.call.path}: {answer!r}{tries}") from answer
        return self.call.read(answer)


def _base_url(value: str) -> str:
    try:
        url = httpx.URL(value)
    except (TypeError, httpx.InvalidURL) as exc:
        raise InvalidArgument(f"base_url {value!r}: {exc}") from None
    if url.scheme not in ("http", "https") or not url.host:
        raise InvalidArgument(f"base_url is an http(s) URL, got {value!r}")
    return str(url).rstrip("/")


def _timeout(value: float | httpx.Timeout) -> httpx.Timeout:
    if isinstance(value, httpx.Timeout):
        return value
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise InvalidArgument(f"timeout is a number of seconds > 0, got {value!r}")
    return httpx.Timeout(float(value))
