"""Exact answers from a world's transition table: no sampling.

- :func:`return_moments`: mean, second moment and variance of the discounted return of a
  stationary policy from every state, by two sparse linear solves (reference section 4).
- :func:`deployment`: expected undiscounted return, expert calls and success rate of a deployment
  rule with a budget of expert calls, by dynamic programming over (steps left, state, budget);
  :func:`deploy_many`, the same for many rules (and every smaller budget) in one solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from hula_envs.cells import GOAL
from hula_envs.world import N_MOVES, World
from hula_service.evaluate.records import Record


@dataclass(frozen=True)
class Moments:
    """Per-state moments of the discounted return (zeros on terminal states)."""

    mean: NDArray[np.float64]
    second: NDArray[np.float64]

    @property
    def variance(self) -> NDArray[np.float64]:
        return np.maximum(self.second - self.mean**2, 0.0)


def move_probs(world: World, actions: NDArray[np.int64]) -> NDArray[np.float64]:
    """``(states, 4)``: probability of each move in each state when choosing ``actions``."""
    a = np.asarray(actions, dtype=np.int64)
    if a.shape != (world.n_states,):
        raise ValueError(f"actions must have one entry per state ({world.n_states}), got {a.shape}")
    if ((a < 0) | (a >= N_MOVES)).any():
        raise ValueError("actions must be moves 0..3")
    return world.action_move_probs[a]


def expert_move_probs(world: World) -> NDArray[np.float64]:
    """``(states, 4)``: the expert's unslipped move (all zeros where it has none)."""
    probs = np.zeros((world.n_states, N_MOVES))
    has = world.expert_action >= 0
    probs[np.flatnonzero(has), world.expert_action[has]] = 1.0
    return probs


def return_moments(world: World, probs: NDArray[np.float64], gamma: float) -> Moments:
    """Solve ``V = r1 + gamma P V`` and ``M = r2 + 2 gamma E[r V(s')] + gamma^2 P M``."""
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    free = world.free_states
    n = world.n_states
    p = probs[free]
    nxt = world.move_next[free]
    r = world.move_reward[free]
    live = ~world.move_terminated[free]
    r1 = (p * r).sum(axis=1)
    r2 = (p * r**2).sum(axis=1)
    index = np.full(n, -1, dtype=np.int64)
    index[free] = np.arange(len(free))
    rows = np.repeat(np.arange(len(free)), N_MOVES)
    cols = index[nxt].reshape(-1)
    weights = (p * live).reshape(-1)
    keep = weights > 0
    trans = sp.csr_matrix((weights[keep], (rows[keep], cols[keep])), shape=(len(free), len(free)))
    eye = sp.identity(len(free), format="csr")
    v_free = np.asarray(spla.spsolve((eye - gamma * trans).tocsc(), r1), dtype=np.float64)
    v = np.zeros(n)
    v[free] = v_free
    cross = (p * live * r * v[nxt]).sum(axis=1)
    m_free = spla.spsolve((eye - gamma**2 * trans).tocsc(), r2 + 2.0 * gamma * cross)
    m = np.zeros(n)
    m[free] = m_free
    return Moments(mean=v, second=m)


@dataclass(frozen=True)
class DeploymentResult(Record):
    """Expected outcome of deploying a rule from the world's start distribution."""

    mean_return: float
    mean_calls: float
    success_rate: float


def _check_rule(
    world: World, probs: NDArray[np.float64], ask: NDArray[np.float64]
) -> NDArray[np.float64]:
    if probs.shape != (world.n_states, N_MOVES):
        raise ValueError(f"move probabilities must have shape {(world.n_states, N_MOVES)}")
    q = np.asarray(ask, dtype=np.float64)
    if q.shape != (world.n_states,) or ((q < 0) | (q > 1)).any():
        raise ValueError("ask must give a probability in [0, 1] for every state")
    return np.where(world.expert_action >= 0, q, 0.0)


def deployment(
    world: World,
    probs: NDArray[np.float64],
    ask: NDArray[np.float64],
    *,
    budget: int | None,
    horizon: int,
) -> DeploymentResult:
    """Exact expected undiscounted return, calls per episode and success rate.

    In each state the agent asks the expert with probability ``ask[s]`` while budget is left
    (the expert's move never slips and spends one call), and otherwise makes its own move,
    drawn from ``probs[s]`` (its action after slip). Episodes last at most ``horizon`` steps.
    """
    q = _check_rule(world, probs, ask)
    solved = _deploy(world, probs[:, None, :], q[:, None], horizon=horizon, budget=budget)
    return DeploymentResult(**solved.point(0))


