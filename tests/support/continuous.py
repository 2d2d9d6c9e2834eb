"""Continuous-action policies with random weights, for the tests (no training, no torch), and a
stand-in expert for Pendulum until the shipped one (``hula_envs.experts``) lands."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from hula_envs.envspec import EnvSpec
from hula_service.policies.actionbox import ActionBox
from hula_service.policies.continuous import ContinuousPolicy, tensor_shapes
from hula_service.policies.spaces import ObservationSpace

PENDULUM_OBSERVATION = {
    "type": "Box",
    "shape": [3],
    "dtype": "float32",
    "low": [-1.0, -1.0, -8.0],
    "high": [1.0, 1.0, 8.0],
}
"""Pendulum-v1's observation space as data: cos, sin and the angular velocity."""
STATS = {"episodes": 1, "env_steps": 1, "wall_time_s": 0.0, "expert_calls": 0}
"""Training stats the registry serves (no ``unlearned`` reasons: it counts as learned)."""


def pendulum_spec(max_episode_steps: int | None = None) -> EnvSpec:
    return EnvSpec(id="Pendulum-v1", max_episode_steps=max_episode_steps)


def continuous_policy(
    *,
    spec: EnvSpec | None = None,
    observation: dict[str, Any] | None = None,
    action: ActionBox | None = None,
    call_steps: int = 3,
    hidden: tuple[int, ...] = (16,),
    seed: int = 0,
    penalty: bool = False,
) -> ContinuousPolicy:
    """A Pendulum policy (a torque in [-2, 2]) unless told otherwise: random weights (a
    penalty agent's, whose critics read the call too, with ``penalty``)."""
    space = ObservationSpace.from_json(observation or PENDULUM_OBSERVATION)
    box = action or ActionBox.of((1,), -2.0, 2.0)
    arch = {
        "obs_size": space.flat_size,
        "action_size": box.size,
        "hidden_actor": list(hidden),
        "hidden_critic": list(hidden),
        "return_scale": 100.0,
        "activation": "relu",
        "critics": ["q1", "q2", "q", "m"],
        "call_input": penalty,
    }
    rng = np.random.default_rng(seed)
    tensors = {
        k: (rng.normal(size=s) * 0.1).astype(np.float32) for k, s in tensor_shapes(arch).items()
    }
    return ContinuousPolicy(
        env=spec or pendulum_spec(),
        space=space,
        action=box,
        tensors=tensors,
        architecture=arch,
        algo="penalty" if penalty else "hula",
        settings={"gamma": 0.99},
        stats=dict(STATS),
        call_steps=call_steps,
    )


def save_continuous(path: Path, **kwargs: Any) -> ContinuousPolicy:
    """:func:`continuous_policy` written as an artifact at ``path``."""
    policy = continuous_policy(**kwargs)
    policy.save(path)
    return policy


def swing_up(env: Any) -> np.ndarray[Any, np.dtype[np.float32]]:
    """A stand-in Pendulum expert: pump energy towards the top, a PD controller near it."""
    theta, speed = (float(x) for x in env.unwrapped.state)
    theta = (theta + math.pi) % (2 * math.pi) - math.pi  # 0 at the top
    if abs(theta) < 0.6:
        torque = -10.0 * theta - 2.0 * speed
    else:
        energy = 0.5 * speed**2 + 10.0 * (math.cos(theta) - 1.0)  # 0 at rest at the top
        torque = -2.0 * np.sign(speed * energy or 1.0)
    return np.array([np.clip(torque, -2.0, 2.0)], dtype=np.float32)
