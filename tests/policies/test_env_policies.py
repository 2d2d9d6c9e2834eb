"""Env specs, observation spaces as data, and environment policies' artifacts."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.envs.toy_text.frozen_lake import FrozenLakeEnv

from hula_envs.envspec import EnvSpec, EnvSpecError, WrapperSpec, action_names
from hula_service.policies.artifact import load_policy, load_world_policy
from hula_service.policies.envpolicy import EnvDQNPolicy
from hula_service.policies.policy import ObservationError, PolicyError
from hula_service.policies.spaces import ObservationSpace
from tests.support.env_policies import LAVAGAP, env_policy

# --- env specs ---------------------------------------------------------------------------------


def test_env_spec_json_round_trip() -> None:
    spec = EnvSpec(
        entry_point="gymnasium.envs.toy_text.frozen_lake:FrozenLakeEnv",
        kwargs={"is_slippery": False, "map_name": "4x4"},
        wrappers=(WrapperSpec("gymnasium.wrappers:TimeAwareObservation", {"flatten": True}),),
        max_episode_steps=30,
        actions=(2, 1),
        slip=0.1,
        slip_actions=(0,),
    )
    again = EnvSpec.loads(spec.dumps())
    assert again == spec and again.to_json() == json.loads(spec.dumps())
    assert EnvSpec.from_json(LAVAGAP.to_json()) == LAVAGAP


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({}, "exactly one of 'id' and 'entry_point'"),
        ({"id": "A-v0", "entry_point": "m:f"}, "exactly one"),
        ({"entry_point": "not a target"}, "'module:Name'"),
        ({"id": "A-v0", "wrappers": [{"target": "os.system"}]}, "'module:Name'"),
        ({"id": "A-v0", "wrappers": "x"}, "wrappers must be a list"),
        ({"id": "A-v0", "slip": 1.5}, "slip must be a number in [0, 1]"),
        ({"id": "A-v0", "actions": [0, 0]}, "distinct"),
        ({"id": "A-v0", "actions": [-1]}, "non-negative"),
        ({"id": "A-v0", "actions": [0, 1], "slip_actions": [2]}, "index the 2 actions"),
        ({"id": "A-v0", "max_episode_steps": 0}, "positive integer"),
        ({"id": "A-v0", "kwargs": {"x": float("nan")}}, "non-finite"),
        ({"id": "A-v0", "colour": "red"}, "unknown env spec fields ['colour']"),
        ([], "JSON object"),
    ],
)
def test_env_spec_refusals(data: object, message: str) -> None:
    with pytest.raises(EnvSpecError, match=message.replace("[", r"\[").replace("]", r"\]")):
        EnvSpec.from_json(data)


def test_make_env_applies_wrappers_subset_and_slip() -> None:
    pytest.importorskip("minigrid")
    env = LAVAGAP.make_env()
    assert env.action_space == spaces.Discrete(3)
    assert env.observation_space.shape == (7, 7, 3)
    assert env.get_wrapper_attr("p") == pytest.approx(0.2)
    assert action_names(env, LAVAGAP) == ["left", "right", "forward"]
    env.close()
    vec = LAVAGAP.make_vec(2, seed=3)
    assert vec.single_observation_space.shape == (147,)
    obs, _ = vec.reset(seed=3)
    again, _ = LAVAGAP.make_vec(2).reset(seed=3)
    assert np.array_equal(obs, again)
    vec.close()


def test_entry_point_env_and_numbered_action_names() -> None:
    spec = EnvSpec(
        entry_point="gymnasium.envs.toy_text.frozen_lake:FrozenLakeEnv",
        kwargs={"is_slippery": False},
        max_episode_steps=10,
    )
    env = spec.make_env()
    assert action_names(env, spec) == ["left", "down", "right", "up"]  # Gymnasium's names
    env.close()
    spec = EnvSpec(id="CartPole-v1")  # no enum, no documented names here: numbers
    env = spec.make_env()
    assert action_names(env, spec) == ["0", "1"]
    env.close()


class _MyLake(FrozenLakeEnv):
    """A subclass keeps its base's action names."""


