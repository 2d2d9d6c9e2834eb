"""Tabular HULA meets the issue's bar against the exact variance, and the penalty baseline."""

from __future__ import annotations

import numpy as np
import pytest

from hula_service.evaluate import exact
from hula_service.evaluate.analysis import agreement
from hula_service.evaluate.deployment import hula_rule, penalty_rule
from hula_service.learn.tabular import TabularConfig, train


@pytest.mark.parametrize("world", ["trap", "shortcut"])
@pytest.mark.slow
def test_default_settings_agree_with_exact_variance(world) -> None:
    results = [
        agreement(train(TabularConfig(world=world, seed=s), progress=False)) for s in range(5)
    ]
    top5 = np.median([r["top5"]["overlap"] for r in results])
    top10 = np.median([r["top10"]["overlap"] for r in results])
    rho = np.median([r["spearman"] for r in results])
    assert top5 >= 0.8 and top10 >= 0.9 and rho >= 0.95, results


@pytest.mark.slow
def test_seeded_runs_reproduce_bit_for_bit() -> None:
    cfg = TabularConfig(world="shortcut", episodes=3_000, num_envs=32, seed=11)
    a, b = train(cfg, progress=False), train(cfg, progress=False)
    assert a.m is not None and b.m is not None
    assert a.q.tobytes() == b.q.tobytes() and a.m.tobytes() == b.m.tobytes()
    c = train(TabularConfig(world="shortcut", episodes=3_000, num_envs=32, seed=12), progress=False)
    assert a.q.tobytes() != c.q.tobytes()


def test_direct_variance_option_learns_a_similar_map() -> None:
    p = train(TabularConfig(world="trap", variance="direct"), progress=False)
    assert p.variance_kind == "direct"
    a = agreement(p)
    assert a["spearman"] > 0.9 and a["top10"]["overlap"] >= 0.7, a


def test_constant_step_size_option_trains() -> None:
    p = train(
        TabularConfig(world="trap", step_size=0.1, episodes=20_000, num_envs=64), progress=False
    )
    assert np.isfinite(p.q).all() and agreement(p)["spearman"] > 0.5


def _exact(world, rule, budget=None):
    return exact.deployment(
        world, exact.move_probs(world, rule.moves), rule.ask, budget=budget, horizon=200
    )


@pytest.mark.parametrize("world", ["trap", "shortcut"])
def test_hula_with_expert_beats_hula_alone(world) -> None:
    p = train(TabularConfig(world=world), progress=False)
    alone = _exact(p.world, hula_rule(p))
    helped = _exact(p.world, hula_rule(p, top_states=20), budget=5)
    assert alone.mean_calls == 0 and helped.mean_calls > 0
    assert helped.mean_return > alone.mean_return + 5


@pytest.mark.slow
def test_hula_within_ten_percent_of_penalty_at_equal_calls(trap_policy) -> None:
    world = trap_policy.world
    curve = [_exact(world, hula_rule(trap_policy, top_states=n)) for n in range(0, 81)]
    for cost in (5.0, 10.0):
        pen = train(
            TabularConfig(
                world="trap", algo="penalty", call_cost=cost, eps_start=0.6, eps_end=0.07
            ),
            progress=False,
        )
        ref = _exact(world, penalty_rule(pen))
        assert pen.stats["expert_calls"] > 0
        near = min(curve, key=lambda r: abs(r.mean_calls - ref.mean_calls))
        assert abs(near.mean_calls - ref.mean_calls) <= 0.5
        assert near.mean_return >= 0.9 * ref.mean_return, (cost, near, ref)


def test_config_validation() -> None:
    for bad in (
        {"gamma": 1.0},
        {"episodes": 0},
        {"num_envs": -1},
        {"algo": "sarsa"},
        {"variance": "other"},
        {"step_size": 0.0},
        {"eps_start": 0.1, "eps_end": 0.2},
        {"seed": -1},
    ):
        with pytest.raises(ValueError):
            TabularConfig(**bad)
    with pytest.raises(ValueError, match="partially observable"):
        train(TabularConfig(world="partial", episodes=10), progress=False)


def test_epsilon_schedule_is_the_authors_exponential() -> None:
    cfg = TabularConfig(eps_start=0.4, eps_end=0.01, episodes=1000, eps_decay_episodes=500)
    assert cfg.epsilon(0) == pytest.approx(0.4)
    assert cfg.epsilon(500) == pytest.approx(0.01)
    assert cfg.epsilon(1000) == pytest.approx(0.01**2 / 0.4)  # no floor
