"""Monte Carlo estimates (the paper's way) of what :mod:`~hula_service.evaluate.exact` computes.

All episodes of a run are simulated at once with numpy, seeded by one ``np.random.Generator``.
Intervals are 95%: normal for means, Wilson for the success rate.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from hula_envs.cells import GOAL, TRAP
from hula_envs.world import World
from hula_service.evaluate.arrays import Bools, Floats, Ints
from hula_service.evaluate.deployment import Rule
from hula_service.evaluate.records import Record

Z95 = 1.959963984540054


@dataclass(frozen=True)
class Estimate(Record):
    """A sample mean with its 95% interval."""

    mean: float
    low: float
    high: float


def mean_interval(x: Floats) -> Estimate:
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
class MCDeploymentResult(Record):
    episodes: int
    mean_return: Estimate
    mean_calls: Estimate
    success_rate: Estimate


StepHook = Callable[[Ints, Bools, Ints], None]
"""Called after each step with the states left, where the expert was called, the states reached."""


@dataclass(frozen=True)
class Episodes:
    """Undiscounted return, expert calls, success and length of each simulated episode."""

    returns: Floats
    calls: Floats
    success: Bools
    steps: Ints


def run_episodes(
    world: World,
    rule: Rule,
    starts: Ints,
    *,
    budget: int | None,
    horizon: int,
    rng: np.random.Generator,
    on_step: StepHook | None = None,
) -> Episodes:
    """Episodes of ``rule`` from each of ``starts``, all at once: the one episode runner.

    In each step every running episode draws two uniforms from ``rng`` (ask, then slip): it
    calls the expert (whose move never slips) while budget is left with probability
    ``rule.ask``, else makes ``rule.moves`` with the world's slip. At most ``horizon`` steps.
    """
    if not isinstance(horizon, int) or isinstance(horizon, bool) or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    state = np.array(starts, dtype=np.int64)
    n = len(state)
    left = np.full(n, horizon if budget is None else budget, dtype=np.int64)
    ret, calls = np.zeros(n), np.zeros(n)
    success = np.zeros(n, dtype=np.bool_)
    alive = np.ones(n, dtype=np.bool_)
    steps = np.zeros(n, dtype=np.int64)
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
        steps[idx] += 1
        success[idx] = term & (world.grid.reshape(-1)[nxt] == GOAL)
        state[idx] = nxt
        alive[idx] = ~term
        if on_step is not None:
            on_step(s, ask, nxt)
    return Episodes(returns=ret, calls=calls, success=success, steps=steps)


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
    starts = world.start_states[rng.integers(0, len(world.start_states), size=episodes)]
    run = run_episodes(world, rule, starts, budget=budget, horizon=horizon, rng=rng)
    return MCDeploymentResult(
        episodes=episodes,
        mean_return=mean_interval(run.returns),
        mean_calls=mean_interval(run.calls),
        success_rate=wilson_interval(int(run.success.sum()), episodes),
    )


def rollout(
    world: World, rule: Rule, *, budget: int | None, horizon: int, seed: int, start: int
) -> dict[str, Any]:
    """One seeded episode from ``start``: the cells visited, where the expert was called, the
    return and how it ended (for the rollout figure)."""
    path = [list(world.cell_of(int(start)))]
    called: list[list[int]] = []

    def record(s: Ints, ask: Bools, nxt: Ints) -> None:
        if ask[0]:
            called.append(list(world.cell_of(int(s[0]))))
        path.append(list(world.cell_of(int(nxt[0]))))

    rng = np.random.default_rng(np.random.SeedSequence([seed, 23]))
    run = run_episodes(
        world, rule, np.array([start]), budget=budget, horizon=horizon, rng=rng, on_step=record
    )
    steps = int(run.steps[0])
    end = world.state_of(*path[-1])
    ended = steps < horizon or bool(world.terminal[end])
    kind = int(world.grid.reshape(-1)[end])
    outcome = "goal" if kind == GOAL else "trap" if kind == TRAP else "ended"
    return {
        "rule": rule.name,
        "budget": budget,
        "seed": seed,
        "start": list(world.cell_of(int(start))),
        "path": path,
        "calls": called,
        "return": float(run.returns[0]),
        "steps": steps,
        "outcome": outcome if ended else "time limit",
    }


def start_cell(world: World, seed: int) -> int:
    """The start both agents of a rollout share, drawn from the world's start set."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 29]))
    return int(world.start_states[rng.integers(0, len(world.start_states))])


@dataclass(frozen=True)
class MCMoments:
    """Per-state sample mean and variance of the discounted return, with standard errors."""

    states: Ints
    mean: Floats
    variance: Floats
    variance_se: Floats


def return_moments(
    world: World,
    moves: Ints,
    gamma: float,
    *,
    states: Ints,
    episodes: int,
    seed: int,
    tolerance: float = 1e-10,
) -> MCMoments:
    """Sample ``episodes`` discounted returns from each of ``states``, making ``moves[s]`` (with
    the world's slip) in each state ``s``.

    Episodes are cut once ``gamma ** t`` falls below ``tolerance``.
    """
    rng = np.random.default_rng(seed)
    max_steps = math.ceil(math.log(tolerance) / math.log(gamma)) if gamma > 0 else 1
    moves = np.asarray(moves, dtype=np.int64)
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
        made = world.sample_moves(moves[s], rng.random(len(idx)))
        ret[idx] += disc[idx] * world.move_reward[s, made]
        disc[idx] *= gamma
        state[idx] = world.move_next[s, made]
        alive[idx] = ~world.move_terminated[s, made]
    g = ret.reshape(len(states), episodes)
    mean = g.mean(axis=1)
    var = g.var(axis=1, ddof=1)
    m4 = ((g - mean[:, None]) ** 4).mean(axis=1)
    se = np.sqrt(np.maximum(m4 - var**2, 0.0) / episodes)
    return MCMoments(states=np.asarray(states), mean=mean, variance=var, variance_se=se)
