"""Actuator noise: the continuous counterpart of :class:`~hula_envs.wrappers.SlipWrapper`.

## Description
:class:`ActuatorNoise` makes the actions of any environment with a bounded ``Box`` action space
unreliable, as :class:`~hula_envs.wrappers.SlipWrapper` makes discrete ones slip: with
probability ``p`` the action is replaced by one drawn uniformly within the bounds; otherwise, if
``scale > 0``, Gaussian noise of standard deviation ``scale * (high - low) / 2`` (per coordinate)
is added to it. The result is clipped to the bounds. The expert's action is made exactly, through
:meth:`ActuatorNoise.step_without_noise`, which :func:`hula_envs.wrappers.unslipped_step` finds.
Import it from :mod:`hula_envs.wrappers`, with the other wrappers.

```python
import gymnasium as gym
import numpy as np

from hula_envs.wrappers import ActuatorNoise, unslipped_step

env = ActuatorNoise(gym.make("Pendulum-v1"), p=0.1, scale=0.05)
obs, info = env.reset(seed=0)
obs, reward, terminated, truncated, info = env.step(np.array([1.0]))  # info["perturbed"]
obs, reward, terminated, truncated, info = unslipped_step(env)(np.array([1.0]))  # exact
```

## Order
As for :class:`~hula_envs.wrappers.SlipWrapper`: put it outermost, or at least outside every
wrapper that changes actions, observations or rewards, since ``step_without_noise`` steps the
environment right inside it.

## Randomness
The draws come from :attr:`ActuatorNoise.noise_random`, a ``numpy.random.Generator`` of the
wrapper's own, reseeded by ``reset(seed=s)`` from a ``SeedSequence`` of ``s`` whose stream differs
from the wrapped environment's and from a ``SlipWrapper``'s; ``reset()`` without a seed goes on
with it. Each step draws one uniform (replaced or not), then either the replacement (one uniform
per coordinate) or, if ``scale > 0``, the noise (one normal per coordinate).

## Information
Every ``step`` and ``step_without_noise`` adds ``info["perturbed"]`` (whether the action was
replaced or noise was added to it) and ``info["action_taken"]`` (the array the wrapped
environment received, of the action space's shape and dtype).
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from hula_envs.checks import is_number

__all__ = ["ActuatorNoise", "as_box_action", "box_actions"]

StepResult = tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]

# Spawn key of the noise stream (the slip stream is 0x51195): reset(seed=s) seeds the noise
# generator with SeedSequence(s, (key,)), unrelated to the wrapped environment's np_random.
_NOISE_STREAM = 0xA77E


def box_actions(env: gymnasium.Env[Any, Any], who: str) -> spaces.Box:
    """``env.action_space`` if it is a floating ``Box`` with finite bounds; ``ValueError`` naming
    ``who`` and the space otherwise."""
    space = env.action_space
    if (
        not isinstance(space, spaces.Box)
        or not np.issubdtype(space.dtype, np.floating)
        or not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high)))
    ):
        raise ValueError(
            f"{who} needs an environment with a floating Box action space with finite bounds, "
            f"got {type(space).__name__}: {space}"
        )
    return space


def as_box_action(action: Any, space: spaces.Box, who: str = "action") -> NDArray[Any]:
    """``action`` as an array of ``space``'s shape and dtype, clipped to its bounds.

    A flat sequence of the right size is reshaped. ``ValueError`` (naming ``who`` and the
    expected shape) for anything that is not finite numbers of that shape.
    """
    shape = space.shape
    try:
        value = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        value = None
    if value is not None and value.ndim == 1 and value.size == int(np.prod(shape)):
        value = value.reshape(shape)
    if value is None or value.shape != shape or not np.all(np.isfinite(value)):
        raise ValueError(
            f"{who} must be finite numbers of shape {shape} (the action space {space}), "
            f"got {action!r}"
        )
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    # The bounds are values of the dtype, so the cast after the clip stays within them.
    return np.clip(value, low, high).astype(space.dtype)


class ActuatorNoise(
    gymnasium.Wrapper[Any, Any, Any, Any],
    gymnasium.utils.RecordConstructorArgs,
):
    """Replaces the action, with probability ``p``, by a uniform one within the bounds, and adds
    Gaussian noise to it otherwise; the result is clipped to the bounds.

    See this module's docstring for the order of wrappers and the randomness.

    Arguments:
        env: an environment with a floating ``Box`` action space with finite bounds.
        p: the probability that the action is replaced, a number in ``[0, 1]``.
        scale: the noise's standard deviation, as a fraction of half the range of each
            coordinate (``scale * (high - low) / 2``), a finite number ``>= 0``; ``0``: none.

    The agent's action must be finite numbers of the action space's shape (a flat sequence of
    its size is fine; ``ValueError`` otherwise); it is clipped to the bounds first.
    """

    def __init__(self, env: gymnasium.Env[Any, Any], p: float = 0.0, scale: float = 0.0) -> None:
        space = box_actions(env, "ActuatorNoise")
        if not is_number(p) or not 0.0 <= float(p) <= 1.0:
            raise ValueError(
                f"p (the replacement probability) must be a number in [0, 1], got {p!r}"
            )
        if not is_number(scale) or float(scale) < 0.0:
            raise ValueError(f"scale (of the noise) must be a finite number >= 0, got {scale!r}")
        gymnasium.utils.RecordConstructorArgs.__init__(self, p=p, scale=scale)
        super().__init__(env)
        self.p = float(p)
        self.scale = float(scale)
        self._space = space
        self._low = space.low.astype(np.float64)
        self._high = space.high.astype(np.float64)
        self._std = self.scale * (self._high - self._low) / 2.0
        self._noise_random = np.random.default_rng()

    @property
    def noise_random(self) -> np.random.Generator:
        """The generator of the noise draws (reseeded by ``reset(seed=...)``)."""
        return self._noise_random

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._noise_random = np.random.default_rng(
                np.random.SeedSequence(seed, spawn_key=(_NOISE_STREAM,))
            )
        return obs, info

    def step(self, action: Any) -> StepResult:
        """Step with ``action`` (clipped), replaced with probability ``p``, else noised."""
        a = as_box_action(action, self._space)
        rng = self._noise_random
        replaced = bool(rng.random() < self.p)
        if replaced:
            value = rng.uniform(self._low, self._high)
        elif self.scale > 0.0:
            value = a + self._std * rng.standard_normal(self._space.shape)
        else:
            return self._step(a, False)
        taken = np.clip(value, self._low, self._high).astype(self._space.dtype)
        return self._step(taken, True)

    def step_without_noise(self, action: Any) -> StepResult:
        """Step with ``action`` exactly (clipped to the bounds), drawing nothing: the expert's
        move. Wrappers outside this one do not see it; ``info["perturbed"]`` is ``False``."""
        return self._step(as_box_action(action, self._space), False)

    def _step(self, a: NDArray[Any], perturbed: bool) -> StepResult:
        obs, reward, terminated, truncated, info = self.env.step(a)
        info = dict(info)
        info["perturbed"] = perturbed
        info["action_taken"] = a.copy()
        return obs, reward, terminated, truncated, info
