"""``hula_envs.envspec.EnvSpec`` for Box action spaces: ``slip`` and ``noise`` as
``ActuatorNoise``, and JSON that does not change for specs without noise."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from hula_envs.envspec import EnvSpec, EnvSpecError, WrapperSpec
from hula_envs.wrappers import ActuatorNoise, SlipWrapper


def test_json_without_noise_is_what_it_was() -> None:
    """Cache keys and artifacts hash ``dumps()``: a spec without noise must keep its text."""
    spec = EnvSpec(id="FrozenLake-v1", slip=0.1, actions=(0, 2))
    assert spec.dumps() == (
        '{"actions": [0, 2], "entry_point": null, "id": "FrozenLake-v1", "kwargs": {}, '
        '"max_episode_steps": null, "slip": 0.1, "slip_actions": null, "wrappers": []}'
    )
    assert "noise" not in EnvSpec(id="Pendulum-v1", slip=0.2).to_json()
    assert EnvSpec.loads(spec.dumps()) == spec


def test_noise_round_trips() -> None:
    spec = EnvSpec(
        id="Pendulum-v1",
        wrappers=(WrapperSpec("gymnasium.wrappers:TimeAwareObservation", {"flatten": True}),),
        slip=0.1,
        noise=0.05,
    )
    data = spec.to_json()
    assert data["noise"] == 0.05
    assert EnvSpec.loads(spec.dumps()) == spec and EnvSpec.from_json(data) == spec
    assert EnvSpec.from_json({"id": "Pendulum-v1", "noise": 0}).noise == 0.0
    assert EnvSpec.from_json({"id": "Pendulum-v1"}).noise == 0.0


@pytest.mark.parametrize("noise", [-0.1, math.inf, math.nan, True, "0.1", None])
def test_bad_noise(noise: Any) -> None:
    with pytest.raises(EnvSpecError, match="noise must be a finite number >= 0"):
        EnvSpec.from_json({"id": "Pendulum-v1", "noise": noise})


def test_make_env_wraps_a_box_env_in_actuator_noise() -> None:
    env = EnvSpec(id="Pendulum-v1", slip=0.1, noise=0.2).make_env()
    assert isinstance(env, ActuatorNoise) and (env.p, env.scale) == (0.1, 0.2)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.5], dtype=np.float32))
    assert "perturbed" in info
    only_noise = EnvSpec(id="Pendulum-v1", noise=0.2).make_env()
    assert isinstance(only_noise, ActuatorNoise) and only_noise.p == 0.0
    plain = EnvSpec(id="MountainCarContinuous-v0").make_env()
    assert not isinstance(plain, ActuatorNoise)
    vec = EnvSpec(id="Pendulum-v1", slip=0.1).make_vec(2, seed=0)
    assert vec.action_space.shape == (2, 1)
    vec.close()


def test_discrete_envs_are_as_before() -> None:
    env = EnvSpec(id="FrozenLake-v1", slip=0.1).make_env()
    assert isinstance(env, SlipWrapper) and env.p == pytest.approx(0.1)
    with pytest.raises(EnvSpecError, match="noise applies to a Box action space"):
        EnvSpec(id="FrozenLake-v1", noise=0.1).make_env()


@pytest.mark.parametrize("field", [{"actions": (0,)}, {"slip_actions": (0,)}])
def test_action_subsets_do_not_apply_to_box(field: dict[str, Any]) -> None:
    with pytest.raises(EnvSpecError, match="actions and slip_actions apply to a Discrete"):
        EnvSpec(id="Pendulum-v1", **field).make_env()


def test_json_text_is_deterministic() -> None:
    spec = EnvSpec(id="Pendulum-v1", noise=0.3)
    assert json.loads(spec.dumps())["noise"] == 0.3
    assert spec.dumps() == EnvSpec.loads(spec.dumps()).dumps()
