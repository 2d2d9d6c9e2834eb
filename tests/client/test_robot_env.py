"""``hula-robot --env``: a MiniGrid environment driven through a served environment policy, with
MiniGrid's planner as the expert."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest

from hula_client.robot import main
from hula_service.evaluate import calibration
from hula_service.policies.artifact import load_policy
from tests.support.env_policies import env_policy, lavagap
from tests.support.live_server import LiveServer

pytestmark = pytest.mark.slow  # a real server
pytest.importorskip("minigrid")

SPEC = lavagap(max_episode_steps=30)
ARGS = [
    "--env",
    "MiniGrid-LavaGapS7-v0",
    "--wrapper",
    "minigrid.wrappers:ImgObsWrapper",
    "--actions",
    "0,1,2",
    "--slip",
    "0.2",
    "--max-episode-steps",
    "30",
    "--policy",
    "lavagap",
]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    root = tmp_path_factory.mktemp("policies")
    env_policy(spec=SPEC).save(root / "lavagap")
    env_policy(spec=SPEC, algo="penalty").save(root / "lavapen")
    env_policy(spec=SPEC).save(root / "lavacal")  # with its table, as `hula calibrate` writes it
    table = calibration.calibrate_env(load_policy(root / "lavacal"), episodes=3, points=3)
    calibration.write_cache(root / "lavacal", table)
    with LiveServer(data_dir=tmp_path_factory.mktemp("data"), policies=root) as s:
        yield s


def test_env_episodes_with_the_planner(
    server: LiveServer, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--server", server.url, *ARGS, "--threshold", "0", "--budget", "40"]
    code = main([*argv, "--episodes", "3", "--json", "--quiet"])
    out = capsys.readouterr()
    assert code == 0, out.err
    summary = json.loads(out.out)
    assert summary["episodes"] == 3 and summary["world"] == "MiniGrid-LavaGapS7-v0"
    # Asking at every step, the planner moves each time: it reaches the goal.
    assert summary["success_rate"] == 1.0 and summary["mean_calls"] == summary["mean_steps"]


def test_env_must_match_the_policys(
    server: LiveServer, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    argv = ["--server", server.url, *ARGS[:-4], "--policy", "lavagap", "--threshold", "0"]
    assert main(argv) == 2
    assert "was trained on" in capsys.readouterr().err
    assert main(["--server", server.url, *ARGS]) == 2
    assert "no calibration: give --threshold" in capsys.readouterr().err
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(SPEC.to_json()))
    argv = ["--server", server.url, "--env-spec", str(spec), "--policy", "lavagap"]
    assert main([*argv, "--threshold", "1e9", "--episodes", "1", "--json", "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out)["mean_calls"] == 0


def test_a_penalty_policy_needs_no_threshold(
    server: LiveServer, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--server", server.url, *ARGS[:-1], "lavapen", "--episodes", "2", "--json", "--quiet"]
    code = main(argv)
    out = capsys.readouterr()
    assert code == 0, out.err
    summary = json.loads(out.out)
    assert summary["policy"] == "lavapen" and summary["episodes"] == 2


def test_a_calibrated_policy_takes_target_calls(
    server: LiveServer, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--server", server.url, *ARGS[:-1], "lavacal", "--budget", "40"]
    # More calls than any point of the table: its lowest threshold, asking at every step.
    code = main([*argv, "--target-calls", "1000", "--episodes", "2", "--json", "--quiet"])
    out = capsys.readouterr()
    assert code == 0, out.err
    summary = json.loads(out.out)
    assert summary["success_rate"] == 1.0 and summary["mean_calls"] == summary["mean_steps"]


def test_the_policy_alone_names_its_env(
    server: LiveServer, capsys: pytest.CaptureFixture[str]
) -> None:
    # No env option: the robot drives the env the served policy was trained on.
    argv = ["--server", server.url, "--policy", "lavagap", "--threshold", "0", "--budget", "40"]
    assert main([*argv, "--episodes", "2", "--json", "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["world"] == SPEC.name and summary["success_rate"] == 1.0
    # Overriding part of it is refused, with what to do.
    assert main([*argv, "--slip", "0.5"]) == 2
    assert "give the env options" in capsys.readouterr().err
    assert main([*argv, "--env-kwargs", "{}"]) == 2
    assert "--env-kwargs applies to --env" in capsys.readouterr().err
