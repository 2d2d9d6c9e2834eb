"""The Monte Carlo ground truth of a continuous policy's variance
(:mod:`hula_service.evaluate.continuous_truth`) against a return distribution known in closed
form: whatever the commands, the variance of the return from step t of the noisy-reward env
is ``sigma(s)^2 sum_k gamma^(2k)``."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

from hula_envs.envspec import EnvSpec
from hula_service.evaluate.continuous_truth import (
    NoSettableState,
    get_state,
    sample_states,
    variance_truth,
)
from hula_service.learn.actor_critic import ContinuousConfig, train_continuous
from hula_service.policies.continuous import ContinuousPolicy
from tests.learn.noisy_reward_env import HORIZON, exact_moments

NOISY = EnvSpec(entry_point="tests.learn.noisy_reward_env:NoisyRewardEnv")


@pytest.fixture(scope="module")
def policy() -> ContinuousPolicy:
    """Any policy will do: the commands change the mean of the return, not its variance."""
    config = ContinuousConfig(
        env=NOISY,
        steps=300,
        hidden_actor=(16,),
        hidden_critic=(16,),
        learning_starts=200,
        call_steps=1,
    )
    return train_continuous(config, progress=False)


def test_the_monte_carlo_variance_is_the_exact_one(policy: ContinuousPolicy) -> None:
    truth = variance_truth(policy, states=24, rollouts=400, seed=3)
    assert truth["states"] == 24 and truth["rollouts"] == 400
    sampled = sample_states(policy, states=24, seed=3)  # the same states: the same seed
    exact = np.array(
        [exact_moments(float(o[0]), round(float(o[1]) * HORIZON), 0.99)[1] for o, _ in sampled]
    )
    mc = np.array(truth["mc_variance"])
    # 400 rollouts: the sample variance's relative standard error is sqrt(2 / 399), 7%
    assert np.all(np.abs(mc / exact - 1.0) < 0.3)
    # the states' variances span 25x: the two halves of the rollouts rank them alike
    assert truth["spearman_mc_halves"] > 0.8
    assert len(truth["learned_variance"]) == 24


def test_clear_errors(policy: ContinuousPolicy) -> None:
    with pytest.raises(ValueError, match="at least 3 states and 4 rollouts"):
        variance_truth(policy, states=5, rollouts=3)
    env = gymnasium.make("FrozenLake-v1")  # its state is a private index: not settable
    try:
        with pytest.raises(NoSettableState, match="cannot be set"):
            get_state(env)
    finally:
        env.close()