@pytest.mark.parametrize(
    ("spec", "names"),
    [
        (EnvSpec(id="FrozenLake-v1"), ["left", "down", "right", "up"]),
        (EnvSpec(id="FrozenLake-v1", actions=(3, 1)), ["up", "down"]),  # the subset, in order
        (EnvSpec(id="CliffWalking-v1"), ["up", "right", "down", "left"]),
        (EnvSpec(id="Taxi-v4"), ["south", "north", "east", "west", "pickup", "dropoff"]),
        (EnvSpec(id="Blackjack-v1"), ["stick", "hit"]),
        (EnvSpec(id="hula/TrapWorld-v0", actions=(1, 3)), ["down", "right"]),
        (EnvSpec(entry_point=f"{__name__}:_MyLake"), ["left", "down", "right", "up"]),
    ],
)
def test_toy_text_actions_have_their_documented_names(spec: EnvSpec, names: list[str]) -> None:
    env = spec.make_env()
    assert action_names(env, spec) == names
    env.close()


# --- observation spaces ------------------------------------------------------------------------

GYM_SPACES = [
    spaces.Box(0, 255, (2, 3), np.uint8),
    spaces.Box(np.float32([-1, 0]), np.float32([1, np.inf]), dtype=np.float32),
    spaces.Discrete(4, start=2),
    spaces.MultiDiscrete([3, 2]),
    spaces.Dict({"b": spaces.Discrete(3), "a": spaces.Box(-1, 1, (2,))}),
]


@pytest.mark.parametrize("space", GYM_SPACES, ids=lambda s: type(s).__name__)
def test_flatten_matches_gymnasium(space: spaces.Space) -> None:  # type: ignore[type-arg]
    ours = ObservationSpace.from_json(
        json.loads(json.dumps(ObservationSpace.from_gym(space).to_json()))
    )
    space.seed(0)
    samples = [space.sample() for _ in range(5)]
    for s in samples:
        flat, single = ours.flatten(_plain(s))
        assert single and np.array_equal(flat[0], spaces.flatten(space, s).astype(np.float64))
    assert ours.flat_size == spaces.flatdim(space)
    if not isinstance(space, spaces.Dict):
        batch, single = ours.flatten([_plain(s) for s in samples])
        assert not single and batch.shape == (5, ours.flat_size)


def _plain(x: object) -> object:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    return np.asarray(x).tolist()


def test_observation_errors_name_the_shape_and_bounds() -> None:
    box = ObservationSpace.from_gym(spaces.Box(0, 10, (7, 7, 3), np.uint8))
    with pytest.raises(ObservationError, match=r"shape \[7, 7, 3\] \(or \[n, 7, 7, 3\]"):
        box.flatten([1, 2, 3])
    with pytest.raises(ObservationError, match=r"whole numbers \(uint8\), got 0.5"):
        box.flatten(np.full((7, 7, 3), 0.5))
    with pytest.raises(ObservationError, match=r"11 is outside \[0, 10\]"):
        box.flatten(np.full((7, 7, 3), 11))
    disc = ObservationSpace.from_gym(spaces.Discrete(3))
    with pytest.raises(ObservationError, match=r"outside \[0, 2\]"):
        disc.flatten(3)
    with pytest.raises(ObservationError, match=r"shape \[\]"):
        disc.flatten([[1]])


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"type": "Tuple"}, "type must be Box"),
        ({"type": "Box", "shape": [0], "dtype": "uint8", "low": 0, "high": 1}, "positive"),
        ({"type": "Box", "shape": [2], "dtype": "object", "low": 0, "high": 1}, "dtype"),
        ({"type": "Box", "shape": [2], "dtype": "uint8", "low": 2, "high": 1}, "low is above"),
        ({"type": "Box", "shape": [2], "dtype": "uint8", "low": [0], "high": 1}, "2 numbers"),
        ({"type": "Discrete", "shape": [], "dtype": "int64", "low": 0, "high": "inf"}, "fewer"),
        ({"type": "Box", "shape": [4096, 4096], "dtype": "uint8", "low": 0, "high": 1}, "more"),
        ({"type": "Box", "shape": [2], "dtype": "float32", "low": 10**400, "high": 1}, "too large"),
        ({"type": "Discrete", "shape": [], "dtype": "int64", "low": 0.5, "high": 3}, "whole"),
    ],
)
def test_space_refusals(data: dict[str, object], message: str) -> None:
    with pytest.raises(PolicyError, match=message):
        ObservationSpace.from_json(data)


