"""What the tabular and the DQN trainer share: checks of their common settings, their world and
their vectorized environment."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any, Protocol

from gymnasium.vector import AutoresetMode

from hula_envs.vector import ExpertCallVectorEnv, GridWorldVectorEnv
from hula_envs.world import World, make_world


class TrainingSettings(Protocol):
    """The settings every trainer's config has (``TabularConfig``, ``DQNConfig``)."""

    @property
    def world(self) -> str: ...
    @property
    def slip(self) -> float | None: ...
    @property
    def algo(self) -> str: ...
    @property
    def gamma(self) -> float: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def eps_start(self) -> float: ...
    @property
    def eps_end(self) -> float: ...
    @property
    def call_cost(self) -> float: ...
    @property
    def seed(self) -> int: ...


def check_settings(config: TrainingSettings, positive: Iterable[str]) -> None:
    """``ValueError`` unless the common settings are valid and the fields ``positive`` are
    positive integers."""
    if config.algo not in ("hula", "penalty"):
        raise ValueError(f"algo must be 'hula' or 'penalty', got {config.algo!r}")
    if not 0.0 <= config.gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {config.gamma!r}")
    for name in positive:
        value = getattr(config, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if not 0.0 < config.eps_end <= config.eps_start <= 1.0:
        raise ValueError("epsilon must satisfy 0 < eps_end <= eps_start <= 1")
    if not math.isfinite(config.call_cost):
        raise ValueError("call_cost must be a finite number")
    if not isinstance(config.seed, int) or config.seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {config.seed!r}")


def training_world(config: TrainingSettings, **world_kwargs: Any) -> World:
    """The world ``config.world`` names, built by :func:`hula_envs.make_world` with the config's
    slip (where set) and ``world_kwargs`` (the DQN's window, for example)."""
    if config.slip is not None:
        world_kwargs["slip"] = config.slip
    return make_world(config.world, **world_kwargs)


def training_env(
    config: TrainingSettings, world: World, **kwargs: Any
) -> GridWorldVectorEnv | ExpertCallVectorEnv:
    """``config.num_envs`` copies of ``world`` stepped at once, with the expert's action (at
    ``config.call_cost``) for the penalty baseline; ``kwargs`` go to the vector env.

    Same-step autoreset: a copy that ends starts its next episode at once, and the ended
    episode's last observation and state come in ``infos["final_obs"]`` and
    ``infos["final_info"]``.
    """
    kwargs = {"world": world, "autoreset_mode": AutoresetMode.SAME_STEP, **kwargs}
    if config.algo == "penalty":
        return ExpertCallVectorEnv(config.num_envs, call_cost=config.call_cost, **kwargs)
    return GridWorldVectorEnv(config.num_envs, **kwargs)
