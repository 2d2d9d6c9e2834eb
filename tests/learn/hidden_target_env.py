"""A continuous-action env in which an expert is worth calling in some states and not in
others, for the test of the penalty baseline: each step pays ``-(a - target)^2``. Where the
observed ``s`` is at most 0 the target is 0; above 0 it is +1 or -1 at random, hidden from the
robot (whose best command, 0, then earns -1 a step) and read by :func:`expert` (which earns 0).
An episode lasts ``HORIZON`` steps; ``s`` is drawn again at each step.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

HORIZON = 4


class HiddenTargetEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """Observation ``[s, t / HORIZON]``; action one number in ``[-1, 1]``."""

    def __init__(self) -> None:
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.s, self.t, self.target = 0.0, 0, 0.0

    def _draw(self) -> np.ndarray:
        self.s = float(self.np_random.uniform(-1.0, 1.0))
        self.target = float(self.np_random.choice([-1.0, 1.0])) if self.s > 0 else 0.0
        return np.array([self.s, self.t / HORIZON], dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.t = 0
        return self._draw(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = float(np.clip(np.asarray(action).ravel()[0], -1.0, 1.0))
        reward = -((a - self.target) ** 2)
        self.t += 1
        return self._draw(), reward, self.t >= HORIZON, False, {}


def expert(env: Any) -> np.ndarray:
    """The command that hits the hidden target."""
    return np.array([env.unwrapped.target], dtype=np.float32)
