"""Monte Carlo estimates (the paper's way) of what :mod:`~hula_service.evaluate.exact` computes.

All episodes of a run are simulated at once with numpy, seeded by one ``np.random.Generator``.
Intervals are 95%: normal for means, Wilson for the success rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from hula_envs.cells import GOAL
from hula_envs.world import World
from hula_service.evaluate.deployment import Rule

Z95 = 1.959963984540054


@dataclass(frozen=True)
class Estimate:
    """A sample mean with its 95% interval."""

    mean: float
    low: float
    high: float

    def as_dict(self) -> dict[str, float]:
        return {"mean": self.mean, "low": self.low, "high": self.high}


def mean_interval(x: NDArray[np.float64]) -> Estimate:
    m = float(np.mean(x))
    half = Z95 * float(np.std(x, ddof=1)) / math.sqrt(len(x)) if len(x) > 1 else math.inf
    return Estimate(m, m - half, m + half)


def wilson_interval(successes: int, n: int) -> Estimate:
    """The success rate of ``n`` trials with its 95% Wilson score interval (scipy's)."""
    if n < 1:
        raise ValueError(f"a success rate needs at least one trial, got n={n!r}")
    ci = stats.binomtest(successes, n).proportion_ci(confidence_level=0.95, method="wilson")
    return Estimate(successes / n, float(ci.low), float(ci.high))


@dataclass(frozen=True)
class MCDeploymentResult:
    episodes: int
    mean_return: Estimate
    mean_calls: Estimate
    success_rate: Estimate

    def as_dict(self) -> dict[str, Any]:
        return {
            "episodes": self.episodes,
            "mean_return": self.mean_return.as_dict(),
            "mean_calls": self.mean_calls.as_dict(),
            "success_rate": self.success_rate.as_dict(),
        }


def deployment(
    world: World,
    rule: Rule,
    *,
    budget: int | None,
    horizon: int,
    episodes: int,
    seed: int,
) -> MCDeploymentResult:
    """Run ``episodes`` episodes of ``rule`` from the start distribution; undiscounted returns."""
    if not isinstance(episodes, int) or episodes < 2:
        raise ValueError(f"episodes must be an integer >= 2, got {episodes!r}")
    rng = np.random.default_rng(seed)
    starts = world.start_states
    state = starts[rng.integers(0, len(starts), size=episodes)]
    left = np.full(episodes, horizon if budget is None else budget, dtype=np.int64)
    ret = np.zeros(episodes)
    calls = np.zeros(episodes)
    success = np.zeros(episodes, dtype=np.bool_)
    alive = np.ones(episodes, dtype=np.bool_)
    ask_p = np.where(world.expert_action >= 0, rule.ask, 0.0)
    for _ in range(horizon):
        idx = np.flatnonzero(alive)
        if len(idx) == 0:
            break
        s = state[idx]
        u_ask, u_move = rng.random(len(idx)), rng.random(len(idx))
        ask = (left[idx] > 0) & (u_ask < ask_p[s])
        moves = world.sample_moves(rule.moves[s], u_move)
        moves[ask] = world.expert_action[s[ask]]
        nxt = world.move_next[s, moves]
        term = world.move_terminated[s, moves]
        ret[idx] += world.move_reward[s, moves]
        calls[idx] += ask
        left[idx] -= ask
        success[idx] = term & (world.grid.reshape(-1)[nxt] == GOAL)
        state[idx] = nxt
        alive[idx] = ~term
    return MCDeploymentResult(
        episodes=episodes,
        mean_return=mean_interval(ret),
        mean_calls=mean_interval(calls),
        success_rate=wilson_interval(int(success.sum()), episodes),
    )


@dataclass(frozen=True)
class MCMoments:
    """Per-state sample mean and variance of the discounted return, with standard errors."""

    states: NDArray[np.int64]
    mean: NDArray[np.float64]
    variance: NDArray[np.float64]
    variance_se: NDArray[np.float64]


def return_moments(
    world: World,
    probs: NDArray[np.float64],
    gamma: float,
    *,
    states: NDArray[np.int64],
    episodes: int,
    seed: int,
    tolerance: float = 1e-10,
) -> MCMoments:
    """Sample ``episodes`` discounted returns from each of ``states`` under move probabilities.

    Episodes are cut once ``gamma ** t`` falls below ``tolerance``.
    """
    rng = np.random.default_rng(seed)
    max_steps = math.ceil(math.log(tolerance) / math.log(gamma)) if gamma > 0 else 1
    cdf = np.cumsum(probs, axis=1)
    cdf[:, -1] = 1.0
    s0 = np.repeat(np.asarray(states, dtype=np.int64), episodes)
    state = s0.copy()
    ret = np.zeros(len(s0))
    disc = np.ones(len(s0))
    alive = np.ones(len(s0), dtype=np.bool_)
    for _ in range(max_steps):
        idx = np.flatnonzero(alive)
        if len(idx) == 0:
            break
        s = state[idx]
        moves = np.minimum((rng.random(len(idx))[:, None] >= cdf[s]).sum(axis=1), 3)
        ret[idx] += disc[idx] * world.move_reward[s, moves]
        disc[idx] *= gamma
        state[idx] = world.move_next[s, moves]
        alive[idx] = ~world.move_terminated[s, moves]
    g = ret.reshape(len(states), episodes)
    mean = g.mean(axis=1)
    var = g.var(axis=1, ddof=1)
    m4 = ((g - mean[:, None]) ** 4).mean(axis=1)
    se = np.sqrt(np.maximum(m4 - var**2, 0.0) / episodes)
    return MCMoments(states=np.asarray(states), mean=mean, variance=var, variance_se=se)
