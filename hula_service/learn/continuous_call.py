"""The penalty baseline's call for an environment with continuous (``Box``) actions.

:class:`ContinuousExpertCall` takes one number after the command, the call: above 0 it calls
the expert, who then holds control for ``call_steps`` steps (its commands through the actuator
noise wrapper's ``step_without_noise``: never perturbed), as one call does at deployment. The
call is one step of the wrapped env, a temporally extended one: its reward is the discounted
sum of the call's rewards less ``call_cost``; ``info["env_steps"]`` says how many steps of the
env it took, so that the learner discounts what follows by ``gamma ** env_steps`` (a
semi-Markov step), and ``info["env_reward"]`` what the env paid (undiscounted, no cost), for
the training's record of returns. A step that does not call is one step of the env.
"""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium
import numpy as np
from gymnasium import spaces

from hula_envs.wrappers import unslipped_step
from hula_service.learn.expert_call import Expert


class ContinuousExpertCall(gymnasium.Wrapper[Any, Any, Any, Any]):
    """Commands with a call number after them: ``(*command, call)``, flattened; ``call > 0`` calls
    ``expert(env)`` for ``call_steps`` steps at ``call_cost``. :attr:`calls` counts the calls.

    Arguments:
        env: the environment, its action space a ``Box`` with finite bounds.
        expert: ``expert(env) -> command``.
        call_cost: subtracted from a call's reward.
        call_steps: steps one call lasts (the episode may end sooner).
        gamma: the discount of the call's rewards within its step.
    """

    def __init__(
        self,
        env: gymnasium.Env[Any, Any],
        expert: Expert,
        *,
        call_cost: float,
        call_steps: int,
        gamma: float,
    ) -> None:
        space = env.action_space
        if not isinstance(space, spaces.Box):
            raise ValueError(f"the call wrapper needs a Box action space, got {space}")
        if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
            raise ValueError("the call wrapper needs an action space with finite bounds")
        if not math.isfinite(call_cost):
            raise ValueError(f"call_cost must be a finite number, got {call_cost!r}")
        if not isinstance(call_steps, int) or isinstance(call_steps, bool) or call_steps < 1:
            raise ValueError(f"call_steps must be a positive integer, got {call_steps!r}")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma!r}")
        super().__init__(env)
        self.command_space = space
        low = np.append(space.low.reshape(-1), -1.0).astype(np.float32)
        high = np.append(space.high.reshape(-1), 1.0).astype(np.float32)
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        self._size = len(low)
        self.expert = expert
        self.call_cost, self.call_steps, self.gamma = float(call_cost), call_steps, float(gamma)
        self.calls = 0
        self._without_noise = unslipped_step(env)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        flat = np.asarray(action, dtype=np.float32).reshape(-1)
        if flat.size != self._size:
            raise ValueError(
                f"expected {self._size} numbers (the command and the call), got {flat.size}"
            )
        shape, dtype = self.command_space.shape, self.command_space.dtype
        if flat[-1] <= 0.0:
            obs, reward, terminated, truncated, info = self.env.step(
                flat[:-1].reshape(shape).astype(dtype)
            )
            info = {**info, "env_steps": 1, "env_reward": reward}
            return obs, reward, terminated, truncated, info
        self.calls += 1
        total, paid, discount, taken = 0.0, 0.0, 1.0, 0
        while True:
            command = np.asarray(self.expert(self.env), dtype=dtype).reshape(shape)
            obs, reward, terminated, truncated, info = self._without_noise(command)
            total += discount * float(reward)
            paid += float(reward)
            discount *= self.gamma
            taken += 1
            if terminated or truncated or taken >= self.call_steps:
                break
        info = {**info, "expert_called": True, "env_steps": taken, "env_reward": paid}
        return obs, total - self.call_cost, terminated, truncated, info
