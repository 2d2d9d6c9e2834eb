"""Deployment of continuous policies (:mod:`hula_service.evaluate.continuous`): a call hands
control to the expert for ``call_steps`` steps and counts once; rules are matched to a target
of mean calls; runs are reproducible."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from hula_service.evaluate.continuous import ContinuousEvaluator
from tests.support.continuous import continuous_policy, pendulum_spec


class CountingExpert:
    """Always pushes +2 and counts its moves."""

    def __init__(self) -> None:
        self.moves = 0

    def __call__(self, env: Any) -> np.ndarray:
        self.moves += 1
        return np.array([2.0], dtype=np.float32)


def evaluator(call_steps: int, expert: Any) -> ContinuousEvaluator:
    policy = continuous_policy(spec=pendulum_spec(max_episode_steps=30), call_steps=call_steps)
    return ContinuousEvaluator(policy, expert=expert, parallel=3)


def test_a_call_lasts_call_steps_steps_and_counts_once() -> None:
    expert = CountingExpert()
    ev = evaluator(4, expert)
    try:
        run = ev.run("hula", 0.0, episodes=5, seed=0)  # variance >= 0: asks whenever free
    finally:
        ev.close()
    # 30 steps an episode, every step the expert's: 30 / 4 calls, rounded up.
    assert (run.calls == 8).all()
    assert expert.moves == 5 * 30


def test_never_makes_no_call_and_runs_repeat() -> None:
    expert = CountingExpert()
    ev = evaluator(2, expert)
    try:
        first = ev.run("never", 0.0, episodes=4, seed=3)
        again = ev.run("never", 0.0, episodes=4, seed=3)
        assert expert.moves == 0 and first.calls.sum() == 0
        noisy = ev.run("random", 0.2, episodes=4, seed=3)
        calls = int(noisy.calls.sum())
        # each call 2 moves, but for one cut short by its episode's end
        assert calls > 0 and 2 * calls - 4 <= expert.moves <= 2 * calls
        noisy_again = ev.run("random", 0.2, episodes=4, seed=3)
    finally:
        ev.close()
    np.testing.assert_array_equal(first.returns, again.returns)
    np.testing.assert_array_equal(noisy.returns, noisy_again.returns)
    np.testing.assert_array_equal(noisy.calls, noisy_again.calls)


@pytest.mark.parametrize("rule", ["random", "disagreement"])  # scores without ties
def test_matching_finds_the_target_of_mean_calls(rule: str) -> None:
    ev = evaluator(3, CountingExpert())
    try:
        cut, run = ev.matched(rule, 2.0, episodes=6, seed=0)
    finally:
        ev.close()
    assert abs(float(run.calls.mean()) - 2.0) <= 1.0, (cut, run.calls)


def test_bad_rules_and_episodes_are_clear_errors() -> None:
    ev = evaluator(2, CountingExpert())
    try:
        with pytest.raises(ValueError, match="rule must be one of"):
            ev.run("qgap", 0.0, episodes=1)
        with pytest.raises(ValueError, match="episodes must be a positive integer"):
            ev.run("never", 0.0, episodes=0)
        with pytest.raises(ValueError, match="has no cut to match"):
            ev.matched("never", 1.0, episodes=2, seed=0)
        with pytest.raises(ValueError, match="by its own calls"):
            ev.run("penalty", 0.0, episodes=1)  # a HULA policy has no calls of its own
    finally:
        ev.close()


def test_a_continuous_policy_is_calibrated_for_target_calls() -> None:
    from hula_service.evaluate.calibration import calibrate_continuous, for_target

    policy = continuous_policy(spec=pendulum_spec(max_episode_steps=30), call_steps=3)
    table = calibrate_continuous(policy, episodes=3, points=4, seed=0, expert=CountingExpert())
    assert table.horizon == 30
    assert table.points[-1].threshold is None and table.points[-1].mean_calls == 0
    calls = [p.mean_calls for p in table.points]
    assert calls == sorted(calls, reverse=True) and calls[0] > 0  # more threshold, fewer calls
    assert for_target(table.points, 1.0).mean_calls <= 1.0


def test_a_budget_caps_the_calls_of_an_episode() -> None:
    ev = evaluator(2, CountingExpert())
    try:
        run = ev.run("hula", 0.0, episodes=3, seed=0, budget=2)
    finally:
        ev.close()
    assert (run.calls == 2).all()
