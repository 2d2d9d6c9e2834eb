"""Exact analysis against Monte Carlo: variance per state and deployment with a budget."""

from __future__ import annotations

import numpy as np
import pytest

from hula_envs.world import builtin_world
from hula_service.evaluate import exact, montecarlo
from hula_service.evaluate.deployment import hula_rule, penalty_rule


def test_exact_variance_matches_monte_carlo_on_trap_world(trap_policy) -> None:
    world = trap_policy.world
    _, move, _ = trap_policy.per_state()
    probs = exact.move_probs(world, move)
    truth = exact.return_moments(world, probs, 0.9)
    states = world.free_states[::7]
    mc = montecarlo.return_moments(world, move, 0.9, states=states, episodes=20_000, seed=0)
    z = np.abs(mc.variance - truth.variance[states]) / np.maximum(mc.variance_se, 1e-9)
    assert (z < 4.5).all(), z
    assert np.abs(mc.mean - truth.mean[states]).max() < 1.0


def near(estimate, value: float, z: float = 4.0) -> bool:
    """``value`` within ``z`` standard errors of a Monte Carlo estimate (its 95% interval is
    1.96 of them each side): twelve 95% intervals would miss about half the time together."""
    se = (estimate.high - estimate.low) / 2 / 1.96
    return bool(abs(estimate.mean - value) <= z * se + 1e-12)


@pytest.mark.parametrize("budget", [0, 1, 3, None])
def test_deployment_dp_agrees_with_monte_carlo(trap_policy, budget) -> None:
    world = trap_policy.world
    rule = hula_rule(trap_policy, top_states=15)
    dp = exact.deployment(
        world, exact.move_probs(world, rule.moves), rule.ask, budget=budget, horizon=200
    )
    mc = montecarlo.deployment(world, rule, budget=budget, horizon=200, episodes=20_000, seed=7)
    assert near(mc.mean_return, dp.mean_return), (dp, mc)
    assert near(mc.mean_calls, dp.mean_calls) or budget == 0, (dp, mc)
    assert near(mc.success_rate, dp.success_rate), (dp, mc)
    if budget is not None:
        assert dp.mean_calls <= budget + 1e-12


def test_deployment_with_random_asks_matches_monte_carlo() -> None:
    world = builtin_world("shortcut")
    moves = np.full(world.n_states, 1)  # always down
    ask = np.full(world.n_states, 0.25)
    dp = exact.deployment(world, exact.move_probs(world, moves), ask, budget=2, horizon=60)
    from hula_service.evaluate.deployment import Rule

    mc = montecarlo.deployment(
        world, Rule("random", moves, ask), budget=2, horizon=60, episodes=20_000, seed=3
    )
    assert mc.mean_return.low <= dp.mean_return <= mc.mean_return.high
    assert mc.mean_calls.low <= dp.mean_calls <= mc.mean_calls.high


def test_horizon_cuts_episodes_and_validation() -> None:
    world = builtin_world("trap")
    moves = np.zeros(world.n_states, dtype=np.int64)  # always up: rarely reaches the goal
    none = np.zeros(world.n_states)
    short = exact.deployment(world, exact.move_probs(world, moves), none, budget=0, horizon=1)
    assert short.mean_return == pytest.approx(
        float(
            world.start_distribution @ (exact.move_probs(world, moves) * world.move_reward).sum(1)
        )
    )
    with pytest.raises(ValueError, match="horizon"):
        exact.deployment(world, exact.move_probs(world, moves), none, budget=0, horizon=0)
    with pytest.raises(ValueError, match="budget"):
        exact.deployment(world, exact.move_probs(world, moves), none, budget=-1, horizon=5)
    with pytest.raises(ValueError, match="probability"):
        exact.deployment(world, exact.move_probs(world, moves), none + 2, budget=1, horizon=5)
    with pytest.raises(ValueError, match=r"moves 0\.\.3"):
        exact.move_probs(world, moves + 4)


def test_penalty_rule_calls_where_call_action_is_greedy(small_trap_policy) -> None:
    from hula_service.learn.tabular import TabularConfig, train

    p = train(
        TabularConfig(world="trap", algo="penalty", call_cost=-5.0, episodes=3_000, num_envs=64),
        progress=False,
    )
    rule = penalty_rule(p)
    greedy, _, _ = p.per_state()
    np.testing.assert_array_equal(rule.ask, (greedy == 4).astype(float))
    assert p.stats["expert_calls"] > 0
