"""The robot/expert AEC environment over a continuous-control base, ``hitl_continuous_v0``."""

from __future__ import annotations

import logging
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, seed_test
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from hula_envs import hitl_continuous_v0, hitl_v0
from hula_envs.control_experts import PendulumSwingUp
from hula_envs.hitl.continuous import raw_env
from hula_envs.wrappers import ActuatorNoise

# PettingZoo's checkers warn about Dict observations, agent names and different spaces.
quiet_api = pytest.mark.filterwarnings("ignore::UserWarning")


def noisy(p: float = 0.1, scale: float = 0.05) -> Any:
    return ActuatorNoise(gym.make("Pendulum-v1"), p=p, scale=scale)


def pendulum_env(**kwargs: Any) -> Any:
    kwargs.setdefault("base", noisy())
    return hitl_continuous_v0.env(expert=PendulumSwingUp(), **kwargs)


def act(robot: bool, ask: int = 0, command: float = 0.0) -> Any:
    value = np.array([command], dtype=np.float32)
    return {"command": value, "ask": ask} if robot else value


# --- PettingZoo's own tests -------------------------------------------------------------------


@quiet_api
@pytest.mark.parametrize("base", ["plain", "noisy"])
@pytest.mark.parametrize("budget", [0, 2])
@pytest.mark.parametrize("shared", [False, True])
def test_pettingzoo_tests(base: str, budget: int, shared: bool) -> None:
    def make() -> Any:
        inner = gym.make("Pendulum-v1") if base == "plain" else noisy()
        kwargs = {"budget": budget, "call_cost": 0.5, "shared_observation_space": shared}
        return hitl_v0.env(base=inner, expert=PendulumSwingUp(), call_steps=3, **kwargs)

    api_test(make(), num_cycles=300)
    seed_test(make, num_cycles=300)


@quiet_api
def test_pettingzoo_parallel_tests() -> None:
    def make() -> Any:
        return hitl_continuous_v0.parallel_env(base=noisy(), expert=PendulumSwingUp(), budget=2)

    parallel_api_test(make(), num_cycles=300)
    parallel_seed_test(make)


# --- spaces and observations ------------------------------------------------------------------


def test_spaces_and_masks() -> None:
    e = pendulum_env(budget=1)
    box = e.unwrapped.base.action_space
    robot_space = e.action_space("robot")
    assert isinstance(robot_space, spaces.Dict) and robot_space["ask"] == spaces.Discrete(2)
    assert robot_space["command"] == box and robot_space["command"] is not box
    assert e.action_space("expert") == box
    assert set(e.observation_space("expert").spaces) == {"observation", "budget_left"}
    e.reset(seed=0)
    obs = e.observe("robot")
    assert obs["ask_mask"].tolist() == [1, 1] and obs["budget_left"].tolist() == [1]
    assert e.infos["robot"]["action_mask"]["ask"].tolist() == [1, 1]
    assert "action_mask" not in e.infos["expert"]
    e.step(act(True, ask=1))
    assert e.observe("robot")["ask_mask"].tolist() == [0, 0]  # off turn
    for _ in range(e.unwrapped.call_steps):
        e.step(act(False))
    assert e.agent_selection == "robot"
    assert e.observe("robot")["ask_mask"].tolist() == [1, 0]  # budget spent


@quiet_api
def test_shared_spaces_mask_the_experts_ask() -> None:
    e = pendulum_env(shared_observation_space=True, call_steps=2)
    assert e.action_space("expert") is e.action_space("robot")
    assert e.observation_space("expert") is e.observation_space("robot")
    e.reset(seed=0)
    e.step(act(True, ask=1))
    assert e.observe("expert")["ask_mask"].tolist() == [1, 0]
    e.step(act(True, ask=0, command=0.5))  # the expert's command, as a Dict
    assert e.agent_selection == "expert"
    e.step(act(True, ask=1))  # the expert's ask is illegal: it ends the episode through env()
    assert e.terminations == {"robot": True, "expert": True}
    assert e.rewards == {"robot": 0.0, "expert": -1.0}


# --- a call -------------------------------------------------------------------------------------