@dataclass(frozen=True)
class Deployments:
    """``(rules, budgets)`` arrays: expected return, calls and success from the start states."""

    mean_return: NDArray[np.float64]
    mean_calls: NDArray[np.float64]
    success_rate: NDArray[np.float64]

    def point(self, rule: int, budget: int = -1) -> dict[str, float]:
        return {
            "mean_return": float(self.mean_return[rule, budget]),
            "mean_calls": float(self.mean_calls[rule, budget]),
            "success_rate": float(self.success_rate[rule, budget]),
        }


def deploy_many(
    world: World,
    moves: NDArray[np.int64],
    ask: NDArray[np.float64],
    *,
    horizon: int,
    budget: int | None = None,
) -> Deployments:
    """:func:`deployment` of many rules at once: rule ``r`` makes move ``moves[r, s]`` and asks
    with probability ``ask[r, s]`` in state s.

    A curve has dozens of points; solving them together as one array programme costs about as
    much as solving one. With ``budget=None`` asking is never refused (one column); otherwise
    column ``b`` holds the outcome of starting with ``b`` calls, ``b = 0..budget``.
    """
    moves = np.atleast_2d(np.asarray(moves, dtype=np.int64))
    ask = np.atleast_2d(np.asarray(ask, dtype=np.float64))
    if moves.shape != ask.shape or moves.shape[1] != world.n_states:
        raise ValueError(f"moves and ask must both have shape (rules, {world.n_states})")
    if ((ask < 0) | (ask > 1)).any():
        raise ValueError("ask must give probabilities in [0, 1]")
    if ((moves < 0) | (moves >= N_MOVES)).any():
        raise ValueError("moves must be 0..3")
    q = np.where(world.expert_action[:, None] >= 0, ask.T, 0.0)  # (S, R)
    return _deploy(world, world.action_move_probs[moves.T], q, horizon=horizon, budget=budget)


def _deploy(
    world: World,
    probs: NDArray[np.float64],
    q: NDArray[np.float64],
    *,
    horizon: int,
    budget: int | None,
) -> Deployments:
    """The dynamic programme over (steps left, state, rule, calls left): ``probs`` (S, R, 4)
    are each rule's move probabilities, ``q`` (S, R) its probability of asking where the
    expert has a move."""
    if not isinstance(horizon, int) or isinstance(horizon, bool) or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    if budget is not None and (
        not isinstance(budget, int) or isinstance(budget, bool) or budget < 0
    ):
        raise ValueError(f"budget must be a non-negative integer or None, got {budget!r}")
    n_states, n_rules = q.shape
    cols = 1 if budget is None else min(budget, horizon) + 1
    nxt, rew, term = world.move_next, world.move_reward, world.move_terminated
    live = ~term
    goal = term & (world.grid.reshape(-1)[nxt] == GOAL)
    e_probs = expert_move_probs(world)  # (S, 4)
    # Immediate terms (S, R, 3) / (S, 3): return, calls, success, for own and expert moves.
    own_now = np.stack(
        [
            (probs * rew[:, None]).sum(2),
            np.zeros((n_states, n_rules)),
            (probs * goal[:, None]).sum(2),
        ],
        axis=2,
    )
    exp_now = np.stack([(e_probs * rew).sum(1), np.ones(n_states), (e_probs * goal).sum(1)], 1)
    own_w = probs * live[:, None]  # (S, R, 4)
    exp_w = e_probs * live  # (S, 4)
    can = np.zeros((n_states, n_rules, 1, cols))
    can[..., 0 if budget is None else 1 :] = q[:, :, None, None]
    x = np.zeros((n_states, n_rules, 3, cols))
    own_w4 = own_w[:, :, :, None, None]
    for _ in range(horizon):
        if budget is None:
            spent = x
        else:  # after a call, one call less is left
            spent = np.zeros_like(x)
            spent[..., 1:] = x[..., :-1]
        own = own_now[..., None] + own_w4[:, :, 0] * x[nxt[:, 0]]
        expert = exp_now[:, None, :, None] + exp_w[:, 0, None, None, None] * spent[nxt[:, 0]]
        for k in range(1, N_MOVES):
            own += own_w4[:, :, k] * x[nxt[:, k]]
            expert += exp_w[:, k, None, None, None] * spent[nxt[:, k]]
        x = own + can * (expert - own)
    out = np.einsum("s,srqb->qrb", world.start_distribution, x)
    return Deployments(mean_return=out[0], mean_calls=out[1], success_rate=out[2])
