"""A continuous-action env whose return distribution is known in closed form, for the test of
the M critic: the state ``s`` is drawn once per episode, the episode terminates after
``HORIZON`` steps, and each step pays ``s - a^2 + sigma(s) * eps`` (``eps`` standard normal).

With the best command ``a = 0``, the return from step ``t`` has mean
``s * sum_k gamma^k`` and variance ``sigma(s)^2 * sum_k gamma^(2k)`` over the ``HORIZON - t``
steps left.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

HORIZON = 4


def sigma(s: Any) -> Any:
    return 0.2 + 0.8 * np.abs(s)


def exact_moments(s: float, t: int, gamma: float) -> tuple[float, float]:
    """Mean and variance of the return from step ``t`` under the best command."""
    k = np.arange(HORIZON - t)
    return float(s * np.sum(gamma**k)), float(sigma(s) ** 2 * np.sum(gamma ** (2 * k)))


class NoisyRewardEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """Observation ``[s, t / HORIZON]``; action one number in ``[-1, 1]``."""

    def __init__(self) -> None:
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.s, self.t = 0.0, 0

    @property
    def state(self) -> np.ndarray:
        """``[s, t]``, public as a classic-control env's: what the Monte Carlo truth sets."""
        return np.array([self.s, self.t], dtype=np.float64)

    @state.setter
    def state(self, value: Any) -> None:
        self.s, self.t = float(value[0]), int(value[1])

    def _obs(self) -> np.ndarray:
        return np.array([self.s, self.t / HORIZON], dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.s, self.t = float(self.np_random.uniform(-1.0, 1.0)), 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = float(np.clip(np.asarray(action).ravel()[0], -1.0, 1.0))
        reward = self.s - a * a + float(sigma(self.s)) * float(self.np_random.normal())
        self.t += 1
        return self._obs(), reward, self.t >= HORIZON, False, {}
