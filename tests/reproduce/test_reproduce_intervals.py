"""Intervals of ``hula reproduce``: bounded shares get Wilson intervals, few seeds get none."""

from __future__ import annotations

import math

import pytest
from scipy import stats

from hula_service.evaluate import montecarlo
from hula_service.reproduce.aggregate import MIN_SEEDS, interval, share_interval, too_few_seeds
from hula_service.reproduce.report import _verdict, too_few_note


def test_share_interval_is_wilson_over_the_pooled_cells() -> None:
    shares = [0.8, 0.6, 0.8, 0.6, 0.8]  # top-5 agreement of five seeds: 18 of 25 cells
    s = share_interval(shares, 5)
    want = stats.binomtest(18, 25).proportion_ci(confidence_level=0.95, method="wilson")
    assert (s["agreeing"], s["cells"], s["n"], s["method"]) == (18, 25, 5, "wilson")
    assert s["mean"] == pytest.approx(18 / 25)
    assert (s["low"], s["high"]) == (pytest.approx(want.low), pytest.approx(want.high))


@pytest.mark.parametrize(
    "shares", [[1.0, 1.0, 1.0], [1.0, 1.0, 0.6], [0.0, 0.0, 0.2], [0.1, 0.0, 0.0, 0.0, 0.0]]
)
def test_share_intervals_stay_within_zero_and_one(shares: list[float]) -> None:
    s = share_interval(shares, 10 if any(round(v * 5) != v * 5 for v in shares) else 5)
    assert 0.0 <= s["low"] <= s["mean"] <= s["high"] <= 1.0
    assert s["low"] < s["high"]  # all agreeing is not certainty: the interval stays open
    t = interval(shares)
    if t["std"]:  # the t-interval of the same shares leaves [0, 1]
        assert t["low"] < 0.0 or t["high"] > 1.0


def test_two_seeds_are_too_few_for_any_interval() -> None:
    assert MIN_SEEDS == 3
    for stat in (share_interval([0.4, 0.4], 5), interval([0.4, 0.5]), interval([7.0])):
        assert stat["low"] is None and stat["high"] is None and stat["mean"] is not None
        assert too_few_seeds(stat)
    assert not too_few_seeds(interval([]))
    assert not too_few_seeds(interval([1.0, 2.0, 3.0]))
    assert "2 seeds are too few for an interval" in too_few_note(2)
    assert "1 seed is too few" in too_few_note(1)


def test_t_interval_with_enough_seeds_and_clipped_to_bounds() -> None:
    x = [0.2, 0.5, 0.4, 0.9]
    t = interval(x)
    sd = stats.tstd(x)
    half = stats.t.ppf(0.975, 3) * sd / math.sqrt(4)
    assert t["mean"] == pytest.approx(0.5) and t["std"] == pytest.approx(sd)
    assert (t["low"], t["high"]) == (pytest.approx(0.5 - half), pytest.approx(0.5 + half))
    clipped = interval([0.99, 1.0, 0.9], bounds=(-1.0, 1.0))
    assert clipped["high"] == 1.0 and clipped["low"] < 0.99
    with pytest.raises(ValueError, match="at least one cell"):
        share_interval([1.0], 0)


def test_verdicts_claim_only_what_an_interval_supports() -> None:
    inside = share_interval([0.8, 0.6, 0.8, 0.6, 0.8], 5)
    assert _verdict(inside, 0.8).endswith("the paper's 0.8 is inside our interval")
    assert _verdict(inside, 0.2).endswith("the paper's 0.2 is below our interval")
    above = share_interval([0.2, 0.0, 0.2, 0.0, 0.2], 5)
    assert _verdict(above, 0.8).endswith("the paper's 0.8 is above our interval")
    few = share_interval([0.4, 0.4], 5)
    said = _verdict(few, 0.8)
    assert "too few for an interval, so no comparison" in said and "inside" not in said
    assert "±" not in said


def _score_interval(k: int, n: int) -> tuple[float, float]:
    """The Wilson score interval written out (what montecarlo computed before scipy did)."""
    z = 1.959963984540054
    p = k / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@pytest.mark.parametrize(("k", "n"), [(0, 1), (1, 1), (0, 400), (7, 400), (200, 400), (400, 400),
                                      (999, 1000), (3, 7)])  # fmt: skip
def test_monte_carlo_success_rate_is_the_wilson_score_interval(k: int, n: int) -> None:
    est = montecarlo.wilson_interval(k, n)
    low, high = _score_interval(k, n)
    assert est.mean == k / n
    assert est.low == pytest.approx(low, rel=1e-14, abs=1e-15)
    assert est.high == pytest.approx(high, rel=1e-14, abs=1e-15)
    assert (est.low == 0.0) == (k == 0) and (est.high == 1.0) == (k == n)


def test_monte_carlo_success_rate_needs_a_trial() -> None:
    with pytest.raises(ValueError, match="at least one trial"):
        montecarlo.wilson_interval(0, 0)
