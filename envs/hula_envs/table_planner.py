"""An expert for environments that publish their transition table: optimal moves by value
iteration on ``env.unwrapped.P``.

Gymnasium's toy-text environments (FrozenLake, CliffWalking, Taxi) keep their dynamics as
``P[state][action] = [(probability, next_state, reward, terminated), ...]``; the expected
discounted return of the best move from every state is then a fixed point, found by value
iteration, and the expert's move is the best one at the true state ``env.unwrapped.s``.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from numpy.typing import NDArray

NO_ACTION = -1


def has_table(env: gymnasium.Env[Any, Any]) -> bool:
    """Whether ``env.unwrapped`` publishes a transition table ``P`` (its state is ``s`` once
    reset)."""
    return isinstance(getattr(env.unwrapped, "P", None), dict)


def optimal_q(table: dict[Any, Any], gamma: float, *, tol: float = 1e-10) -> NDArray[np.float64]:
    """``Q[s, a]``, the optimal expected discounted return of move ``a`` in state ``s`` under
    ``table`` (``P[s][a] = [(p, s', r, terminated), ...]``), by value iteration to ``tol``."""
    states = sorted(table)
    if states != list(range(len(states))):
        raise ValueError("the transition table's states must be 0 .. n-1")
    n_actions = max(len(table[s]) for s in states)
    rows, probs, nexts, rewards, goes_on = [], [], [], [], []
    for s in states:
        for a, outcomes in table[s].items():
            for p, nxt, r, done in outcomes:
                rows.append(s * n_actions + a)
                probs.append(p)
                nexts.append(nxt)
                rewards.append(r)
                goes_on.append(0.0 if done else 1.0)
    row = np.asarray(rows)
    p, nxt = np.asarray(probs, float), np.asarray(nexts)
    gain = p * np.asarray(rewards, float)
    cont = gamma * p * np.asarray(goes_on)
    valid = np.zeros(len(states) * n_actions, bool)
    valid[row] = True
    v = np.zeros(len(states))
    for _ in range(1_000_000):
        summed = np.bincount(row, gain + cont * v[nxt], minlength=valid.size).astype(float)
        q: NDArray[np.float64] = np.where(valid, summed, -np.inf).reshape(len(states), n_actions)
        new = q.max(axis=1)
        if np.max(np.abs(new - v)) <= tol:
            return q
        v = new
    raise ValueError("value iteration did not converge")  # pragma: no cover: gamma < 1


class TransitionTablePlanner:
    """The optimal move at the true state, by value iteration on ``env.unwrapped.P``, as an
    expert (``hula_envs.experts.Expert``).

    Arguments:
        gamma: the discount of the return the planner maximizes, in (0, 1).

    The move is the best of those ``env.action_space`` offers (after every
    :class:`~hula_envs.wrappers.ActionSubset`), the lowest action on a tie, mapped to
    ``env.action_space``; the plan of a table is computed once and kept while the environment
    keeps the same table.
    """

    def __init__(self, gamma: float = 0.99) -> None:
        if not isinstance(gamma, float | int) or not 0.0 < float(gamma) < 1.0:
            raise ValueError(f"gamma must be a number in (0, 1), got {gamma!r}")
        self.gamma = float(gamma)
        self._table: Any = None
        self._q: NDArray[np.float64] | None = None

    def q_values(self, env: gymnasium.Env[Any, Any]) -> NDArray[np.float64]:
        """The optimal ``Q[s, a]`` of the unwrapped env's table (all of its actions)."""
        if not has_table(env):
            raise ValueError(
                f"TransitionTablePlanner needs an env with a transition table P (Gymnasium's toy "
                f"text), got {type(env.unwrapped).__name__}"
            )
        table = env.unwrapped.P  # type: ignore[attr-defined]
        if self._q is None or self._table is not table:
            self._q, self._table = optimal_q(table, self.gamma), table
        return self._q

    def __call__(self, env: gymnasium.Env[Any, Any]) -> int:
        from hula_envs.experts import env_action

        q = self.q_values(env)
        state = getattr(env.unwrapped, "s", None)
        if state is None:
            raise ValueError("call reset() before asking the planner")
        state = int(state)
        best, best_q = NO_ACTION, -np.inf
        for a in range(q.shape[1]):
            try:
                mapped = env_action(env, a)
            except ValueError:  # not offered by an action subset
                continue
            if q[state, a] > best_q:
                best, best_q = mapped, q[state, a]
        return best
