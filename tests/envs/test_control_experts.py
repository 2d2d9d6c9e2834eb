"""``hula_envs.control_experts``: the continuous-control experts and ``call_steps_for``."""

from __future__ import annotations

import math
import sys
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.wrappers import RescaleAction

from hula_envs.control_experts import (
    InvertedPendulumBalance,
    MountainCarPush,
    PendulumSwingUp,
    call_steps_for,
)
from hula_envs.experts import SHIPPED_EXPERTS, default_expert, load_expert
from hula_envs.wrappers import ActuatorNoise


def run(env: Any, expert: Any, seed: int) -> tuple[float, int, bool, list[float]]:
    """One episode of ``expert``: return, steps, terminated, and the angle of each step."""
    env.reset(seed=seed)
    total, steps, angles = 0.0, 0, []
    while True:
        action = expert(env)
        assert action.dtype == np.float32 and action.shape == env.action_space.shape
        assert env.action_space.contains(action)
        _, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        steps += 1
        state = env.unwrapped.state if hasattr(env.unwrapped, "state") else [0.0]
        angles.append(abs((float(state[0]) + math.pi) % (2 * math.pi) - math.pi))
        if terminated or truncated:
            return total, steps, bool(terminated), angles


# --- Pendulum-v1 ---------------------------------------------------------------------------------


def test_pendulum_swings_up_from_random_starts() -> None:
    env, expert = gym.make("Pendulum-v1"), PendulumSwingUp()
    returns = [run(env, expert, seed)[0] for seed in range(20)]
    assert np.mean(returns) > -250  # good agents: about -150
    assert expert.gain(10.0, 1.0, 1.0, 0.05) is expert.gain(10, 1, 1, 0.05)  # cached


def test_pendulum_balances_under_actuator_noise() -> None:
    env, expert = ActuatorNoise(gym.make("Pendulum-v1"), p=0.1), PendulumSwingUp()
    for seed in range(10):
        total, _, _, angles = run(env, expert, seed)
        assert max(angles[-50:]) < 0.5, (seed, max(angles[-50:]))
        assert total > -400


