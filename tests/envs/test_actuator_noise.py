"""``hula_envs.wrappers.ActuatorNoise``: the slip of a Box action space, and its checks."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import OrderEnforcing, RecordEpisodeStatistics

from hula_envs.wrappers import ActuatorNoise, SlipWrapper, as_box_action, unslipped_step

# check_env warns that a wrapped env is checked (on purpose here).
quiet = pytest.mark.filterwarnings("ignore::UserWarning")


class Recorder(gym.Env[Any, Any]):
    """Keeps the actions it receives; a Box(-2, 2) action space of any shape."""

    observation_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)

    def __init__(self, shape: tuple[int, ...] = (1,), low: float = -2.0, high: float = 2.0):
        self.action_space = spaces.Box(low, high, shape, dtype=np.float32)
        self.received: list[Any] = []

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        self.received.append(action)
        return np.zeros(1, dtype=np.float32), 0.0, False, False, {}


def pendulum(**kwargs: Any) -> ActuatorNoise:
    return ActuatorNoise(gym.make("Pendulum-v1"), **kwargs)


@quiet
def test_check_env() -> None:
    check_env(pendulum(p=0.2, scale=0.1))
    check_env(pendulum())
    check_env(ActuatorNoise(gym.make("MountainCarContinuous-v0"), p=1.0))


@pytest.mark.parametrize(
    ("make", "kwargs", "match"),
    [
        (lambda: gym.make("FrozenLake-v1"), {}, r"Box action space .*got Discrete: Discrete\(4\)"),
        (lambda: Recorder(low=-np.inf), {}, "finite bounds"),
        (lambda: Recorder(), {"p": 1.5}, r"p \(the replacement probability\)"),
        (lambda: Recorder(), {"p": True}, r"p \(the replacement probability\)"),
        (lambda: Recorder(), {"scale": -0.1}, "scale"),
        (lambda: Recorder(), {"scale": math.inf}, "scale"),
        (lambda: Recorder(), {"scale": "0.1"}, "scale"),
    ],
)
def test_bad_arguments(make: Any, kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ActuatorNoise(make(), **kwargs)


def test_actions_are_checked_and_clipped_before_the_noise() -> None:
    inner = Recorder(shape=(2, 2))
    env = ActuatorNoise(inner)
    env.reset(seed=0)
    _, _, _, _, info = env.step([1.0, 5.0, -9.0, 0.5])  # a flat list of the right size
    expected = np.array([[1.0, 2.0], [-2.0, 0.5]], dtype=np.float32)
    np.testing.assert_array_equal(info["action_taken"], expected)
    np.testing.assert_array_equal(inner.received[-1], expected)
    assert info["perturbed"] is False and info["action_taken"].dtype == np.float32
    for bad in ([1.0, 2.0], [[1.0, np.nan], [0.0, 0.0]], "left", None, [[1, 2, 3, 4]]):
        with pytest.raises(ValueError, match=r"finite numbers of shape \(2, 2\)"):
            env.step(bad)
    with pytest.raises(ValueError, match=r"shape \(2, 2\)"):
        env.step_without_noise(np.zeros(3))
    assert len(inner.received) == 1  # nothing stepped on a refused action


def test_replacement_is_uniform_within_the_bounds() -> None:
    inner = Recorder()
    env = ActuatorNoise(inner, p=1.0)
    env.reset(seed=0)
    taken = np.array([env.step([1.5])[4]["action_taken"][0] for _ in range(4000)])
    assert np.all((taken >= -2.0) & (taken <= 2.0))
    assert abs(taken.mean()) < 4 * (4 / math.sqrt(12)) / math.sqrt(4000)
    assert abs(taken.std() - 4 / math.sqrt(12)) < 0.05


def test_probability_and_noise_scale() -> None:
    n = 4000
    env = ActuatorNoise(Recorder(low=-10.0, high=10.0), p=0.25)
    env.reset(seed=1)
    perturbed = [env.step([3.0])[4]["perturbed"] for _ in range(n)]
    assert abs(np.mean(perturbed) - 0.25) < 4 * math.sqrt(0.25 * 0.75 / n)
    # No replacement: noise of standard deviation scale * (high - low) / 2 = 0.5 around 3.
    env = ActuatorNoise(Recorder(low=-10.0, high=10.0), scale=0.05)
    env.reset(seed=2)
    infos = [env.step([3.0])[4] for _ in range(n)]
    taken = np.array([info["action_taken"][0] for info in infos])
    assert all(info["perturbed"] for info in infos)
    assert abs(taken.mean() - 3.0) < 4 * 0.5 / math.sqrt(n)
    assert abs(taken.std() - 0.5) < 0.03
    # Noise is clipped to the bounds.
    env = ActuatorNoise(Recorder(), scale=1.0)
    env.reset(seed=3)
    taken = np.array([env.step([2.0])[4]["action_taken"][0] for _ in range(500)])
    assert taken.max() == 2.0 and taken.min() >= -2.0 and (taken == 2.0).mean() > 0.3


def test_seeded_through_reset_and_apart_from_the_env() -> None:
    def run(seed: int) -> list[float]:
        env = ActuatorNoise(Recorder(), p=0.5, scale=0.1)
        env.reset(seed=seed)
        return [float(env.step([0.0])[4]["action_taken"][0]) for _ in range(30)]

    assert run(3) == run(3)
    assert run(3) != run(4)
    env = ActuatorNoise(Recorder(), p=0.5, scale=0.1)
    env.reset(seed=3)
    first = [float(env.step([0.0])[4]["action_taken"][0]) for _ in range(5)]
    env.reset()  # no seed: the noise stream goes on
    assert [float(env.step([0.0])[4]["action_taken"][0]) for _ in range(5)] != first
    env.reset(seed=3)  # reseeded: it starts over
    assert [float(env.step([0.0])[4]["action_taken"][0]) for _ in range(5)] == first
    # Its stream is neither the env's nor a SlipWrapper's with the same seed.
    assert isinstance(env.noise_random, np.random.Generator)
    env.reset(seed=5)
    slip = SlipWrapper(gym.make("FrozenLake-v1"), 0.5)
    slip.reset(seed=5)
    draws = env.noise_random.random(3)
    assert not np.allclose(draws, env.unwrapped.np_random.random(3))
    assert not np.allclose(draws, slip.slip_random.random(3))


def test_noise_draws_nothing_from_the_wrapped_env() -> None:
    env = pendulum(p=0.5, scale=0.2)
    env.reset(seed=0)
    before = repr(env.unwrapped.np_random.bit_generator.state)
    for _ in range(20):
        env.step(np.array([0.5]))
    assert repr(env.unwrapped.np_random.bit_generator.state) == before


def test_step_without_noise_is_exact_and_draws_nothing() -> None:
    inner = Recorder()
    env = ActuatorNoise(inner, p=1.0, scale=0.5)
    env.reset(seed=0)
    before = repr(env.noise_random.bit_generator.state)
    _, _, _, _, info = env.step_without_noise(np.array([0.25]))
    assert info["perturbed"] is False
    np.testing.assert_array_equal(info["action_taken"], [0.25])
    np.testing.assert_array_equal(env.step_without_noise([7.0])[4]["action_taken"], [2.0])
    assert repr(env.noise_random.bit_generator.state) == before


def test_unslipped_step_finds_it() -> None:
    env = pendulum(p=0.5)
    assert unslipped_step(env) == env.step_without_noise
    outer = OrderEnforcing(env)  # transparent: nothing it does is bypassed
    assert unslipped_step(outer) == env.step_without_noise
    with pytest.raises(ValueError, match="RecordEpisodeStatistics sits outside the ActuatorNoise"):
        unslipped_step(RecordEpisodeStatistics(env))
    plain = gym.make("Pendulum-v1")
    assert unslipped_step(plain) == plain.step


def test_records_its_arguments() -> None:
    env = pendulum(p=0.1, scale=0.2)
    assert env.spec is not None
    assert env.spec.additional_wrappers[-1].kwargs == {"p": 0.1, "scale": 0.2}
    assert (env.p, env.scale) == (0.1, 0.2)


def test_as_box_action() -> None:
    space = spaces.Box(-1.0, 1.0, (3,), dtype=np.float64)
    out = as_box_action((0.5, 2, -3), space, "the command")
    assert out.dtype == np.float64 and out.tolist() == [0.5, 1.0, -1.0]
    with pytest.raises(ValueError, match=r"the command must be finite numbers of shape \(3,\)"):
        as_box_action(0.5, space, "the command")
