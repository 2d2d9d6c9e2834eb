"""Environment policies with random weights, for the tests: no training, no env package."""

from __future__ import annotations

from typing import Any

import numpy as np

from hula_envs.envspec import EnvSpec, WrapperSpec
from hula_service.policies.envpolicy import EnvDQNPolicy
from hula_service.policies.mlp import tensor_shapes
from hula_service.policies.spaces import ObservationSpace


def lavagap(max_episode_steps: int | None = None) -> EnvSpec:
    """MiniGrid's LavaGap, image observations, its 3 navigation actions, slip 0.2."""
    return EnvSpec(
        id="MiniGrid-LavaGapS7-v0",
        wrappers=(WrapperSpec("minigrid.wrappers:ImgObsWrapper"),),
        actions=(0, 1, 2),
        slip=0.2,
        max_episode_steps=max_episode_steps,
    )


LAVAGAP = lavagap()
"""A MiniGrid spec: only data here (nothing imports minigrid unless an env is built)."""

IMAGE = {"type": "Box", "shape": [7, 7, 3], "dtype": "uint8", "low": 0, "high": 255}


def env_policy(
    space: dict[str, Any] | None = None,
    *,
    actions: list[str] | None = None,
    spec: EnvSpec = LAVAGAP,
    hidden: tuple[int, ...] = (8,),
    seed: int = 0,
    algo: str = "hula",
    variance: str | None = None,
) -> EnvDQNPolicy:
    """A policy of ``spec`` over ``space`` (MiniGrid's 7x7x3 image by default); a penalty one
    has ``call`` after ``actions``; ``variance``: its ``network.variance`` (none: M)."""
    obs_space = ObservationSpace.from_json(space or IMAGE)
    names = (actions or ["left", "right", "forward"]) + (["call"] if algo == "penalty" else [])
    arch = {
        "obs_size": obs_space.flat_size,
        "hidden": list(hidden),
        "n_actions": len(names),
        "shared_trunk": False,
        "activation": "relu",
        "return_scale": 1.0,
    }
    if variance is not None:
        arch["variance"] = variance
    rng = np.random.default_rng(seed)
    tensors = {
        k: rng.normal(0, 0.1, size=s).astype(np.float32) for k, s in tensor_shapes(arch).items()
    }
    return EnvDQNPolicy(
        env=spec,
        space=obs_space,
        actions=names,
        algo=algo,
        settings={"gamma": 0.9},
        stats={"episodes": 1, "env_steps": 1, "wall_time_s": 0.0, "expert_calls": 0},
        tensors=tensors,
        architecture=arch,
    )
