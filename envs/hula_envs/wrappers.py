"""Wrappers that make any Gymnasium environment a HULA environment.

## Description
:class:`SlipWrapper` makes the actions of any environment with a ``Discrete`` action space
slippery, as the HULA grid worlds' moves are: with probability ``p`` the chosen action is
replaced by one drawn uniformly from a given set (possibly the chosen one). The expert's action
never slips, as in the paper: it goes through :meth:`SlipWrapper.step_without_slip`, which
outer wrappers reach with Gymnasium's ``env.get_wrapper_attr("step_without_slip")``.

:class:`ActionSubset` keeps only some of an environment's actions: MiniGrid's navigation worlds
need turn left (0), turn right (1) and forward (2) of its seven.

:class:`ActuatorNoise` (:mod:`hula_envs.actuator_noise`) is the slip of a bounded ``Box`` action
space: with probability ``p`` the action is replaced by a uniform one within the bounds,
otherwise Gaussian noise may be added; the expert's action goes through its
``step_without_noise``.

```python
import gymnasium as gym
import minigrid  # registers MiniGrid-*
from minigrid.wrappers import ImgObsWrapper

from hula_envs.wrappers import ActionSubset, SlipWrapper

env = SlipWrapper(ActionSubset(ImgObsWrapper(gym.make("MiniGrid-LavaGapS7-v0")), [0, 1, 2]), 0.2)
obs, info = env.reset(seed=0)
obs, reward, terminated, truncated, info = env.step(2)  # info["slipped"]: whether it slipped
obs, reward, terminated, truncated, info = env.get_wrapper_attr("step_without_slip")(2)
```

## Order
Put :class:`SlipWrapper` outermost, or at least outside every wrapper that changes actions,
observations or rewards: ``step_without_slip`` steps the environment right inside the slip
wrapper, so a wrapper outside it would not see the expert's move. The same holds for
:class:`ActuatorNoise`. :func:`unslipped_step` finds the method of either and refuses an env
where that would happen.

## Randomness
The slip draws come from :attr:`SlipWrapper.slip_random`, a ``numpy.random.Generator`` of the
wrapper's own, reseeded by ``reset(seed=s)`` from a ``SeedSequence`` of ``s`` that differs from
the wrapped environment's (so that its draws are not those of the environment); ``reset()``
without a seed goes on with it. Two wrappers reset with the same seed slip alike.

## Information
Every ``step`` and ``step_without_slip`` adds ``info["slipped"]`` (whether the action was
replaced) and ``info["action_taken"]`` (the action the wrapped environment received).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, SupportsFloat

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker

from hula_envs.actuator_noise import ActuatorNoise, as_box_action, box_actions
from hula_envs.checks import is_int, is_number

__all__ = [
    "ActionSubset",
    "ActuatorNoise",
    "SlipWrapper",
    "as_box_action",
    "box_actions",
    "discrete_actions",
    "unslipped_step",
]

StepResult = tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]

# Spawn key of the slip stream: reset(seed=s) gives the slip generator SeedSequence(s, (key,)),
# a stream unrelated to the wrapped environment's np_random seeded with s.
_SLIP_STREAM = 0x51195

TRANSPARENT_WRAPPERS: tuple[type[gymnasium.Wrapper[Any, Any, Any, Any]], ...] = (
    PassiveEnvChecker,
    OrderEnforcing,
)
"""Wrappers that may sit outside a :class:`SlipWrapper` or an :class:`ActuatorNoise`: they
change nothing that the expert's step would bypass (``gymnasium.make`` adds them)."""


def discrete_actions(env: gymnasium.Env[Any, Any], who: str) -> spaces.Discrete:
    """``env.action_space`` if it is ``Discrete``; ``ValueError`` naming ``who`` otherwise."""
    space = env.action_space
    if not isinstance(space, spaces.Discrete):
        raise ValueError(
            f"{who} needs an environment with a Discrete action space, "
            f"got {type(space).__name__}: {space}"
        )
    return space


def _as_index(action: Any, n: int, start: int = 0) -> int:
    """``action`` as an int in ``start..start+n-1``; ``ValueError`` for anything else."""
    value = action
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if not is_int(value) or not start <= int(value) < start + n:
        raise ValueError(f"action must be an integer in {start}..{start + n - 1}, got {action!r}")
    return int(value)


