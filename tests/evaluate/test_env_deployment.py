"""Monte Carlo deployment of environment policies: seeding, budgets, rules, agreement, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from gymnasium import spaces

from hula_envs.envspec import EnvSpec
from hula_service.evaluate.env_deployment import (
    AskRule,
    EnvEvaluator,
    Trace,
    pool_by_observation,
    pool_runs,
    variance_agreement,
)
from hula_service.policies.envpolicy import EnvDQNPolicy
from hula_service.policies.spaces import ObservationSpace
from tests.evaluate.toy_env import PROBS, true_variance
from tests.support.env_policies import env_policy, lavagap

TOY = EnvSpec(entry_point="tests.evaluate.toy_env:ChainEnv")
LENGTH = len(PROBS)


def toy_policy(*, algo: str = "hula", seed: int = 2) -> EnvDQNPolicy:
    """Random weights; seed 2 gives six distinct variances (seed 0 clips them all to 0)."""
    space = ObservationSpace.from_gym(spaces.Discrete(LENGTH)).to_json()
    return env_policy(space, actions=["a", "b"], spec=TOY, algo=algo, seed=seed)


def first_action(env: object) -> int:
    return 0


@pytest.fixture(scope="module")
def toy() -> EnvEvaluator:
    return EnvEvaluator(toy_policy(), expert=first_action, parallel=4)


def test_rules_are_validated() -> None:
    with pytest.raises(ValueError, match="rule kind"):
        AskRule("sometimes")
    with pytest.raises(ValueError, match="probability"):
        AskRule("random", 1.5)
    with pytest.raises(ValueError, match="needs a number"):
        AskRule("hula", float("nan"))
    with pytest.raises(ValueError, match="takes no value"):
        AskRule("never", 1.0)
    assert AskRule("hula", float("-inf")).as_dict()["threshold"] is None


def test_run_arguments_are_validated(toy: EnvEvaluator) -> None:
    with pytest.raises(ValueError, match="episodes"):
        toy.run(AskRule("never"), episodes=0)
    with pytest.raises(ValueError, match="budget"):
        toy.run(AskRule("never"), episodes=1, budget=-1)
    with pytest.raises(ValueError, match="penalty policy"):
        toy.run(AskRule("penalty"), episodes=1)
    with pytest.raises(ValueError, match="min_visits"):
        variance_agreement(Trace(), min_visits=1)


def test_seeded_runs_repeat_whatever_the_parallelism(toy: EnvEvaluator) -> None:
    rule = AskRule("random", 0.3)
    a = toy.run(rule, episodes=50, seed=7, budget=2)
    b = toy.run(rule, episodes=50, seed=7, budget=2)
    c = EnvEvaluator(toy_policy(), expert=first_action, parallel=1).run(
        rule, episodes=50, seed=7, budget=2
    )
    for other in (b, c):
        np.testing.assert_array_equal(a.returns, other.returns)
        np.testing.assert_array_equal(a.calls, other.calls)
    d = toy.run(rule, episodes=50, seed=8, budget=2)
    assert not np.array_equal(a.returns, d.returns)


def test_budget_zero_makes_no_calls(toy: EnvEvaluator) -> None:
    run = toy.run(AskRule("hula", float("-inf")), episodes=20, budget=0)
    assert run.calls.sum() == 0
    assert run.mean_calls().as_dict() == {"mean": 0.0, "low": 0.0, "high": 0.0}


@pytest.mark.parametrize("budget", [1, 4, LENGTH, 10])
def test_always_asking_spends_the_budget_or_the_episode(toy: EnvEvaluator, budget: int) -> None:
    run = toy.run(AskRule("hula", float("-inf")), episodes=20, budget=budget)
    np.testing.assert_array_equal(run.calls, np.minimum(budget, run.steps))
    assert (run.steps == LENGTH).all()


def test_random_asking_calls_at_its_rate(toy: EnvEvaluator) -> None:
    p = 0.3
    run = toy.run(AskRule("random", p), episodes=2000, seed=1)
    calls = run.mean_calls()
    assert calls.low <= p * LENGTH <= calls.high
    assert abs(calls.mean - p * LENGTH) < 0.1


def test_intervals_contain_the_mean(toy: EnvEvaluator) -> None:
    run = toy.run(AskRule("random", 0.5), episodes=100, budget=3)
    for e in (run.mean_return(), run.mean_calls(), run.success_rate()):
        assert e.low <= e.mean <= e.high
    d = run.as_dict()
    assert d["episodes"] == 100 and d["budget"] == 3 and d["p"] == 0.5
    # the toy chain never terminates with a positive last reward unless the last draw is 1
    assert 0.0 < d["success_rate"]["mean"] < 1.0


@pytest.mark.slow
def test_pooled_variance_matches_the_known_variance(toy: EnvEvaluator) -> None:
    run = toy.run(AskRule("never"), episodes=3000, seed=2, record=True)
    assert run.trace is not None and len(run.trace.keys) == 3000 * LENGTH
    pooled = pool_by_observation(run.trace)
    assert list(pooled.visits) == [3000] * LENGTH  # observation t at step t
    truth = true_variance(toy.gamma)
    np.testing.assert_allclose(pooled.mc_variance, truth, atol=0.03)
    agree = variance_agreement(run.trace, min_visits=30, ns=(3, 5), learned=truth)
    assert agree["observations_used"] == LENGTH and agree["visits_used"] == 3000 * LENGTH
    assert agree["top3"]["overlap"] == 1.0 and agree["top3"]["overlap_tie_aware"] == 1.0
    assert agree["spearman"] == pytest.approx(1.0)
    few = variance_agreement(run.trace, min_visits=5000)
    assert few["observations_used"] == 0 and "top5" not in few and few["spearman"] is None


def test_penalty_policies_count_their_own_calls() -> None:
    evaluator = EnvEvaluator(toy_policy(algo="penalty", seed=3), expert=first_action)
    run = evaluator.run(AskRule("penalty"), episodes=20, budget=2)
    assert (run.calls <= 2).all()
    asks = evaluator.policy.decide(np.arange(LENGTH)).greedy == evaluator.policy.call_action
    if asks.any():
        assert run.calls.sum() > 0


def test_an_expert_without_a_move_makes_no_call() -> None:
    evaluator = EnvEvaluator(toy_policy(), expert=lambda env: -1)
    run = evaluator.run(AskRule("hula", float("-inf")), episodes=5)
    assert run.calls.sum() == 0 and (run.steps == LENGTH).all()


def test_a_penalty_curve_has_its_point_and_matched_random_asking() -> None:
    evaluator = EnvEvaluator(toy_policy(algo="penalty", seed=3), expert=first_action)
    result = evaluator.curve(episodes=50, budget=3, ns=(3,))
    assert set(result["curves"]) == {"penalty", "random"}
    assert len(result["curves"]["penalty"]) == len(result["curves"]["random"]) == 1


def test_cli_show_names_what_it_draws(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hula_service.cli import main

    artifact = toy_policy().save(tmp_path / "toy")
    assert main(["show", str(artifact), "--out", str(tmp_path / "x.png")]) == 2
    assert "hula evaluate DIR --plot PNG" in capsys.readouterr().err
    out = tmp_path / "toy.json"
    argv = [
        "evaluate",
        str(artifact),
        "--episodes",
        "10",
        "--expert",
        "tests.evaluate.toy_env:first",
    ]
    assert main([*argv, "--threshold", "0.1", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["curves"]["hula"][0]["threshold"] == 0.1
    capsys.readouterr()
    assert main([*argv, "--at-calls", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert [row["target_calls"] for row in result["at_calls"]] == [2.0]
    with pytest.raises(SystemExit):
        main([*argv, "--at-calls=-1"])
    assert "expected numbers >= 0" in capsys.readouterr().err


@pytest.mark.slow
def test_curve_matches_random_asking_to_hula(toy: EnvEvaluator) -> None:
    result = toy.curve(episodes=300, budget=4, fractions=(0.2, 0.5), min_visits=30, ns=(3,))
    assert set(result["curves"]) == {"hula", "random", "qgap"}
    for hula, rand in zip(result["curves"]["hula"], result["curves"]["random"], strict=True):
        assert rand["target_calls"] == pytest.approx(hula["mean_calls"]["mean"])
        assert abs(rand["mean_calls"]["mean"] - hula["mean_calls"]["mean"]) < 0.25
    assert result["agreement"]["observations_used"] == LENGTH
    json.dumps(result, allow_nan=False)


@pytest.mark.slow
def test_always_asking_the_planner_always_succeeds() -> None:
    pytest.importorskip("minigrid")
    policy = env_policy(spec=lavagap())
    assert policy.env_spec.slip == 0.2
    evaluator = EnvEvaluator(policy, parallel=8)  # the shipped expert: MiniGrid's planner
    run = evaluator.run(AskRule("hula", float("-inf")), episodes=30, seed=0)
    assert run.success_rate().mean == 1.0
    np.testing.assert_array_equal(run.calls, run.steps)
    greedy = evaluator.run(AskRule("never"), episodes=30, seed=0)
    assert greedy.success_rate().mean < 1.0


@pytest.mark.slow
def test_cli_evaluates_and_shows_an_env_policy(tmp_path: Path) -> None:
    pytest.importorskip("minigrid")
    from hula_service.cli import main

    artifact = env_policy().save(tmp_path / "policy")
    out, plot, png = tmp_path / "eval.json", tmp_path / "curve.png", tmp_path / "var.png"
    argv = ["evaluate", str(artifact), "--episodes", "20", "--budget", "2", "--out", str(out)]
    assert main([*argv, "--plot", str(plot), "--min-visits", "5"]) == 0
    result = json.loads(out.read_text())
    assert result["episodes"] == 20 and result["budget"] == 2
    assert {"hula", "random", "qgap"} <= set(result["curves"])
    assert all(p["mean_calls"]["mean"] <= 2 for c in result["curves"].values() for p in c)
    assert result["agreement"]["min_visits"] == 5
    assert plot.stat().st_size > 0
    assert main(["evaluate", str(artifact), "--top-states", "3"]) == 2
    assert main(["show", str(artifact), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_rules_matched_at_a_number_of_calls(toy: EnvEvaluator) -> None:
    result = toy.curve(episodes=200, fractions=(0.5,), at_calls=(2.0,), ns=(3,))
    (row,) = result["at_calls"]
    assert row["target_calls"] == 2.0
    for kind in ("hula", "qgap", "random"):
        assert abs(row[kind]["mean_calls"]["mean"] - 2.0) < 0.5, kind
    d = row["hula_minus_qgap"]
    want = row["hula"]["mean_return"]["mean"] - row["qgap"]["mean_return"]["mean"]
    assert d["episodes"] == 200 and d["mean_return"]["mean"] == pytest.approx(want)
    with pytest.raises(ValueError, match="at_calls"):
        toy.curve(episodes=5, fractions=(0.5,), at_calls=(-1.0,))


def test_pooled_runs_cover_all_episodes(toy: EnvEvaluator) -> None:
    runs = [toy.run(AskRule("random", 0.2), episodes=30, seed=100 * k) for k in range(3)]
    pooled = pool_runs(runs)
    assert pooled["episodes"] == 90 and pooled["runs"] == 3
    everything = np.concatenate([r.returns for r in runs])
    assert pooled["mean_return"]["mean"] == pytest.approx(everything.mean())
    assert [r["mean_return"] for r in pooled["per_run"]] == [r.returns.mean() for r in runs]
    assert [r["episodes"] for r in pooled["per_run"]] == [30, 30, 30]
    with pytest.raises(ValueError, match="at least one"):
        pool_runs([])
