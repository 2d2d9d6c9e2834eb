"""DQN HULA on Gymnasium environments that are not grid worlds (tiny runs: seconds)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hula_envs.envspec import EnvSpec
from hula_service.learn.dqn import DQNConfig, train, train_env
from hula_service.policies.artifact import load_policy
from hula_service.policies.envpolicy import EnvDQNPolicy
from tests.support.env_policies import lavagap

pytestmark = pytest.mark.slow  # trainings of a few seconds

TINY = {
    "episodes": 6,
    "num_envs": 2,
    "learning_starts": 32,
    "batch_size": 16,
    "hidden": (16,),
    "target_sync": 10,
}
LAKE = EnvSpec(
    entry_point="gymnasium.envs.toy_text.frozen_lake:FrozenLakeEnv",
    kwargs={"is_slippery": False},
    max_episode_steps=12,
    slip=0.1,
)


def _weights(policy: EnvDQNPolicy) -> dict[str, np.ndarray]:
    return policy.tensors()


def test_discrete_observations_train_and_reproduce(tmp_path: Path) -> None:
    a = train_env(DQNConfig(env=LAKE, seed=3, **TINY), progress=False)
    b = train_env(DQNConfig(env=LAKE, seed=3, **TINY), progress=False)
    c = train_env(DQNConfig(env=LAKE, seed=4, **TINY), progress=False)
    assert a.stats["env_steps"] == b.stats["env_steps"] and a.stats["episodes"] >= 6
    assert all(np.array_equal(v, _weights(b)[k]) for k, v in _weights(a).items())
    assert any(not np.array_equal(v, _weights(c)[k]) for k, v in _weights(a).items())
    assert a.space.type == "Discrete" and a.space.flat_size == 16
    assert a.action_names == [
        "left",
        "down",
        "right",
        "up",
    ]  # FrozenLake's, as Gymnasium names them
    loaded = load_policy(a.save(tmp_path / "lake"))
    assert isinstance(loaded, EnvDQNPolicy)
    assert np.array_equal(loaded.q_values(list(range(16))), a.q_values(list(range(16))))
    assert loaded.settings["env"] == LAKE.to_json()
    # A world's settings never leak into an environment's (its episode limit is the spec's).
    world_only = {"world", "window", "slip", "max_episode_steps", "lam"}
    assert not world_only & set(loaded.settings), world_only & set(loaded.settings)


def test_minigrid_image_observations_with_subset_and_slip() -> None:
    pytest.importorskip("minigrid")
    spec = lavagap(max_episode_steps=8)
    policy = train_env(DQNConfig(env=spec, **{**TINY, "episodes": 3}), progress=False)
    assert policy.action_names == ["left", "right", "forward"]
    assert policy.space.shape == (7, 7, 3) and policy.architecture["obs_size"] == 147
    env = policy.make_env()
    obs, _ = env.reset(seed=0)
    assert policy.act(obs) in (0, 1, 2) and policy.variance(obs) >= 0
    env.close()


def test_env_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="expert applies to the penalty baseline on an env"):
        DQNConfig(env=LAKE, expert="m:f")
    with pytest.raises(ValueError, match=r"EnvSpec\.slip"):
        DQNConfig(env=LAKE, slip=0.1)
    with pytest.raises(ValueError, match="train_env"):
        train(DQNConfig(env=LAKE))
    with pytest.raises(ValueError, match="train\\(config\\)"):
        train_env(DQNConfig())
    box_actions = EnvSpec(id="MountainCarContinuous-v0")
    with pytest.raises(ValueError, match="Discrete action space"):
        train_env(DQNConfig(env=box_actions, **TINY), progress=False)


def test_penalty_baseline_calls_minigrids_planner() -> None:
    pytest.importorskip("minigrid")
    spec = lavagap(max_episode_steps=8)
    config = DQNConfig(env=spec, algo="penalty", call_cost=0.05, **{**TINY, "episodes": 4})
    policy = train_env(config, progress=False)
    assert policy.action_names == ["left", "right", "forward", "call"]
    assert policy.call_action == 3 and policy.n_moves == 3
    assert policy.stats["expert_calls"] > 0
    again = train_env(config, progress=False)
    assert again.stats["expert_calls"] == policy.stats["expert_calls"]


def test_defaults_differ_for_a_world_and_an_environment() -> None:
    from hula_service.learn.dqn import ENV_DEFAULTS, WORLD_DEFAULTS

    world, env = DQNConfig(), DQNConfig(env=LAKE)
    for name, value in WORLD_DEFAULTS.items():
        assert getattr(world, name) == value
    for name, value in ENV_DEFAULTS.items():
        assert getattr(env, name) == value
    assert (world.gamma, env.gamma) == (0.9, 0.99)
    # a value given is kept, for either
    assert DQNConfig(env=LAKE, gamma=0.9, episodes=5).episodes == 5
    assert DQNConfig(gamma=0.95).gamma == 0.95
    with pytest.raises(ValueError, match=r"lr_final must be in \(0, 1\]"):
        DQNConfig(lr_final=0.0)
    with pytest.raises(ValueError, match="buffer_size must be a positive integer"):
        DQNConfig(env=LAKE, buffer_size=0)


def test_the_step_size_falls_to_lr_final() -> None:
    tiny = {**TINY, "episodes": 12, "learning_starts": 8}
    flat = train_env(DQNConfig(env=LAKE, seed=1, lr_final=1.0, **tiny), progress=False)
    falling = train_env(DQNConfig(env=LAKE, seed=1, lr_final=0.1, **tiny), progress=False)
    assert flat.stats["gradient_updates"] > 0 and falling.stats["gradient_updates"] > 0
    a, b = _weights(flat), _weights(falling)
    assert any(not np.array_equal(v, b[k]) for k, v in a.items())  # smaller steps, other weights
    assert falling.settings["lr_final"] == 0.1


def test_the_weights_are_averaged_over_the_last_episodes() -> None:
    tiny = {**TINY, "episodes": 12, "learning_starts": 8}
    last = train_env(DQNConfig(env=LAKE, seed=2, average=0.0, **tiny), progress=False)
    mean = train_env(DQNConfig(env=LAKE, seed=2, average=0.5, **tiny), progress=False)
    assert "weights_averaged" not in last.stats
    assert mean.stats["weights_averaged"] > 1 and mean.settings["average"] == 0.5
    # averaging reads the weights without changing the training: same updates, other weights
    assert mean.stats["gradient_updates"] == last.stats["gradient_updates"]
    assert mean.stats["final_loss_q"] == last.stats["final_loss_q"]
    a, b = _weights(last), _weights(mean)
    assert any(not np.array_equal(v, b[k]) for k, v in a.items())
    with pytest.raises(ValueError, match=r"average must be in \[0, 1\)"):
        DQNConfig(env=LAKE, average=1.0)


def test_one_trunk_or_two_networks_train_save_and_load(tmp_path: Path) -> None:
    two = train_env(DQNConfig(env=LAKE, seed=0, **TINY), progress=False)
    assert two.architecture["shared_trunk"] is False and two.settings["shared_trunk"] is False
    one = train_env(DQNConfig(env=LAKE, seed=0, shared_trunk=True, **TINY), progress=False)
    one.save(tmp_path / "one")
    loaded = load_policy(tmp_path / "one")
    assert isinstance(loaded, EnvDQNPolicy) and loaded.architecture["shared_trunk"] is True
    assert np.allclose(loaded.q_values(list(range(16))), one.q_values(list(range(16))))
    assert DQNConfig().one_trunk is False  # a world keeps its two networks
    with pytest.raises(ValueError, match="shared_trunk must be True or False"):
        DQNConfig(env=LAKE, shared_trunk=1)  # type: ignore[arg-type]


def test_a_budget_in_steps_or_in_episodes() -> None:
    from hula_service.learn.dqn import ENV_STEPS

    assert DQNConfig(env=LAKE).steps == ENV_STEPS and DQNConfig(env=LAKE).episodes is None
    assert DQNConfig(env=LAKE, episodes=7).steps is None
    with pytest.raises(ValueError, match="give steps or episodes, not both"):
        DQNConfig(env=LAKE, steps=10, episodes=10)
    with pytest.raises(ValueError, match="steps must be a positive integer"):
        DQNConfig(env=LAKE, steps=0)
    for field in ("steps", "n_step", "double_q", "normalize"):
        with pytest.raises(ValueError, match=f"{field} applies to an env"):
            DQNConfig(**{field: 3 if field in ("steps", "n_step") else True})
    with pytest.raises(ValueError, match="n_step must be a positive integer"):
        DQNConfig(env=LAKE, n_step=0)
    with pytest.raises(ValueError, match="double_q must be True or False"):
        DQNConfig(env=LAKE, double_q=1)  # type: ignore[arg-type]
    tiny = {k: v for k, v in TINY.items() if k != "episodes"}
    policy = train_env(DQNConfig(env=LAKE, steps=100, **tiny), progress=False)
    assert 100 <= policy.stats["env_steps"] < 100 + TINY["num_envs"]


def test_exploration_falls_linearly_from_one_for_an_env() -> None:
    config = DQNConfig(env=LAKE)
    assert config.epsilon_at(0.0) == 1.0
    assert config.epsilon_at(0.15) == pytest.approx(0.525)
    assert config.epsilon_at(0.3) == pytest.approx(0.05) == config.epsilon_at(0.9)


def test_the_variance_of_a_known_return_distribution_is_learned() -> None:
    """The chain's rewards are independent coin flips: the variance of the return from each
    step is known exactly (tests/evaluate/toy_env.py); 3-step targets learn it."""
    from tests.evaluate.toy_env import true_variance

    spec = EnvSpec(entry_point="tests.evaluate.toy_env:ChainEnv")
    config = DQNConfig(
        env=spec, steps=8_000, gamma=0.9, hidden=(32,), learning_starts=200, updates_per_step=4
    )
    policy = train_env(config, progress=False)
    learned, exact = policy.variance(list(range(6))), true_variance(0.9)
    assert np.abs(learned - exact).max() < 0.1, (learned, exact)
    assert policy.stats["unlearned"] == [] or "random" in policy.stats["unlearned"][0]


def test_observations_are_scaled_inside_the_saved_weights() -> None:
    """CartPole's observations are scaled in training; the saved policy reads raw ones and
    answers what the network answered on the scaled ones (the scaling is in its weights)."""
    tiny = {k: v for k, v in TINY.items() if k != "episodes"}
    spec = EnvSpec(id="CartPole-v1")
    raw = train_env(DQNConfig(env=spec, steps=400, normalize=False, **tiny), progress=False)
    scaled = train_env(DQNConfig(env=spec, steps=400, **tiny), progress=False)
    obs = np.array([[0.1, -1.0, 0.05, 2.0], [-2.0, 0.5, -0.2, -1.5]])
    assert np.isfinite(scaled.q_values(obs)).all()
    assert not np.allclose(raw.q_values(obs), scaled.q_values(obs))
    assert raw.settings["normalize"] is False and scaled.settings["normalize"] is True


def test_a_run_that_never_learned_says_why() -> None:
    policy = train_env(DQNConfig(env=LAKE, **TINY), progress=False)
    reasons = policy.stats["unlearned"]
    assert any("gradient updates" in r for r in reasons)
    curve = policy.stats["curve"]
    assert curve["env_steps"] and len(curve["env_steps"]) == len(curve["mean_return"])
    assert policy.stats["random_return"] is not None