class SlipWrapper(
    gymnasium.Wrapper[Any, Any, Any, Any],
    gymnasium.utils.RecordConstructorArgs,
):
    """Replaces the chosen action, with probability ``p``, by one drawn uniformly from ``actions``.

    See this module's docstring for the order of wrappers and the randomness.

    Arguments:
        env: an environment with a ``Discrete`` action space.
        p: the slip probability, a number in ``[0, 1]``.
        actions: the actions a slip draws from, distinct actions of ``env.action_space``;
            ``None`` (the default): all of them.

    Each step draws one uniform (slip or not) and, when it slips, one action index.
    """

    def __init__(
        self,
        env: gymnasium.Env[Any, Any],
        p: float,
        actions: Sequence[int] | None = None,
    ) -> None:
        space = discrete_actions(env, "SlipWrapper")
        if not is_number(p) or not 0.0 <= float(p) <= 1.0:
            raise ValueError(f"p (the slip probability) must be a number in [0, 1], got {p!r}")
        start, n = int(space.start), int(space.n)
        if actions is None:
            chosen = tuple(range(start, start + n))
        else:
            chosen = _distinct_actions(actions, space, "a sequence of integers or None")
        gymnasium.utils.RecordConstructorArgs.__init__(
            self, p=p, actions=None if actions is None else list(chosen)
        )
        super().__init__(env)
        self.p = float(p)
        self.slip_actions: tuple[int, ...] = chosen
        self._n = n
        self._start = start
        self._slip_random = np.random.default_rng()

    @property
    def slip_random(self) -> np.random.Generator:
        """The generator of the slip draws (reseeded by ``reset(seed=...)``)."""
        return self._slip_random

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._slip_random = np.random.default_rng(
                np.random.SeedSequence(seed, spawn_key=(_SLIP_STREAM,))
            )
        return obs, info

    def step(self, action: Any) -> StepResult:
        """Step with ``action``, replaced with probability ``p`` by a draw from ``actions``."""
        a = _as_index(action, self._n, self._start)
        slipped = bool(self._slip_random.random() < self.p)
        if slipped:
            a = self.slip_actions[int(self._slip_random.integers(len(self.slip_actions)))]
        return self._step(a, slipped)

    def step_without_slip(self, action: Any) -> StepResult:
        """Step with ``action`` exactly, drawing nothing: the expert's move.

        It steps the environment right inside this wrapper; wrappers outside it do not see it
        (see this module's docstring). ``info["slipped"]`` is ``False``.
        """
        return self._step(_as_index(action, self._n, self._start), False)

    def _step(self, a: int, slipped: bool) -> StepResult:
        obs, reward, terminated, truncated, info = self.env.step(a)
        info = dict(info)
        info["slipped"] = slipped
        info["action_taken"] = a
        return obs, reward, terminated, truncated, info


def _distinct_actions(actions: Any, space: spaces.Discrete, kind: str) -> tuple[int, ...]:
    """``actions`` as distinct actions of ``space``, at least one; ``ValueError`` otherwise
    (``kind`` says what was expected)."""
    if isinstance(actions, str | bytes) or not isinstance(actions, Sequence | np.ndarray):
        raise ValueError(f"actions must be {kind}, got {actions!r}")
    chosen = tuple(_check_member(a, space) for a in actions)
    if not chosen:
        raise ValueError("actions must hold at least one action")
    if len(set(chosen)) != len(chosen):
        raise ValueError(f"actions must be distinct, got {list(chosen)}")
    return chosen


def _check_member(action: Any, space: spaces.Discrete) -> int:
    start, n = int(space.start), int(space.n)
    if not is_int(action) or not start <= int(action) < start + n:
        raise ValueError(
            f"every action must be an integer of the action space {space} "
            f"({start}..{start + n - 1}), got {action!r}"
        )
    return int(action)


class ActionSubset(
    gymnasium.ActionWrapper[Any, Any, Any],
    gymnasium.utils.RecordConstructorArgs,
):
    """Keeps only ``actions`` of an environment: action ``i`` of ``Discrete(len(actions))`` is the
    wrapped environment's ``actions[i]``.

    Arguments:
        env: an environment with a ``Discrete`` action space.
        actions: distinct actions of ``env.action_space``, at least one, in the order the new
            indices take them (MiniGrid navigation: ``[0, 1, 2]``, left, right, forward).

    An action outside ``0..len(actions)-1`` raises ``ValueError``. :meth:`index_of` maps back.
    """

    def __init__(self, env: gymnasium.Env[Any, Any], actions: Sequence[int]) -> None:
        space = discrete_actions(env, "ActionSubset")
        chosen = _distinct_actions(actions, space, "a sequence of integers")
        gymnasium.utils.RecordConstructorArgs.__init__(self, actions=list(chosen))
        super().__init__(env)
        self.base_actions: tuple[int, ...] = chosen
        self.action_space = spaces.Discrete(len(chosen))

    def action(self, action: Any) -> int:
        """The wrapped environment's action for ``action`` of this wrapper's space."""
        return self.base_actions[_as_index(action, len(self.base_actions))]

    def index_of(self, base_action: int) -> int:
        """This wrapper's index of the wrapped environment's ``base_action``; ``ValueError`` if it
        is not one of ``actions``."""
        try:
            return self.base_actions.index(int(base_action))
        except ValueError:
            raise ValueError(
                f"action {base_action!r} of the wrapped environment is not one of this "
                f"ActionSubset's actions {list(self.base_actions)}"
            ) from None


def unslipped_step(env: gymnasium.Env[Any, Any]) -> Callable[[Any], StepResult]:
    """The function that makes an expert's move in ``env``: ``step_without_slip`` of its
    :class:`SlipWrapper`, ``step_without_noise`` of its :class:`ActuatorNoise` (the outermost
    of them), or ``env.step`` if it has neither.

    Raises ``ValueError`` if a wrapper other than ``PassiveEnvChecker`` and ``OrderEnforcing``
    sits outside that wrapper, since the expert's move would bypass it.
    """
    outside: list[str] = []
    layer: gymnasium.Env[Any, Any] = env
    while isinstance(layer, gymnasium.Wrapper):
        if isinstance(layer, SlipWrapper | ActuatorNoise):
            slip = isinstance(layer, SlipWrapper)
            if outside:
                name = type(layer).__name__
                method = "step_without_slip" if slip else "step_without_noise"
                example = (
                    "SlipWrapper(ActionSubset(ImgObsWrapper(gymnasium.make(id)), ...), p)"
                    if slip
                    else "ActuatorNoise(gymnasium.make(id), p, scale)"
                )
                raise ValueError(
                    f"{', '.join(outside)} sits outside the {name}: the expert's move "
                    f"({name}.{method}) would bypass it. Put {name} outermost, e.g. {example}"
                )
            if isinstance(layer, SlipWrapper):
                return layer.step_without_slip
            return layer.step_without_noise
        if not isinstance(layer, TRANSPARENT_WRAPPERS):
            outside.append(type(layer).__name__)
        layer = layer.env
    return env.step
