"""The penalty baseline for continuous actions: the call wrapper (a call holds control for
``call_steps`` steps, one semi-Markov step), the env steps it reports through a vector env,
and a penalty agent that learns to call exactly where the expert is worth its cost."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from hula_envs.envspec import EnvSpec
from hula_service.evaluate.continuous import ContinuousEvaluator
from hula_service.learn.actor_critic import ContinuousConfig, train_continuous
from hula_service.learn.continuous_call import ContinuousExpertCall
from hula_service.learn.nstep import env_steps_of
from hula_service.policies.artifact import load_policy
from hula_service.policies.continuous import ContinuousPolicy
from tests.learn.hidden_target_env import HORIZON

HIDDEN = EnvSpec(entry_point="tests.learn.hidden_target_env:HiddenTargetEnv")
EXPERT = "tests.learn.hidden_target_env:expert"


class Counter(gymnasium.Env[np.ndarray, np.ndarray]):
    """Reward = the command; ends after ``length`` steps."""

    def __init__(self, length: int = 5) -> None:
        self.observation_space = spaces.Box(0.0, 100.0, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.length, self.t = length, 0

    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, action: Any) -> Any:
        self.t += 1
        obs = np.array([self.t], np.float32)
        return obs, float(np.asarray(action).ravel()[0]), self.t >= self.length, False, {}


def calling(length: int = 5, call_steps: int = 3) -> ContinuousExpertCall:
    expert = lambda env: np.array([0.5], np.float32)  # noqa: E731
    return ContinuousExpertCall(
        Counter(length), expert, call_cost=0.25, call_steps=call_steps, gamma=0.5
    )


def test_a_call_is_call_steps_steps_of_the_expert_at_its_cost() -> None:
    env = calling()
    env.reset(seed=0)
    obs, reward, terminated, _, info = env.step(np.array([1.0, -1.0], np.float32))
    assert (obs[0], reward, info["env_steps"], env.calls) == (1.0, 1.0, 1, 0)
    assert info["env_reward"] == 1.0
    obs, reward, terminated, _, info = env.step(np.array([-1.0, 1.0], np.float32))
    # the expert's 0.5 three times, discounted by 0.5 a step, less the cost
    assert obs[0] == 4.0 and info["env_steps"] == 3 and info["expert_called"]
    assert reward == pytest.approx(0.5 * (1 + 0.5 + 0.25) - 0.25)
    assert info["env_reward"] == pytest.approx(1.5)  # what the env paid: no discount, no cost
    assert env.calls == 1 and not terminated
    # the episode ends one step into the next call: the call is cut short
    obs, reward, terminated, _, info = env.step(np.array([0.0, 0.5], np.float32))
    assert terminated and info["env_steps"] == 1 and reward == pytest.approx(0.25)


def test_the_call_wrapper_refuses_what_it_cannot_run() -> None:
    with pytest.raises(ValueError, match="Box action space"):
        ContinuousExpertCall(
            gymnasium.make("CartPole-v1"), lambda e: 0, call_cost=1, call_steps=1, gamma=0.9
        )
    with pytest.raises(ValueError, match="call_steps"):
        calling(call_steps=0)
    env = calling()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="expected 2 numbers"):
        env.step(np.array([1.0], np.float32))


def test_the_penalty_settings_are_checked() -> None:
    with pytest.raises(ValueError, match=r"call_exploration must be in \[0, 1\]"):
        ContinuousConfig(env=HIDDEN, algo="penalty", call_exploration=1.5)
    with pytest.raises(ValueError, match="call_cost must be a finite number"):
        ContinuousConfig(env=HIDDEN, algo="penalty", call_cost=float("inf"))


def test_the_env_steps_of_a_vector_step_come_from_ended_copies_too() -> None:
    vec = SyncVectorEnv(
        [lambda: calling(length=4), lambda: calling(length=9)],
        autoreset_mode=AutoresetMode.SAME_STEP,
    )
    vec.reset(seed=0)
    ask = np.array([[0.0, 1.0], [0.0, 1.0]], np.float32)
    for expected, ends in (([3, 3], [False, False]), ([1, 3], [True, False])):
        _, _, terminated, truncated, infos = vec.step(ask)
        ended = terminated | truncated
        assert ended.tolist() == ends
        assert env_steps_of(infos, ended).tolist() == expected
    assert env_steps_of({}, np.zeros(2, bool)).tolist() == [1.0, 1.0]
    vec.close()


@pytest.fixture(scope="module", params=[0.3, 3.0])
def agent(request: pytest.FixtureRequest) -> ContinuousPolicy:
    config = ContinuousConfig(
        env=HIDDEN,
        algo="penalty",
        call_cost=request.param,
        expert=EXPERT,
        steps=4_000,
        hidden_actor=(64, 64),
        hidden_critic=(64, 64),
        learning_starts=500,
        call_steps=1,
    )
    return train_continuous(config, progress=False)


def test_the_penalty_agent_calls_where_the_expert_is_worth_its_cost(
    agent: ContinuousPolicy,
) -> None:
    """Above s = 0 the robot alone earns -1 a step and the expert 0; at or below it, both 0.
    At a cost of 0.3 a call is worth 0.7 above 0 and -0.3 below: the agent calls above, not
    below. At 3 it never calls."""
    s = np.linspace(-0.95, 0.95, 20)
    obs = np.array([[x, t / HORIZON] for x in s for t in range(HORIZON)], np.float32)
    calls = agent.calls(obs)
    above, below = calls[obs[:, 0] > 0.05], calls[obs[:, 0] < -0.05]
    if agent.settings["call_cost"] < 1:
        assert above.mean() >= 0.9 and below.mean() <= 0.1, (above.mean(), below.mean())
    else:
        assert not calls.any()
    assert agent.algo == "penalty" and agent.stats["expert_calls"] > 0


def test_a_penalty_agent_round_trips_and_deploys_by_its_own_calls(
    agent: ContinuousPolicy, tmp_path: Path
) -> None:
    agent.save(tmp_path / "p")
    loaded = load_policy(tmp_path / "p")
    assert isinstance(loaded, ContinuousPolicy) and loaded.algo == "penalty"
    obs = np.array([[0.5, 0.0], [-0.5, 0.25]], np.float32)
    np.testing.assert_array_equal(loaded.calls(obs), agent.calls(obs))
    np.testing.assert_allclose(loaded.act(obs), agent.act(obs))
    assert loaded.act(obs[0]).shape == (1,)
    from tests.learn.hidden_target_env import expert

    ev = ContinuousEvaluator(loaded, expert=expert, parallel=2)
    try:
        run = ev.run("penalty", 0.0, episodes=40, seed=0)
        with pytest.raises(ValueError, match="by its own calls"):
            ev.run("hula", 0.0, episodes=2, seed=0)
        with pytest.raises(ValueError, match="no cut"):
            ev.matched("penalty", 1.0, episodes=2, seed=0)
    finally:
        ev.close()
    if loaded.settings["call_cost"] < 1:  # it calls about half its steps, and earns near 0
        assert 1.0 <= run.calls.mean() <= 3.0 and run.mean_return().mean > -1.0
    else:  # it never calls: -1 a step above 0, half of the steps
        assert run.calls.sum() == 0 and run.mean_return().mean < -1.0
