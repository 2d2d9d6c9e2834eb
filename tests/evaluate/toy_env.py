"""A toy env whose return-to-go variance is known: a chain of ``length`` steps, observation ``t``
(``Discrete``), one action; the reward at step ``t`` is 1 with probability ``probs[t]``."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

PROBS = (0.5, 0.1, 0.3, 0.9, 0.5, 0.2)


def true_variance(gamma: float, probs: tuple[float, ...] = PROBS) -> np.ndarray:
    """Variance of ``sum_k gamma^(k-t) X_k`` from each ``t`` (independent Bernoulli rewards)."""
    p = np.asarray(probs)
    return np.array(
        [
            sum(gamma ** (2 * (k - t)) * p[k] * (1 - p[k]) for k in range(t, len(p)))
            for t in range(len(p))
        ]
    )


class ChainEnv(gymnasium.Env[int, int]):
    def __init__(self, probs: list[float] | None = None, actions: int = 2) -> None:
        self.probs = tuple(PROBS if probs is None else probs)
        self.observation_space = spaces.Discrete(len(self.probs))
        self.action_space = spaces.Discrete(actions)
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        self.t = 0
        return 0, {}

    def step(self, action: int) -> Any:
        reward = float(self.np_random.random() < self.probs[self.t])
        self.t += 1
        done = self.t >= len(self.probs)
        return min(self.t, len(self.probs) - 1), reward, done, False, {}


def first(env: object) -> int:
    """An expert for the chain: its first action."""
    return 0
