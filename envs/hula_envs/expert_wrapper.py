"""A fifth action that calls the expert, for the penalty baseline.

The penalty baseline (the HULA paper's comparison) lets the agent call the expert whenever it
likes, at a cost: :class:`ExpertCallWrapper` adds action 4, which makes the expert's move (one
cell along a shortest safe path to a goal, never slipping) and subtracts ``call_cost`` from that
step's reward. The paper's penalty ``c`` is ``-call_cost`` (``c = -10`` is ``call_cost=10``; a
negative ``call_cost`` is a bonus, like the paper's ``c = +1``).

Example::

    import gymnasium as gym
    import hula_envs

    env = gym.make("hula/TrapWorld-v0", expert=True, call_cost=10.0, budget=None)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(4)  # the expert moves

The wrapper makes the expert's move itself, on the ``GridWorldEnv`` (with
:meth:`~hula_envs.gridworld.GridWorldEnv.apply_move`), so it must sit right on it, inside the
``TimeLimit`` and any other wrapper that should see the expert's moves as steps:
``gym.make(..., expert=True)`` builds it so, and by hand the order is::

    from gymnasium.wrappers import TimeLimit
    from hula_envs.expert_wrapper import ExpertCallWrapper
    from hula_envs.gridworld import GridWorldEnv

    env = TimeLimit(ExpertCallWrapper(GridWorldEnv("trap"), call_cost=10.0), max_episode_steps=200)

``ExpertCallWrapper(gym.make(...))`` (a ``TimeLimit`` inside, which would not count the expert's
moves) raises ``ValueError``.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker
from numpy.typing import NDArray

from hula_envs.cells import CALL_ACTION
from hula_envs.checks import check_budget, check_call_cost
from hula_envs.gridworld import Action, GridWorldEnv, StepResult, as_action
from hula_envs.world import N_MOVES

TRANSPARENT_WRAPPERS: tuple[type[gymnasium.Wrapper[Any, Any, Any, Any]], ...] = (
    PassiveEnvChecker,
    OrderEnforcing,
)
"""The wrappers (``gymnasium.make`` adds them) that may sit between ``ExpertCallWrapper`` and the
``GridWorldEnv``: they count nothing, so missing the expert's moves changes nothing."""


