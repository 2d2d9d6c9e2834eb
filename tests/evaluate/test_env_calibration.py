"""``hula calibrate`` for an environment policy: a Monte Carlo table the service then serves
(``target_calls`` in a session), without running the environment itself."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from hula_service.api.app import create_app
from hula_service.api.registry import load_registry, serve_policy
from hula_service.api.settings import Settings
from hula_service.cli.commands import main
from hula_service.evaluate import calibration
from hula_service.evaluate.env_deployment import AskRule, EnvEvaluator
from tests.evaluate.test_env_deployment import first_action, toy_policy

EXPERT = "tests.evaluate.test_env_deployment:first_action"


def test_the_table_is_the_evaluators_runs(tmp_path: Path) -> None:
    policy = toy_policy()
    table = calibration.calibrate_env(policy, episodes=40, points=6, seed=7, expert=first_action)
    *asking, never = table.points
    assert never.threshold is None and never.mean_calls == 0.0
    thresholds = [p.threshold for p in asking]
    assert thresholds == sorted(thresholds) and len(asking) >= 2
    calls = [p.mean_calls for p in asking]
    assert calls[0] > calls[-1] > 0  # the lowest threshold asks at every step, the top least
    # Each point is the evaluator's run of that threshold over the same seeded episodes.
    evaluator = EnvEvaluator(policy, expert=first_action)
    made = evaluator.run(AskRule("hula", asking[1].threshold), episodes=40, seed=7)
    assert asking[1].mean_calls == pytest.approx(float(made.calls.mean()))
    assert asking[1].mean_return == pytest.approx(float(made.returns.mean()))
    greedy = evaluator.run(AskRule("never"), episodes=40, seed=7)
    assert never.mean_return == pytest.approx(float(greedy.returns.mean()))
    assert calibration.calibrate_env(
        policy, episodes=40, points=6, seed=7, expert=first_action
    ) == (table)
    with pytest.raises(ValueError, match="points"):
        calibration.calibrate_env(policy, episodes=5, points=1)


def test_penalty_policies_get_an_empty_table() -> None:
    table = calibration.calibrate_env(toy_policy(algo="penalty"), episodes=5, expert=first_action)
    assert table.points == () and table.horizon >= 1


def test_hula_calibrate_lets_sessions_ask_for_target_calls(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "policies"
    toy_policy().save(root / "toy")
    assert serve_policy("toy", root / "toy").calibration == ()  # the service runs no env
    args = ["calibrate", str(root / "toy"), "--episodes", "30", "--points", "5"]
    assert main([*args, "--expert", EXPERT]) == 0
    assert "calibration.json: " in capsys.readouterr().out
    served = serve_policy("toy", root / "toy")
    assert served.calibration and served.calibration[-1].threshold is None
    target = served.calibration[1].mean_calls
    app = create_app(Settings(data_dir=tmp_path / "data"), registry=load_registry(root))
    with TestClient(app) as client:
        info = client.get("/v1/policies/toy").json()
        assert len(info["calibration"]) == len(served.calibration)
        r = client.post("/v1/sessions", json={"policy": "toy", "budget": 5, "target_calls": target})
        assert r.status_code == 201, r.text
        assert r.json()["threshold"] == served.calibration[1].threshold
        assert r.json()["expected_calls"] == pytest.approx(target)
    # A change to the artifact makes the table stale: served without it (a warning), not wrong.
    toy_policy(seed=3).save(root / "toy")
    assert serve_policy("toy", root / "toy").calibration == ()


def test_without_a_table_target_calls_says_how_to_make_one(tmp_path: Path) -> None:
    root = tmp_path / "policies"
    toy_policy().save(root / "toy")
    app = create_app(Settings(data_dir=tmp_path / "data"), registry=load_registry(root))
    with TestClient(app) as client:
        r = client.post("/v1/sessions", json={"policy": "toy", "budget": 5, "target_calls": 1})
    assert r.status_code == 422 and "hula calibrate" in r.text


def test_grid_world_policies_refuse_env_options(capsys: pytest.CaptureFixture[str]) -> None:
    from hula_service.api.registry import bundled_dir

    trap = str(bundled_dir() / "trap")
    assert main(["calibrate", trap, "--horizon", "5", "--episodes", "9"]) == 2
    assert "--episodes, --horizon apply to environment policies" in capsys.readouterr().err


def test_a_table_that_no_reader_would_take_is_not_written(tmp_path: Path) -> None:
    toy_policy().save(tmp_path / "toy")
    bad = calibration.Calibration(horizon=5, points=(calibration.Point(1.0, 0.5, 0.0, 1.0),))
    with pytest.raises(ValueError, match="not a usable table"):
        calibration.write_cache(tmp_path / "toy", bad)
    assert sorted(p.name for p in (tmp_path / "toy").iterdir()) == [
        "policy.json",
        "weights.safetensors",
    ]
