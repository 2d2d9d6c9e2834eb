"""HULA for continuous actions (:mod:`hula_service.learn.actor_critic`): the M critic against
a return distribution known in closed form, the artifact round trip, and clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.stats import spearmanr

from hula_envs.envspec import EnvSpec
from hula_service.learn.actor_critic import ContinuousConfig, train_continuous
from hula_service.policies.artifact import load_policy
from hula_service.policies.continuous import ContinuousPolicy
from tests.learn.noisy_reward_env import HORIZON, exact_moments

NOISY = EnvSpec(entry_point="tests.learn.noisy_reward_env:NoisyRewardEnv")


@pytest.fixture(scope="module", params=["moment", "direct"])
def noisy_policy(request: pytest.FixtureRequest) -> ContinuousPolicy:
    config = ContinuousConfig(
        env=NOISY,
        variance=request.param,
        steps=8_000,
        hidden_actor=(64, 64),
        hidden_critic=(64, 64),
        learning_starts=500,
        call_steps=1,
    )
    return train_continuous(config, progress=False)


def test_the_m_critic_learns_the_known_variance(noisy_policy: ContinuousPolicy) -> None:
    """Rewards ``s - a^2 + sigma(s) eps`` over a 4-step episode that terminates: the variance
    of the return from step t is ``sigma(s)^2 sum_k gamma^(2k)`` whatever the (deterministic)
    commands, so the learned variance is checked against it on a grid of states and steps,
    learned as the second moment M (the paper's corrected update) or directly."""
    s_grid = np.linspace(-0.95, 0.95, 11)
    obs = np.array([[s, t / HORIZON] for s in s_grid for t in range(HORIZON)], np.float32)
    exact = np.array([exact_moments(s, t, 0.99) for s in s_grid for t in range(HORIZON)])
    learned = noisy_policy.variance(obs)
    assert learned.shape == (len(obs),)
    rho = spearmanr(learned, exact[:, 1]).statistic
    relative = np.abs(learned - exact[:, 1]) / exact[:, 1]
    assert rho >= 0.9, rho
    assert np.median(relative) <= 0.3, np.median(relative)
    # Q is of the same return: near the best command's mean (the actor is near 0).
    assert np.median(np.abs(noisy_policy.q_values(obs) - exact[:, 0])) <= 0.3


def test_the_policy_round_trips_through_its_artifact(
    noisy_policy: ContinuousPolicy, tmp_path: Path
) -> None:
    noisy_policy.save(tmp_path / "p")
    loaded = load_policy(tmp_path / "p")
    assert isinstance(loaded, ContinuousPolicy)
    obs = np.array([[0.3, 0.25], [-0.7, 0.0]], np.float32)
    np.testing.assert_allclose(loaded.act(obs), noisy_policy.act(obs))
    np.testing.assert_allclose(loaded.variance(obs), noisy_policy.variance(obs))
    assert loaded.act(obs[0]).shape == (1,)
    assert -1.0 <= float(loaded.act(obs[0])[0]) <= 1.0
    assert isinstance(loaded.variance(obs[0]), float)
    assert loaded.stats["gradient_updates"] > 0 and loaded.call_steps == 1
    assert loaded.direct == noisy_policy.direct
    assert loaded.action_spec()["shape"] == [1]


def test_the_unbounded_and_discrete_action_spaces_are_refused() -> None:
    with pytest.raises(ValueError, match="Box action space"):
        train_continuous(ContinuousConfig(env=EnvSpec(id="CartPole-v1"), steps=10), progress=False)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("steps", 0, "steps must be a positive integer"),
        ("gamma", 1.0, "gamma must be in"),
        ("algo", "dqn", "algo must be 'hula' or 'penalty'"),
        ("call_cost", 2.0, "apply to algo 'penalty'"),
        ("call_cost", "1", "call_cost must be a number"),
        ("call_exploration", 0.5, "apply to algo 'penalty'"),
        ("hidden_actor", (), "hidden_actor must list"),
        ("return_scale", -1.0, "return_scale"),
        ("variance", "both", "variance must be one of"),
        ("threads", 0, "threads must be a positive integer or None"),
        ("threads", True, "threads must be a positive integer or None"),
    ],
)
def test_bad_settings_are_clear_errors(field: str, value: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ContinuousConfig(env=NOISY, **{field: value})  # type: ignore[arg-type]
