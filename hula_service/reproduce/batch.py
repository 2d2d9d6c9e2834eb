"""Exact deployment of many rules at once: :func:`hula_service.evaluate.exact.deployment`, batched.

A curve has dozens of points and each is a dynamic programme over (steps left, state, budget);
solving them together as one array programme costs about as much as solving one. The recursion
is the same as :func:`hula_service.evaluate.exact.deployment` (the tests check the two
agree), and one
budgeted solve also gives every smaller budget: column ``b`` is "``b`` calls left".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hula_envs.cells import GOAL
from hula_envs.world import World
from hula_service.evaluate.exact import expert_move_probs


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
    """Rules ``r`` make move ``moves[r, s]`` and ask with probability ``ask[r, s]`` in state s.

    With ``budget=None`` asking is never refused (one column); otherwise column ``b`` holds the
    outcome of starting with ``b`` calls, ``b = 0..budget``.
    """
    moves = np.atleast_2d(np.asarray(moves, dtype=np.int64))
    ask = np.atleast_2d(np.asarray(ask, dtype=np.float64))
    n_states = world.n_states
    if moves.shape != ask.shape or moves.shape[1] != n_states:
        raise ValueError(f"moves and ask must both have shape (rules, {n_states})")
    if ((ask < 0) | (ask > 1)).any():
        raise ValueError("ask must give probabilities in [0, 1]")
    if ((moves < 0) | (moves > 3)).any():
        raise ValueError("moves must be 0..3")
    if not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    if budget is not None and (not isinstance(budget, int) or budget < 0):
        raise ValueError(f"budget must be a non-negative integer or None, got {budget!r}")
    n_rules = len(moves)
    cols = 1 if budget is None else min(budget, horizon) + 1
    nxt, rew, term = world.move_next, world.move_reward, world.move_terminated
    live = ~term
    goal = term & (world.grid.reshape(-1)[nxt] == GOAL)
    probs = world.action_move_probs[moves.T]  # (S, R, 4)
    q = np.where(world.expert_action[:, None] >= 0, ask.T, 0.0)  # (S, R)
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
        else:
            spent = np.zeros_like(x)
            spent[..., 1:] = x[..., :-1]
        own = own_now[..., None] + own_w4[:, :, 0] * x[nxt[:, 0]]
        expert = exp_now[:, None, :, None] + exp_w[:, 0, None, None, None] * spent[nxt[:, 0]]
        for k in range(1, 4):
            own += own_w4[:, :, k] * x[nxt[:, k]]
            expert += exp_w[:, k, None, None, None] * spent[nxt[:, k]]
        x = own + can * (expert - own)
    out = np.einsum("s,srqb->qrb", world.start_distribution, x)
    return Deployments(mean_return=out[0], mean_calls=out[1], success_rate=out[2])
