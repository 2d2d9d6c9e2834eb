"""When and how long to wait before trying a request again.

Every call but session creation is safe to repeat: decisions are stateless, and a session's
steps, expert reports and end carry what makes them idempotent (the step index, the outcome).
Creating a session is retried only when the request surely never reached the service.
"""

from __future__ import annotations

import random
import time
from dataclasses import dataclass, field
from email.utils import parsedate_to_datetime

import httpx

from hula_client.errors import InvalidArgument

RETRY_STATUSES = frozenset({429, 500, 502, 503, 504})
SAFE_STATUSES = frozenset({429, 503})
"""Statuses that say a request was not carried out: retried even when it is not idempotent."""


@dataclass(frozen=True)
class Retry:
    """``attempts`` tries in all, waiting ``backoff_s * 2**n`` (capped, with jitter) between.

    An answer's ``Retry-After`` is honoured: the wait is at least what it says. One that asks
    for more than ``max_retry_after_s`` is not waited for: the error is raised at once.
    """

    attempts: int = 4
    backoff_s: float = 0.1
    max_backoff_s: float = 2.0
    jitter: float = 0.2
    """Each wait is scaled by a random factor in ``[1 - jitter, 1]``."""
    max_retry_after_s: float = 30.0
    statuses: frozenset[int] = field(default=RETRY_STATUSES)

    def __post_init__(self) -> None:
        if isinstance(self.attempts, bool) or not isinstance(self.attempts, int):
            raise InvalidArgument(f"attempts is a whole number, got {self.attempts!r}")
        if self.attempts < 1:
            raise InvalidArgument(f"attempts must be >= 1, got {self.attempts}")
        if min(self.backoff_s, self.max_backoff_s, self.max_retry_after_s) < 0:
            raise InvalidArgument("backoff_s, max_backoff_s and max_retry_after_s must be >= 0")
        if not 0 <= self.jitter <= 1:
            raise InvalidArgument(f"jitter must be in [0, 1], got {self.jitter}")

    def delay(self, attempt: int, rng: random.Random, retry_after: float | None = None) -> float:
        """Seconds to wait after failed try number ``attempt`` (1-based)."""
        wait = min(self.max_backoff_s, self.backoff_s * 2.0 ** (attempt - 1))
        wait *= 1 - self.jitter * rng.random()
        return wait if retry_after is None else max(wait, retry_after)

    def retries_status(self, status: int, *, idempotent: bool) -> bool:
        return status in self.statuses and (idempotent or status in SAFE_STATUSES)

    @staticmethod
    def retries_error(exc: httpx.HTTPError, *, idempotent: bool) -> bool:
        if isinstance(exc, httpx.ConnectError | httpx.ConnectTimeout | httpx.PoolTimeout):
            return True  # nothing was sent
        if not idempotent:
            return False
        return isinstance(
            exc, httpx.TimeoutException | httpx.NetworkError | httpx.RemoteProtocolError
        )


def retry_after(value: str | None, *, now: float | None = None) -> float | None:
    """A ``Retry-After`` header's wait in seconds (it may give seconds or an HTTP date)."""
    if value is None:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = parsedate_to_datetime(value).timestamp()
    except (TypeError, ValueError):
        return None
    return max(0.0, when - (time.time() if now is None else now))
