"""Limits on what one key may take: open sessions, steps per session, requests per second.

Every limit that concerns the session database is checked inside the write transaction of the
request itself (no extra round trip): the open sessions of a key are counted where a session is
created, a session's steps where a step is stored, and each key's request rate is a token
bucket row (``rate_buckets``) updated in the same transaction as the write it admits. SQLite
serializes the writes of all the workers, so a key's rate holds across workers.

The stateless ``decide`` writes nothing: its bucket lives in each worker's memory, with the
rate divided among the workers (``HULA_WORKERS``), so that all of them together admit about
the key's rate.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

from starlette.requests import Request
from starlette.types import ASGIApp, Receive, Scope, Send

from hula_service.api.errors import ServiceError
from hula_service.api.http.problems import error_response
from hula_service.api.security.auth import identity_of
from hula_service.api.security.keys import LOCAL
from hula_service.api.sql import Connection


class RateLimited(ServiceError, status=429, code="rate_limited"):
    """The key sent more requests than its rate allows; ``Retry-After`` says when to retry."""

    def __init__(self, detail: str, *, retry_after_s: int = 1) -> None:
        super().__init__(detail, headers={"Retry-After": str(retry_after_s)})
        self.retry_after_s = retry_after_s


class TooManySessions(RateLimited, code="too_many_sessions"):
    """The key has as many open sessions as it may: end some, or let them expire."""


class SessionFull(ServiceError, status=409, code="session_full"):
    """The session took as many steps as a session may: start another."""


@dataclass(frozen=True)
class Limits:
    """What the store enforces in its write transactions (0: no limit)."""

    max_open_sessions_per_key: int = 0
    max_steps_per_session: int = 0
    rate_per_s: float = 0.0
    burst: float = 0.0
    session_ttl_s: float = 3600.0
    """How long an idle session stays open: the soonest an open one can expire (Retry-After)."""


OFF = Limits()


def _retry_after(missing: float, rate: float) -> int:
    return max(1, math.ceil(missing / rate))


def take_token(c: Connection, key: str | None, limits: Limits, now: float) -> None:
    """Spend one of ``key``'s tokens inside the caller's transaction, or raise
    :class:`RateLimited` (the operation's savepoint then undoes the spend).

    ``key`` ``None``: no one pays (the store's own calls, outside a request)."""
    rate, burst = limits.rate_per_s, max(limits.burst, 1.0)
    if rate <= 0 or key is None:
        return
    # One statement, refill and spend: it holds the bucket's row, so that two hosts' requests
    # (PostgreSQL at READ COMMITTED) cannot both spend the same token.
    left = float(
        c.execute(
            f"INSERT INTO rate_buckets (key, tokens, updated_at) VALUES (?, ?, ?) "
            f"ON CONFLICT (key) DO UPDATE SET tokens = {_REFILLED} - 1, "
            "updated_at = CASE WHEN excluded.updated_at > rate_buckets.updated_at "
            "THEN excluded.updated_at ELSE rate_buckets.updated_at END RETURNING tokens",
            (key, burst - 1.0, now, rate, burst, burst, rate),
        ).fetchone()[0]
    )
    if left < 0.0:  # the caller's savepoint undoes the spend
        raise RateLimited(
            f"key {key!r} sent more than {rate:g} requests a second (bursts of {burst:g}); "
            "slow down",
            retry_after_s=_retry_after(-left, rate),
        )


_ELAPSED = (
    "(CASE WHEN excluded.updated_at > rate_buckets.updated_at "
    "THEN excluded.updated_at - rate_buckets.updated_at ELSE 0 END)"
)
_REFILLED = (
    f"(CASE WHEN rate_buckets.tokens + {_ELAPSED} * ? > ? THEN ? "
    f"ELSE rate_buckets.tokens + {_ELAPSED} * ? END)"
)
"""The bucket's tokens now (parameters: rate, burst, burst, rate): SQLite's MIN is PostgreSQL's
LEAST."""


def check_open_sessions(c: Connection, owner: str | None, limits: Limits, now: float) -> None:
    """Raise :class:`TooManySessions` if ``owner`` already has its most open sessions."""
    cap = limits.max_open_sessions_per_key
    if cap <= 0:
        return
    row = c.execute(
        "SELECT count(*), min(expires_at) FROM (SELECT expires_at FROM sessions "
        "WHERE owner IS NOT DISTINCT FROM ? AND status = 'active' AND expires_at >= ? "
        "LIMIT ?) AS open_sessions",
        (owner, now, cap),
    ).fetchone()
    if int(row[0]) >= cap:
        wait = float(row[1]) - now if row[1] is not None else limits.session_ttl_s
        raise TooManySessions(
            f"key {owner!r} has {cap} open sessions, the most it may "
            "(HULA_MAX_OPEN_SESSIONS_PER_KEY): end one, or wait for an idle one to expire",
            retry_after_s=max(1, math.ceil(wait)),
        )


def check_steps(session_id: str, steps: int, limits: Limits) -> None:
    cap = limits.max_steps_per_session
    if cap > 0 and steps >= cap:
        raise SessionFull(
            f"session {session_id} has taken {cap} steps, the most a session may "
            "(HULA_MAX_STEPS_PER_SESSION): end it and start another"
        )


class MemoryBuckets:
    """Token buckets in this worker's memory, one per key (thread-safe)."""

    MAX_KEYS = 100_000

    def __init__(self, rate_per_s: float, burst: float) -> None:
        self.rate = rate_per_s
        self.burst = max(burst, 1.0)
        self._buckets: dict[str, tuple[float, float]] = {}
        self._lock = threading.Lock()

    def take(self, key: str, now: float | None = None) -> int | None:
        """Spend a token of ``key``: ``None`` if admitted, else the seconds to wait."""
        now = time.monotonic() if now is None else now
        with self._lock:
            found = self._buckets.get(key)
            tokens = (
                self.burst
                if found is None
                else min(self.burst, found[0] + (now - found[1]) * self.rate)
            )
            if tokens < 1.0:
                return _retry_after(1.0 - tokens, self.rate)
            if found is None and len(self._buckets) >= self.MAX_KEYS:
                self._buckets.clear()  # unbounded key names cannot grow the memory
            self._buckets[key] = (tokens - 1.0, now)
            return None


class DecideRateLimit:
    """429 with ``Retry-After`` for a key's ``decide`` requests beyond its share of the rate.

    Add it inside the API key middleware: it reads the caller's identity that one sets.
    """

    def __init__(self, app: ASGIApp, *, rate_per_s: float, burst: float, workers: int = 1) -> None:
        self.app = app
        share = max(1, workers)
        self.buckets = MemoryBuckets(rate_per_s / share, burst / share) if rate_per_s > 0 else None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        buckets = self.buckets
        if (
            buckets is not None
            and scope["type"] == "http"
            and scope["method"] == "POST"
            and scope["path"].startswith("/v1/policies/")
            and scope["path"].endswith("/decide")
        ):
            identity = identity_of(scope)
            key = (identity or LOCAL).name
            wait = buckets.take(key)
            if wait is not None:
                refusal = RateLimited(
                    f"key {key!r} sent more decide requests than its rate "
                    "(HULA_RATE_LIMIT_PER_S) allows; slow down",
                    retry_after_s=wait,
                )
                response = error_response(Request(scope), refusal)
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)