def test_a_call_hands_control_to_the_expert_for_call_steps() -> None:
    e = pendulum_env(base=noisy(p=1.0), budget=2, call_cost=0.5, call_steps=3)
    e.reset(seed=0)
    e.step(act(True, command=1.0))  # the robot's command goes through the noise
    assert e.unwrapped.base_info["perturbed"] is True and e.unwrapped.world_steps == 1
    e.step(act(True, ask=1, command=99.0))  # asking: the command is ignored
    assert e.rewards == {"robot": -0.5, "expert": -0.5}
    assert (e.unwrapped.calls, e.unwrapped.budget_left, e.unwrapped.world_steps) == (1, 1, 1)
    for left in (3, 2, 1):
        assert e.agent_selection == "expert" and e.infos["expert"]["call_steps_left"] == left
        suggestion = e.infos["expert"]["suggested_action"]
        assert suggestion.dtype == np.float32 and suggestion.shape == (1,)
        e.step(suggestion)
        info = e.unwrapped.base_info
        assert info["perturbed"] is False  # without noise
        np.testing.assert_array_equal(info["action_taken"], suggestion)
    assert e.agent_selection == "robot" and e.infos["robot"]["call_steps_left"] == 0
    assert (e.unwrapped.calls, e.unwrapped.world_steps) == (1, 4)


def test_default_call_steps_is_half_a_second() -> None:
    assert pendulum_env().unwrapped.call_steps == 10
    assert raw_env(base=gym.make("Pendulum-v1"), call_steps=4).call_steps == 4


def test_the_expert_swings_the_pendulum_up_when_always_asked() -> None:
    e = pendulum_env(base=noisy(p=0.1), budget=20)  # 20 calls of 10 steps: the whole episode
    e.reset(seed=3)
    total = 0.0
    for agent in e.agent_iter():
        _, reward, terminated, truncated, info = e.last()
        total += reward if agent == "robot" else 0.0
        if terminated or truncated:
            e.step(None)
        elif agent == "robot":
            e.step(act(True, ask=1))
        else:
            e.step(info["suggested_action"])
    assert e.unwrapped.calls == 20 and total > -250


def test_episode_end_ends_the_call() -> None:
    e = pendulum_env(max_cycles=4, call_steps=10)
    e.reset(seed=0)
    e.step(act(True, ask=1))
    for _ in range(4):
        e.step(act(False))
    assert e.terminations["robot"] is False and e.truncations == {"robot": True, "expert": True}
    assert e.agent_selection == "robot" and e.infos["robot"]["call_steps_left"] == 0
    assert e.infos["expert"]["suggested_action"] is None


# --- illegal and bad actions, arguments -----------------------------------------------------------


ILLEGAL_LOGGER = "hula_envs.hitl.continuous"


def play_out(e: Any) -> dict[str, float]:
    """Every agent's last reward, stepping None: all agents are done."""
    returns = {}
    for agent in e.agent_iter():
        _, reward, terminated, truncated, _ = e.last()
        assert terminated and truncated  # as TerminateIllegalWrapper sets both
        returns[agent] = reward
        e.step(None)
    return returns


@quiet_api
def test_asking_with_no_budget_terminates_through_env() -> None:
    e = pendulum_env(budget=0, illegal_reward=-50.0)
    e.reset(seed=0)
    e.step(act(True, ask=1))
    assert e.terminations == {"robot": True, "expert": True}
    assert e.rewards == {"robot": -50.0, "expert": 0.0}


@pytest.mark.parametrize("budget", [0, 2])
def test_illegal_ask_terminates_with_the_default_penalty(
    budget: int, caplog: pytest.LogCaptureFixture
) -> None:
    """Through env(): the robot's ask with its budget spent ends the game, -1 for the robot."""
    e = pendulum_env(budget=budget, call_cost=0.5, call_steps=1)
    # Stock wrappers only: env() is OrderEnforcingWrapper(raw_env).
    assert isinstance(e, OrderEnforcingWrapper) and e.env is e.unwrapped
    e.reset(seed=0)
    raw = e.unwrapped
    for _ in range(budget):  # spend the budget
        e.step(act(True, ask=1))
        e.step(act(False))
    obs, *_ = e.last()
    assert e.agent_selection == "robot" and obs["ask_mask"].tolist() == [1, 0]
    steps = raw.world_steps
    with caplog.at_level(logging.WARNING, logger=ILLEGAL_LOGGER):
        e.step(act(True, ask=1))
    assert "Illegal move" in caplog.text
    # The base did not step, no call was made, and both agents are done.
    assert (raw.world_steps, raw.budget_left, raw.calls) == (steps, 0, budget)
    assert e.terminations == {"robot": True, "expert": True}
    assert e.truncations == {"robot": True, "expert": True}
    assert e.rewards == {"robot": -1.0, "expert": 0.0}
    for agent in ("robot", "expert"):
        assert e.observe(agent).get("ask_mask", np.zeros(2)).tolist() == [0, 0]
    assert e.infos["robot"]["action_mask"]["ask"].tolist() == [0, 0]
    assert e.infos["expert"]["suggested_action"] is None
    assert e.agent_selection == "robot"
    assert play_out(e)["robot"] == -1.0  # the expert still collects its pending rewards
    assert e.agents == []
    e.reset(seed=1)  # a new episode starts normally
    assert e.agents == ["robot", "expert"] and raw.budget_left == budget
    assert not e.terminations["robot"] and not e.truncations["robot"]


