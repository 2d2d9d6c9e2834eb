"""Exact answers from a world's transition table: no sampling.

- :func:`return_moments`: mean, second moment and variance of the discounted return of a
  stationary policy from every state, by two sparse linear solves (reference section 4).
- :func:`deployment`: expected undiscounted return, expert calls and success rate of a deployment
  rule with a budget of expert calls, by dynamic programming over (steps left, state, budget).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from hula_envs.cells import GOAL
from hula_envs.world import N_MOVES, World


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
class DeploymentResult:
    """Expected outcome of deploying a rule from the world's start distribution."""

    mean_return: float
    mean_calls: float
    success_rate: float

    def as_dict(self) -> dict[str, float]:
        return {
            "mean_return": self.mean_return,
            "mean_calls": self.mean_calls,
            "success_rate": self.success_rate,
        }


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
    if not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    if budget is not None and (not isinstance(budget, int) or budget < 0):
        raise ValueError(f"budget must be a non-negative integer or None, got {budget!r}")
    q = _check_rule(world, probs, ask)
    # Column b holds "b calls left"; with no budget one column suffices: asking is never refused.
    unlimited = budget is None
    b_max = 0 if budget is None else min(budget, horizon)
    nxt, rew, term = world.move_next, world.move_reward, world.move_terminated
    live = ~term
    goal = term & (world.grid.reshape(-1)[nxt] == GOAL)
    e_probs = expert_move_probs(world)
    # Expected one-step reward and success of the agent's own move and of the expert's move.
    own_r, exp_r = (probs * rew).sum(1), (e_probs * rew).sum(1)
    own_g, exp_g = (probs * goal).sum(1), (e_probs * goal).sum(1)
    own_w, exp_w = probs * live, e_probs * live  # continuation weights (S, 4)
    can_ask = np.zeros((world.n_states, b_max + 1))
    can_ask[:, 0 if unlimited else 1 :] = q[:, None]

    def backup(
        x: NDArray[np.float64], own_now: NDArray[np.float64], exp_now: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """One more step of look-ahead: ``own_now``/``exp_now`` are the immediate terms."""
        if unlimited:
            spent = x
        else:
            spent = np.zeros_like(x)
            spent[:, 1:] = x[:, :-1]  # after a call, one call less is left
        own = own_now[:, None] + np.einsum("sk,skb->sb", own_w, x[nxt])
        expert = exp_now[:, None] + np.einsum("sk,skb->sb", exp_w, spent[nxt])
        out: NDArray[np.float64] = (1.0 - can_ask) * own + can_ask * expert
        return out

    zero, one = np.zeros(world.n_states), np.ones(world.n_states)
    ret = np.zeros((world.n_states, b_max + 1))
    calls, succ = ret.copy(), ret.copy()
    for _ in range(horizon):
        ret, calls, succ = (
            backup(ret, own_r, exp_r),
            backup(calls, zero, one),
            backup(succ, own_g, exp_g),
        )
    start = world.start_distribution
    return DeploymentResult(
        mean_return=float(start @ ret[:, b_max]),
        mean_calls=float(start @ calls[:, b_max]),
        success_rate=float(start @ succ[:, b_max]),
    )
