"""The penalty baseline's call action for any environment with ``Discrete`` actions.

:class:`ExpertCall` adds one action, the last, which makes the expert's move (through the slip
wrapper's ``step_without_slip``: it never slips) and subtracts ``call_cost`` from that step's
reward. The grid worlds have their own (``hula_envs.expert_wrapper``); this one is for training
the DQN penalty baseline on an :class:`~hula_envs.envspec.EnvSpec`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, SupportsFloat

import gymnasium
from gymnasium import spaces

from hula_envs.wrappers import unslipped_step

Expert = Callable[[Any], Any]
"""An expert: the env in, its action out (an index here: the env has Discrete actions)."""


class ExpertCall(gymnasium.Wrapper[Any, Any, Any, Any]):
    """Action ``n`` (one past the env's) calls ``expert(env)`` for the move, at ``call_cost``.

    Where the expert has no move (it answers a negative action: no safe path), the call still
    costs and the environment takes action 0, without slip. :attr:`calls` counts the calls.
    """

    def __init__(self, env: gymnasium.Env[Any, Any], expert: Expert, call_cost: float) -> None:
        space = env.action_space
        if not isinstance(space, spaces.Discrete) or int(space.start) != 0:
            raise ValueError(f"the call action needs a Discrete action space from 0, got {space}")
        if not math.isfinite(call_cost):
            raise ValueError(f"call_cost must be a finite number, got {call_cost!r}")
        super().__init__(env)
        self.call_action = int(space.n)
        self.action_space = spaces.Discrete(self.call_action + 1)
        self.expert = expert
        self.call_cost = float(call_cost)
        self.calls = 0
        self._without_slip = unslipped_step(env)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if int(action) != self.call_action:
            return self.env.step(int(action))
        self.calls += 1
        move = int(self.expert(self.env))
        obs, reward, terminated, truncated, info = self._without_slip(max(move, 0))
        info = {**info, "expert_called": True}
        return obs, float(reward) - self.call_cost, terminated, truncated, info


def expert_for(name: str | None) -> Callable[[Any], Expert]:
    """What makes each copy's expert: ``hula_envs.experts.default_expert`` of the copy, or the
    ``module:callable`` named (imported: only a name you trust)."""
    from hula_envs.experts import default_expert, load_expert

    if name is None:
        return default_expert
    return lambda env: load_expert(name)