def test_raw_env_terminates_on_request_and_raises_by_default() -> None:
    raw = raw_env(base=gym.make("Pendulum-v1"), budget=0, illegal="terminate", illegal_reward=-3)
    assert raw.illegal_reward == -3.0
    raw.reset(seed=0)
    with pytest.raises(ValueError, match="'ask' must be 0 or 1"):  # malformed: still an error
        raw.step({"command": [0.0], "ask": 2})
    assert not raw.terminations["robot"]
    raw.step(act(True, ask=1))
    assert raw.rewards == {"robot": -3.0, "expert": 0.0}
    assert raw.terminations == raw.truncations == {"robot": True, "expert": True}
    strict = raw_env(base=gym.make("Pendulum-v1"), budget=0)
    assert strict.illegal == "raise" and strict.illegal_reward is None
    strict.reset(seed=0)
    with pytest.raises(ValueError, match="budget of 0 calls is spent"):
        strict.step(act(True, ask=1))
    assert not strict.terminations["robot"]
    with pytest.raises(ValueError, match="illegal_reward applies only"):
        raw_env(base=gym.make("Pendulum-v1"), illegal_reward=-3)


def test_parallel_env_illegal_ask_ends_the_episode() -> None:
    p = hitl_continuous_v0.parallel_env(base=noisy(), budget=0)
    p.reset(seed=0)
    _, rewards, terminations, truncations, _ = p.step(
        {"robot": act(True, ask=1), "expert": act(False)}
    )
    assert rewards == {"robot": -1.0, "expert": 0.0}
    assert terminations == truncations == {"robot": True, "expert": True}
    assert p.agents == []


def test_illegal_raise_and_bad_commands() -> None:
    e = pendulum_env(budget=0, illegal="raise")
    e.reset(seed=0)
    with pytest.raises(ValueError, match="the robot cannot ask: its budget of 0 calls is spent"):
        e.step(act(True, ask=1))
    for bad, match in [
        (np.array([0.0]), "must be a dict with 'command' and 'ask'"),
        ({"command": [0.0], "ask": 2}, "'ask' must be 0 or 1"),
        ({"command": [0.0], "ask": 0.5}, "must be an integer"),
        ({"command": [0.0, 1.0], "ask": 0}, r"command must be finite numbers of shape \(1,\)"),
        ({"command": [np.nan], "ask": 0}, "finite numbers"),
        ({"command": [0.0], "ask": 0, "speed": 1}, "must be a dict"),
    ]:
        with pytest.raises(ValueError, match=match):
            e.step(bad)
    assert e.unwrapped.world_steps == 0
    e.step({"command": [5.0], "ask": 0})  # clipped to the bounds
    np.testing.assert_array_equal(e.unwrapped.base_info["action_taken"], [2.0])


def test_expert_command_checks() -> None:
    e = pendulum_env(illegal="raise", call_steps=1)
    e.reset(seed=0)
    e.step(act(True, ask=1))
    with pytest.raises(ValueError, match="the expert's command must be finite numbers"):
        e.step({"command": [0.0], "ask": 0})
    e.step([0.5])
    assert e.agent_selection == "robot"


def test_bad_expert_answer() -> None:
    e = hitl_continuous_v0.env(base=gym.make("Pendulum-v1"), expert=lambda env: 3)
    with pytest.raises(ValueError, match="the expert's answer must be finite numbers"):
        e.reset(seed=0)


class Unbounded(gym.Env[Any, Any]):
    observation_space = spaces.Box(-1.0, 1.0, (1,))
    action_space = spaces.Box(-np.inf, np.inf, (1,))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"base": Unbounded()}, "finite bounds"),
        ({"base": gym.make("FrozenLake-v1")}, "Box action space"),
        ({"call_steps": 0}, "call_steps must be None or a positive integer"),
        ({"call_steps": 2.5}, "call_steps"),
        ({"budget": -1}, "budget"),
        ({"illegal": "ignore"}, "illegal must be"),
    ],
)
def test_bad_arguments(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        hitl_continuous_v0.env(**{"base": gym.make("Pendulum-v1"), **kwargs})


def test_expert_step_needs_the_noise_outermost() -> None:
    from gymnasium.wrappers import RecordEpisodeStatistics

    with pytest.raises(ValueError, match="RecordEpisodeStatistics sits outside the ActuatorNoise"):
        hitl_v0.env(base=RecordEpisodeStatistics(noisy()))
