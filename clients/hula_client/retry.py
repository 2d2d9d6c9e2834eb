"""When and how long to wait before trying a request again.

Every call but session creation is safe to repeat: decisions are stateless, and a session's
steps, expert reports and end carry what makes them idempotent (the step index, the outcome).
Creating a session is retried only when the request surely never reached the service.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

import httpx

RETRY_STATUSES = frozenset({429, 500, 502, 503, 504})
SAFE_STATUSES = frozenset({429, 503})
"""Statuses that say a request was not carried out: retried even when it is not idempotent."""


@dataclass(frozen=True)
class Retry:
    """``attempts`` tries in all, waiting ``backoff_s * 2**n`` (capped, with jitter) between."""

    attempts: int = 4
    backoff_s: float = 0.1
    max_backoff_s: float = 2.0
    jitter: float = 0.2
    """Each wait is scaled by a random factor in ``[1 - jitter, 1]``."""
    statuses: frozenset[int] = field(default=RETRY_STATUSES)

    def __post_init__(self) -> None:
        if self.attempts < 1:
            raise ValueError(f"attempts must be >= 1, got {self.attempts}")
        if self.backoff_s < 0 or self.max_backoff_s < 0 or not 0 <= self.jitter <= 1:
            raise ValueError("backoff_s and max_backoff_s must be >= 0 and jitter in [0, 1]")

    def delay(self, attempt: int, rng: random.Random, retry_after: float | None = None) -> float:
        """Seconds to wait after failed try number ``attempt`` (1-based)."""
        wait = min(self.max_backoff_s, self.backoff_s * 2.0 ** (attempt - 1))
        wait *= 1 - self.jitter * rng.random()
        if retry_after is not None:
            wait = max(wait, min(retry_after, self.max_backoff_s))
        return wait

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


def retry_after(response: httpx.Response) -> float | None:
    """A ``Retry-After`` given in seconds, if any."""
    value = response.headers.get("retry-after")
    try:
        return max(0.0, float(value)) if value is not None else None
    except ValueError:
        return None
