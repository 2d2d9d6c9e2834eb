"""The retry policy's waits and its reading of Retry-After."""

from __future__ import annotations

import random
from email.utils import formatdate

import pytest

from hula_client import InvalidArgument, Retry
from hula_client.retry import retry_after


def test_waits_double_up_to_the_cap_with_jitter_below() -> None:
    retry = Retry(backoff_s=0.1, max_backoff_s=0.3, jitter=0.2)
    rng = random.Random(0)
    waits = [retry.delay(n, rng) for n in (1, 2, 3, 4)]
    for wait, full in zip(waits, [0.1, 0.2, 0.3, 0.3], strict=True):
        assert 0.8 * full <= wait <= full
    assert retry.delay(1, rng, retry_after=5.0) == 5.0  # at least what the service asked


@pytest.mark.parametrize(
    ("value", "seconds"),
    [("3", 3.0), ("0.5", 0.5), ("-1", 0.0), (None, None), ("soon", None)],
)
def test_retry_after_in_seconds(value: str | None, seconds: float | None) -> None:
    assert retry_after(value) == seconds


def test_retry_after_as_a_date() -> None:
    assert retry_after(formatdate(1_000_030, usegmt=True), now=1_000_000) == 30.0
    assert retry_after(formatdate(1_000_000, usegmt=True), now=1_000_030) == 0.0


@pytest.mark.parametrize(
    "kw",
    [
        {"attempts": 0},
        {"attempts": 1.5},
        {"jitter": 2},
        {"backoff_s": -1},
        {"max_retry_after_s": -1},
    ],
)
def test_settings_are_checked(kw: dict[str, float]) -> None:
    with pytest.raises(InvalidArgument):
        Retry(**kw)  # type: ignore[arg-type]