class ExpertCallWrapper(
    gymnasium.Wrapper[NDArray[Any], Action, NDArray[Any], Action],
    gymnasium.utils.RecordConstructorArgs,
):
    """Adds action 4, "call the expert", to a :class:`~hula_envs.gridworld.GridWorldEnv`.

    The wrapper makes the expert's move itself, without slip, with the base environment's
    :meth:`~hula_envs.gridworld.GridWorldEnv.apply_move`; ordinary moves go through ``step``.
    The wrappers outside this one (a ``TimeLimit`` among them) see both alike, as steps: a
    ``TimeLimit`` counts the expert's moves and truncates an episode of them like any other.
    ``gymnasium.make(id, expert=True, call_cost=..., budget=...)`` builds it in that order.

    Arguments:
        env: the ``GridWorldEnv``, bare or with only ``gymnasium.make``'s ``PassiveEnvChecker``
            and ``OrderEnforcing`` around it (:data:`TRANSPARENT_WRAPPERS`). Any other wrapper in
            between (a ``TimeLimit``: ``ExpertCallWrapper(gymnasium.make(id))``) would miss the
            expert's moves, so it raises ``ValueError``: build ``gymnasium.make(id, expert=True)``
            or ``TimeLimit(ExpertCallWrapper(GridWorldEnv(...)), max_episode_steps=...)``.
        call_cost: subtracted from the reward of each step the expert makes; may be negative
            (a bonus). The paper's penalty ``c`` is ``-call_cost``.
        budget: the most calls an episode may make (``None``: unlimited). A call with the budget
            spent raises ``ValueError``; ``info["action_mask"]`` tells the agent beforehand.

    Attributes:
        calls: expert calls in the current episode.
        total_calls: expert calls since this wrapper was made.

    Every ``info`` also holds ``calls``, ``budget_left`` (``None`` when unlimited),
    ``called`` (whether this step was the expert's) and ``action_mask`` (int8, length 5; entry 4
    is 0 when the budget is spent or the expert has no safe move from the current state).
    """

    def __init__(
        self,
        env: gymnasium.Env[NDArray[Any], Action],
        call_cost: float = 0.0,
        budget: int | None = None,
    ) -> None:
        base = env.unwrapped
        if not isinstance(base, GridWorldEnv):
            raise ValueError(
                "ExpertCallWrapper needs a hula_envs GridWorldEnv underneath, "
                f"got {type(base).__name__}"
            )
        between = wrappers_between(env)
        misses = [w for w in between if type(w) not in TRANSPARENT_WRAPPERS]
        if misses:
            env_id = f"{env.spec.id!r}" if env.spec is not None else "id"
            raise ValueError(
                f"ExpertCallWrapper must sit right on the GridWorldEnv, inside "
                f"{', '.join(type(w).__name__ for w in misses)}: it makes the expert's moves on "
                f"the GridWorldEnv itself, which a wrapper in between would not see (a TimeLimit "
                f"would not count them). Build gymnasium.make({env_id}, expert=True, "
                f"call_cost=..., budget=...), or by hand "
                f"TimeLimit(ExpertCallWrapper(GridWorldEnv(...)), max_episode_steps=...)"
            )
        gymnasium.utils.RecordConstructorArgs.__init__(self, call_cost=call_cost, budget=budget)
        super().__init__(env)
        self.call_cost = check_call_cost(call_cost)
        self.budget = check_budget(budget, allow_none=True)
        self.grid_env: GridWorldEnv = base
        self._order_enforcers = [w for w in between if isinstance(w, OrderEnforcing)]
        self.action_space = spaces.Discrete(N_MOVES + 1)
        self.calls = 0
        self.total_calls = 0

    # --- helpers --------------------------------------------------------------------------------

    @property
    def budget_left(self) -> int | None:
        """Calls left this episode (``None``: unlimited)."""
        return None if self.budget is None else self.budget - self.calls

    def expert_move(self) -> int:
        """The move the expert would make now (``-1`` where it has no safe move)."""
        s = self.grid_env.state
        if s < 0:
            return -1
        return int(self.grid_env.world.expert_action[s])

    def can_call(self) -> bool:
        """Whether action 4 is allowed now: budget left and a safe expert move."""
        if self.budget is not None and self.calls >= self.budget:
            return False
        return self.expert_move() >= 0

    def action_mask(self) -> NDArray[np.int8]:
        """``[1, 1, 1, 1, can_call]`` as int8."""
        return np.array([1, 1, 1, 1, int(self.can_call())], dtype=np.int8)

    def _add_info(self, info: dict[str, Any], called: bool) -> dict[str, Any]:
        info["calls"] = self.calls
        info["budget_left"] = self.budget_left
        info["called"] = called
        info["action_mask"] = self.action_mask()
        return info

    # --- Gymnasium API --------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[Any], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.calls = 0
        return obs, self._add_info(dict(info), called=False)

    def step(self, action: Action) -> StepResult:
        a = as_action(action, N_MOVES + 1)
        if a < CALL_ACTION:
            obs, reward, terminated, truncated, info = self.env.step(a)
            return obs, float(reward), terminated, truncated, self._add_info(info, called=False)
        if not all(w.has_reset for w in self._order_enforcers):
            # What OrderEnforcing.step says for an ordinary move, which goes through it.
            raise gymnasium.error.ResetNeeded("Cannot call env.step() before calling env.reset()")
        base = self.grid_env
        if base.state < 0:
            raise ValueError("call reset() before step()")
        if self.budget is not None and self.calls >= self.budget:
            raise ValueError(
                f"cannot call the expert: this episode's budget of {self.budget} calls is spent "
                f"(info['action_mask'][4] is 0 when calling is not allowed)"
            )
        move = self.expert_move()
        if move < 0:
            raise ValueError(
                f"cannot call the expert: it has no safe move from state {base.state} "
                f"(cell {base.world.cell_of(base.state)}; info['action_mask'][4] is 0 there)"
            )
        obs, reward, terminated, truncated, info = base.apply_move(move)
        self.calls += 1
        self.total_calls += 1
        return (
            obs,
            float(reward) - self.call_cost,
            terminated,
            truncated,
            self._add_info(info, called=True),
        )


def wrappers_between(env: gymnasium.Env[Any, Any]) -> list[gymnasium.Wrapper[Any, Any, Any, Any]]:
    """The wrappers of ``env``, outermost first, down to (not including) ``env.unwrapped``."""
    out: list[gymnasium.Wrapper[Any, Any, Any, Any]] = []
    while isinstance(env, gymnasium.Wrapper):
        out.append(env)
        env = env.env
    return out
