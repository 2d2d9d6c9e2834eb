"""DQN HULA on a tiny aliased map: targets, ground truth, agreement, artifacts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from hula_service.evaluate import partial_truth
from hula_service.evaluate.agreement import top_n_agreement
from hula_service.learn.dqn import DQNConfig, lambda_targets, train
from hula_service.policies.artifact import load_policy
from hula_service.policies.policy import POLICY_FILE, PolicyError

# Corridors of rows 1 and 3 look alike through a 3x3 window; only row 3 leads to the goal.
TINY = "#######\n......#\n.######\n......G\n#######\n"
TINY_CONFIG = {
    "world": TINY,
    "window": 3,
    "slip": 0.0,
    "episodes": 300,
    "hidden": (32, 32),
    "learning_starts": 200,
}


@pytest.fixture(scope="module")
def tiny_policy():
    return train(DQNConfig(seed=0, **TINY_CONFIG), progress=False)


def test_lambda_targets_span_one_step_to_monte_carlo() -> None:
    r = torch.tensor([-0.02, -0.02, 1.98])
    qn = torch.tensor([0.5, 0.7, 0.9])
    mn = torch.tensor([0.3, 0.6, 0.8])
    g = 0.9
    q1, m1 = lambda_targets(r, qn, mn, True, g, 1.0)
    returns = torch.tensor([-0.02 + g * (-0.02) + g * g * 1.98, -0.02 + g * 1.98, 1.98])
    torch.testing.assert_close(q1, returns)
    torch.testing.assert_close(m1, returns**2)
    q0, m0 = lambda_targets(r, qn, mn, True, g, 0.0)
    torch.testing.assert_close(q0[:2], r[:2] + g * qn[:2])
    torch.testing.assert_close(m0[:2], r[:2] ** 2 + 2 * g * r[:2] * qn[:2] + g * g * mn[:2])
    torch.testing.assert_close(q0[2], r[2])  # no bootstrap past a terminal step
    qt, _ = lambda_targets(r, qn, mn, False, g, 1.0)
    assert float(qt[2]) == pytest.approx(1.98 + g * 0.9)


def test_ground_truth_exact_matches_monte_carlo(tiny_policy) -> None:
    w = tiny_policy.world
    _, move, _ = tiny_policy.per_state()
    exact = partial_truth.pooled_variance(w, move, horizon=25, gamma=0.9)
    mc = partial_truth.pooled_variance_mc(w, move, horizon=25, gamma=0.9, episodes=20_000, seed=0)
    seen = exact.weight > 0
    np.testing.assert_allclose(mc.mean[seen], exact.mean[seen], rtol=0.05, atol=1.0)
    np.testing.assert_allclose(mc.variance[seen], exact.variance[seen], rtol=0.1, atol=5.0)
    # Every true cell of a deterministic world is certain: variance comes from pooling alone.
    assert exact.cell_variance().max() > 100


def test_tiny_aliased_map_agreement(tiny_policy) -> None:
    w = tiny_policy.world
    _, move, var = tiny_policy.per_state()
    truth = partial_truth.pooled_variance(w, move, horizon=25, gamma=0.9).cell_variance()
    free = w.free_states
    assert top_n_agreement(var, truth, free, 5).overlap >= 0.8
    assert top_n_agreement(var, truth, free, 10).overlap >= 0.7


def test_loss_falls(tiny_policy) -> None:
    s = tiny_policy.stats
    assert s["gradient_updates"] > 200 and s["loss_last_100"] < s["loss_first_100"]


def test_variance_is_not_dominated_by_q_error(tiny_policy) -> None:
    w = tiny_policy.world
    greedy, move, var = tiny_policy.per_state()
    truth = partial_truth.pooled_variance(w, move, horizon=25, gamma=0.9)
    q = tiny_policy.q_values(w.observation_table)[np.arange(w.n_states), greedy]
    top = w.free_states[np.argsort(-var[w.free_states])[:5]]
    q_true = truth.mean[truth.obs_id[top]]
    # Var = M - Q^2: an error in Q moves it by |Q^2 - Q_true^2|, small next to the variance.
    assert (np.abs(q[top] ** 2 - q_true**2) < 0.25 * var[top]).all()


def test_artifact_round_trip(tiny_policy, tmp_path: Path) -> None:
    out = tiny_policy.save(tmp_path / "dqn")
    meta = json.loads((out / POLICY_FILE).read_text())
    assert meta["kind"] == "dqn" and meta["network"]["hidden"] == [32, 32]
    loaded = load_policy(out)
    obs = tiny_policy.world.observation_table
    np.testing.assert_array_equal(loaded.q_values(obs), tiny_policy.q_values(obs))
    np.testing.assert_array_equal(loaded.variance(obs), tiny_policy.variance(obs))
    one = obs[8]
    assert loaded.act(one) == tiny_policy.act(one)
    assert isinstance(loaded.variance(one), float)
    with pytest.raises(ValueError, match="cell codes"):
        loaded.act(np.full((3, 3), 7.0))
    with pytest.raises(ValueError, match="shape"):
        loaded.act(np.zeros((5, 5)))
    meta["network"]["hidden"] = [16]
    (out / POLICY_FILE).write_text(json.dumps(meta))
    with pytest.raises(PolicyError, match="do not match the architecture"):
        load_policy(out)


def test_penalty_baseline_counts_training_calls(tmp_path: Path) -> None:
    p = train(
        DQNConfig(algo="penalty", call_cost=0.5, seed=1, **{**TINY_CONFIG, "episodes": 60}),
        progress=False,
    )
    assert p.n_actions == 5 and p.stats["expert_calls"] > 0
    meta = json.loads((p.save(tmp_path / "pen") / POLICY_FILE).read_text())
    assert meta["training"]["expert_calls"] == p.stats["expert_calls"]


def test_seeded_training_reproduces() -> None:
    cfg = DQNConfig(seed=4, **{**TINY_CONFIG, "episodes": 40})
    a, b = train(cfg, progress=False), train(cfg, progress=False)
    obs = a.world.observation_table
    np.testing.assert_array_equal(a.q_values(obs), b.q_values(obs))


def test_config_validation() -> None:
    for bad in ({"lam": 1.5}, {"episodes": 0}, {"hidden": ()}, {"lr": 0.0}, {"algo": "x"}):
        with pytest.raises(ValueError):
            DQNConfig(**bad)
