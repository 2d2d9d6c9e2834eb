"""A fifth action that calls the expert, for the penalty baseline.

The penalty baseline (the HULA paper's comparison) lets the agent call the expert whenever it
likes, at a cost: :class:`ExpertCallWrapper` adds action 4, which makes the expert's move (one
cell along a shortest safe path to a goal, never slipping) and subtracts ``call_cost`` from that
step's reward. The paper's penalty ``c`` is ``-call_cost`` (``c = -10`` is ``call_cost=10``; a
negative ``call_cost`` is a bonus, like the paper's ``c = +1``).

Example::

    import gymnasium as gym
    import hula_envs
    from hula_envs.expert_wrapper import ExpertCallWrapper

    env = ExpertCallWrapper(gym.make("hula/TrapWorld-v0"), call_cost=10.0, budget=None)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(4)  # the expert moves
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from hula_envs.gridworld import Action, GridWorldEnv, StepResult, as_action
from hula_envs.world import N_MOVES

CALL_EXPERT = N_MOVES
"""The action that calls the expert (4)."""


class ExpertCallWrapper(gymnasium.Wrapper[NDArray[Any], Action, NDArray[Any], Action]):
    """Adds action 4, "call the expert", to a :class:`~hula_envs.gridworld.GridWorldEnv`.

    The expert's move goes through the wrapped environment's ``step`` (made exact, without slip,
    by :meth:`GridWorldEnv.exact_next_step`), so the wrappers in between see it as a step: a
    ``TimeLimit`` counts it, and truncates an episode of expert moves like any other.

    Arguments:
        env: a ``GridWorldEnv``, bare or wrapped (for example by ``gymnasium.make``).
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
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, GridWorldEnv):
            raise ValueError(
                "ExpertCallWrapper needs a hula_envs GridWorldEnv underneath, "
                f"got {type(base).__name__}"
            )
        if (
            isinstance(call_cost, bool)
            or not isinstance(call_cost, int | float)
            or not math.isfinite(call_cost)
        ):
            raise ValueError(f"call_cost must be a finite number, got {call_cost!r}")
        if budget is not None and (
            isinstance(budget, bool) or not isinstance(budget, int) or budget < 0
        ):
            raise ValueError(f"budget must be None (unlimited) or an integer >= 0, got {budget!r}")
        self.grid_env: GridWorldEnv = base
        self.call_cost = float(call_cost)
        self.budget = budget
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
        if a < CALL_EXPERT:
            obs, reward, terminated, truncated, info = self.env.step(a)
            return obs, float(reward), terminated, truncated, self._add_info(info, called=False)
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
        base.exact_next_step()
        try:
            obs, reward, terminated, truncated, info = self.env.step(move)
        finally:
            base.cancel_exact_next_step()
        self.calls += 1
        self.total_calls += 1
        return (
            obs,
            float(reward) - self.call_cost,
            terminated,
            truncated,
            self._add_info(info, called=True),
        )
