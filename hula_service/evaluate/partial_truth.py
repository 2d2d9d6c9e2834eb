"""Ground truth of the return variance in a partially observable world.

Every true cell of a deterministic world has zero return variance; the variance an agent that
sees only windows faces comes from the cells that share its window. The ground truth is therefore
the every-visit variance of the discounted return-to-go, pooled by observation, over greedy
rollouts of at most ``horizon`` steps from the start distribution (reference section 5).

:func:`pooled_variance` computes it exactly from the visitation counts of every start's
(deterministic) rollout; :func:`pooled_variance_mc` samples starts, as the paper did, so the two
can be compared.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hula_envs.world import World
from hula_service.evaluate.arrays import Bools, Floats, Ints


@dataclass(frozen=True)
class PooledVariance:
    """Per-observation moments of the return-to-go, mapped back to cells."""

    obs_id: Ints
    """``(states,)``: index of each cell's observation class."""
    weight: Floats
    """``(classes,)``: expected visits per episode of each class."""
    mean: Floats
    """``(classes,)``: mean return-to-go over visits (``nan`` where never visited)."""
    variance: Floats
    """``(classes,)``: variance of the return-to-go over visits (``nan`` where never visited)."""

    def cell_variance(self) -> Floats:
        """The variance of each cell's observation class (0 where the class is never visited)."""
        var = np.nan_to_num(self.variance, nan=0.0)
        return var[self.obs_id]


def observation_classes(world: World) -> Ints:
    """Cells with identical observations share a class id (first-seen order, row-major)."""
    flat = world.observation_table.reshape(world.n_states, -1)
    _, first, inverse = np.unique(flat, axis=0, return_index=True, return_inverse=True)
    # Renumber classes by the first cell that shows them, so ids follow row-major order.
    order = np.argsort(np.argsort(first))
    return order[inverse.reshape(-1)].astype(np.int64)


def _rollouts(
    world: World, moves: Ints, starts: Ints, horizon: int, gamma: float
) -> tuple[Ints, Floats, Bools]:
    """Visited cells, returns-to-go and a validity mask, each ``(len(starts), horizon)``."""
    n = len(starts)
    cells = np.zeros((n, horizon), dtype=np.int64)
    rewards = np.zeros((n, horizon))
    valid = np.zeros((n, horizon), dtype=np.bool_)
    state = starts.copy()
    alive = np.ones(n, dtype=np.bool_)
    for t in range(horizon):
        cells[:, t] = state
        valid[:, t] = alive
        a = moves[state]
        rewards[:, t] = np.where(alive, world.move_reward[state, a], 0.0)
        term = world.move_terminated[state, a]
        state = np.where(alive, world.move_next[state, a], state)
        alive &= ~term
    returns = np.zeros_like(rewards)
    acc = np.zeros(n)
    for t in range(horizon - 1, -1, -1):
        acc = rewards[:, t] + gamma * acc
        returns[:, t] = acc
    return cells, returns, valid


def _pool(
    world: World,
    cells: Ints,
    returns: Floats,
    valid: Bools,
    weights: Floats,
) -> PooledVariance:
    obs_id = observation_classes(world)
    k = int(obs_id.max()) + 1
    ids = obs_id[cells[valid]]
    w = np.broadcast_to(weights[:, None], cells.shape)[valid]
    g = returns[valid]
    total = np.bincount(ids, weights=w, minlength=k)
    s1 = np.bincount(ids, weights=w * g, minlength=k)
    s2 = np.bincount(ids, weights=w * g * g, minlength=k)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(total > 0, s1 / total, np.nan)
        var = np.where(total > 0, np.maximum(s2 / total - mean**2, 0.0), np.nan)
    return PooledVariance(obs_id=obs_id, weight=total / weights.sum(), mean=mean, variance=var)


def pooled_variance(world: World, moves: Ints, *, horizon: int, gamma: float) -> PooledVariance:
    """Exact pooled variance: every start's rollout, weighted by the start distribution."""
    if world.slip != 0.0:
        raise ValueError("pooled ground truth needs a deterministic world (slip 0)")
    starts = world.start_states
    cells, returns, valid = _rollouts(world, moves, starts, horizon, gamma)
    return _pool(world, cells, returns, valid, world.start_distribution[starts])


def pooled_variance_mc(
    world: World, moves: Ints, *, horizon: int, gamma: float, episodes: int, seed: int
) -> PooledVariance:
    """The same, from ``episodes`` rollouts whose starts are sampled."""
    if episodes < 1:
        raise ValueError("episodes must be positive")
    rng = np.random.default_rng(seed)
    starts = rng.choice(world.start_states, size=episodes, p=None)
    cells, returns, valid = _rollouts(world, moves, starts, horizon, gamma)
    return _pool(world, cells, returns, valid, np.full(episodes, 1.0 / episodes))