# --- artifacts ---------------------------------------------------------------------------------


def test_env_policy_round_trip(tmp_path: Path) -> None:
    policy = env_policy()
    out = policy.save(tmp_path / "p")
    meta = json.loads((out / "policy.json").read_text())
    assert meta["kind"] == "env-dqn" and meta["env"] == LAVAGAP.to_json()
    assert meta["observation"] == {
        "type": "Box",
        "shape": [7, 7, 3],
        "dtype": "uint8",
        "low": 0,
        "high": 255,
    }
    loaded = load_policy(out)
    assert isinstance(loaded, EnvDQNPolicy) and loaded.action_names == ["left", "right", "forward"]
    obs = np.random.default_rng(0).integers(0, 11, (4, 7, 7, 3))
    assert np.array_equal(loaded.q_values(obs), policy.q_values(obs))
    assert loaded.act(obs[0]) == int(np.argmax(policy.q_values(obs[0])))
    with pytest.raises(PolicyError, match="not of a world"):
        load_world_policy(out)


def test_loading_imports_neither_torch_nor_the_env_package(tmp_path: Path) -> None:
    out = env_policy().save(tmp_path / "p")
    code = (
        "import sys; from hula_service.policies.artifact import load_policy; "
        f"p = load_policy({str(out)!r}); p.act([[[0, 0, 0]] * 7] * 7); "
        "print(sorted(m for m in ('torch', 'minigrid') if m in sys.modules))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda m: m.update(env={"id": "A-v0", "wrappers": [{"target": "x y"}]}), "invalid env"),
        (lambda m: m["observation"].update(shape=[7, 7]), "obs_size 147 does not match"),
        (lambda m: m.update(actions=["a", "a", "b"]), "distinct"),
        (lambda m: m.update(algorithm="penalty"), "a penalty policy's last action is 'call'"),
        (lambda m: m.update(algorithm="greedy"), "unknown algorithm 'greedy'"),
        (lambda m: m.pop("env"), "missing field 'env'"),
    ],
)
def test_bad_env_artifacts_name_the_file(tmp_path: Path, change: object, message: str) -> None:
    out = env_policy().save(tmp_path / "p")
    meta = json.loads((out / "policy.json").read_text())
    change(meta)  # type: ignore[operator]
    (out / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyError, match=r"policy\.json") as err:
        load_policy(out)
    assert message in str(err.value)


def test_make_env_rebuilds_it_on_explicit_call(tmp_path: Path) -> None:
    pytest.importorskip("minigrid")
    loaded = load_policy(env_policy().save(tmp_path / "p"))
    assert isinstance(loaded, EnvDQNPolicy)
    env = loaded.make_env()
    obs, _ = env.reset(seed=0)
    assert loaded.act(obs) in (0, 1, 2)
    assert isinstance(env.unwrapped, gymnasium.Env)
    env.close()


def test_a_network_of_the_variance_itself_answers_it_and_saves(tmp_path: Path) -> None:
    """``network.variance: direct``: the second output is the variance (scaled), not M; it
    survives a save and load, and another value is refused with its name."""
    moment = env_policy(seed=3)
    direct = env_policy(seed=3, variance="direct")
    obs = np.random.default_rng(0).integers(0, 10, size=(5, 7, 7, 3)).astype(np.uint8)
    q_m, var_m = moment._q_and_var(moment.observations(obs, batch=True)[0])
    q_d, var_d = direct._q_and_var(direct.observations(obs, batch=True)[0])
    np.testing.assert_allclose(q_m, q_d)
    np.testing.assert_allclose(var_d - q_d**2, var_m, rtol=1e-6, atol=1e-9)  # M = Var + Q^2
    direct.save(tmp_path / "direct")
    loaded = load_policy(tmp_path / "direct")
    assert isinstance(loaded, EnvDQNPolicy) and loaded.architecture["variance"] == "direct"
    np.testing.assert_allclose(loaded.variance(obs), direct.variance(obs))
    with pytest.raises(PolicyError, match=r"network\.variance"):
        env_policy(variance="spread")