@pytest.mark.filterwarnings("ignore:.*precision lowered")  # RescaleAction's float64 bounds
def test_pendulum_expert_refusals() -> None:
    expert = PendulumSwingUp()
    with pytest.raises(ValueError, match="needs a PendulumEnv underneath"):
        expert(gym.make("MountainCarContinuous-v0"))
    with pytest.raises(ValueError, match="call reset"):
        expert(gym.make("Pendulum-v1").unwrapped)
    rescaled = RescaleAction(gym.make("Pendulum-v1"), -1.0, 1.0)
    rescaled.reset(seed=0)
    with pytest.raises(ValueError, match="a wrapper changes the actions"):
        expert(rescaled)
    for bad in ({"switch_angle": 0.0}, {"switch_angle": 4.0}, {"energy_gain": -1.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            PendulumSwingUp(**bad)


# --- MountainCarContinuous-v0 --------------------------------------------------------------------


def test_mountain_car_reaches_the_flag_every_time() -> None:
    env, expert = gym.make("MountainCarContinuous-v0"), MountainCarPush()
    for seed in range(20):
        total, steps, terminated, _ = run(env, expert, seed)
        assert terminated and steps < 200 and total > 80, (seed, steps, total)


def test_mountain_car_pushes_along_the_velocity() -> None:
    env, expert = gym.make("MountainCarContinuous-v0"), MountainCarPush()
    env.reset(seed=0)
    env.unwrapped.state = np.array([-0.5, 0.0])
    assert expert(env).tolist() == [-1.0]  # at rest: left
    env.unwrapped.state = np.array([-0.5, 0.01])
    assert expert(env).tolist() == [1.0]


# --- MuJoCo -------------------------------------------------------------------------------------


@pytest.mark.parametrize("noise", [0.0, 0.1])
def test_inverted_pendulum_stays_up(noise: float) -> None:
    pytest.importorskip("mujoco")
    env = ActuatorNoise(gym.make("InvertedPendulum-v5"), scale=noise)
    expert = InvertedPendulumBalance()
    for seed in range(10):
        _, steps, terminated, _ = run(env, expert, seed)
        assert steps == 1000 and not terminated, (seed, steps)
    assert expert.gain(env) is expert.gain(env)  # cached per model
    assert expert.gain(env).shape == (1, 4)


def test_inverted_double_pendulum_stays_up() -> None:
    pytest.importorskip("mujoco")
    env = ActuatorNoise(gym.make("InvertedDoublePendulum-v5"), scale=0.1)
    expert = InvertedPendulumBalance()
    for seed in range(5):
        _, steps, terminated, _ = run(env, expert, seed)
        assert steps == 1000 and not terminated, (seed, steps)


def test_inverted_pendulum_needs_scipy_and_a_mujoco_env(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("mujoco")
    with pytest.raises(ValueError, match="needs a Gymnasium MujocoEnv underneath"):
        InvertedPendulumBalance()(gym.make("Pendulum-v1"))
    env = gym.make("InvertedPendulum-v5")
    env.reset(seed=0)
    monkeypatch.setitem(sys.modules, "scipy.linalg", None)  # import scipy.linalg fails
    with pytest.raises(ValueError, match="InvertedPendulumBalance needs scipy"):
        InvertedPendulumBalance()(env)
    with pytest.raises(ValueError, match="control_cost must be a positive number"):
        InvertedPendulumBalance(control_cost=0.0)


# --- default_expert, load_expert, call_steps_for -------------------------------------------------


def test_default_and_shipped_experts() -> None:
    assert isinstance(default_expert(gym.make("Pendulum-v1")), PendulumSwingUp)
    noisy = ActuatorNoise(gym.make("MountainCarContinuous-v0"), p=0.1)
    assert isinstance(default_expert(noisy), MountainCarPush)
    for name in SHIPPED_EXPERTS:
        if name.startswith("hula_envs.control_experts:"):
            assert callable(load_expert(name))


def test_default_expert_for_mujoco() -> None:
    pytest.importorskip("mujoco")
    for env_id in ("InvertedPendulum-v5", "InvertedDoublePendulum-v5"):
        assert isinstance(default_expert(gym.make(env_id)), InvertedPendulumBalance)


class NoClock(gym.Env[Any, Any]):
    observation_space = spaces.Box(-1.0, 1.0, (1,))
    action_space = spaces.Box(-1.0, 1.0, (1,))


class Slow(NoClock):
    dt = 10.0


class Framed(NoClock):
    metadata = {"render_fps": 20}  # noqa: RUF012


def test_call_steps_for() -> None:
    assert call_steps_for(gym.make("Pendulum-v1")) == 10  # dt 0.05
    assert call_steps_for(gym.make("FrozenLake-v1")) == 1  # discrete: one move
    assert call_steps_for(gym.make("MountainCarContinuous-v0")) == 15  # no dt: 30 fps
    assert call_steps_for(Framed()) == 10
    assert call_steps_for(NoClock()) == 1
    assert call_steps_for(Slow()) == 1  # at least one step


def test_call_steps_for_mujoco() -> None:
    pytest.importorskip("mujoco")
    assert call_steps_for(gym.make("InvertedPendulum-v5")) == round(0.5 / 0.04)
    assert call_steps_for(gym.make("InvertedDoublePendulum-v5")) == 10  # dt 0.05


def test_the_mountain_car_push_drives_the_discrete_car_to_the_flag() -> None:
    env, expert = gym.make("MountainCar-v0"), MountainCarPush()
    for seed in range(5):
        env.reset(seed=seed)
        terminated = truncated = False
        while not (terminated or truncated):  # the time limit ends it at 200 steps
            _, _, terminated, truncated, _ = env.step(expert(env))
        assert terminated, seed  # the flag, before the time limit
    assert isinstance(default_expert(env), MountainCarPush)
    env.close()
