"""``hula-robot --env``: a MiniGrid environment driven through a served environment policy, with
MiniGrid's planner as the expert; or people at the service, who see the env's render."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from hula_client import HulaClient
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


def _people(url: str, stop: threading.Event, seen: list[Any]) -> None:
    """People at the console: each request answered with its suggestion, once its image (the
    env's render) came; each image noted."""
    with HulaClient(base_url=url) as desk:
        while not stop.is_set():
            for request in desk.list_help_requests(wait=0.5):
                if request.image is None:  # the robot attaches its render after asking
                    time.sleep(0.05)
                    continue
                data, kind = desk.get_help_request_image(request.id)
                seen.append((kind, request.image.width, request.image.height, data[:8]))
                desk.answer_help_request(request.id, request.suggested_action)


def test_people_see_the_envs_render(server: LiveServer, capsys: pytest.CaptureFixture[str]) -> None:
    stop, seen = threading.Event(), []
    desk = threading.Thread(target=_people, args=(server.url, stop, seen))
    desk.start()
    try:
        argv = ["--server", server.url, *ARGS, "--threshold", "0", "--budget", "2"]
        argv += ["--expert", "service", "--expert-timeout", "20", "--episodes", "1"]
        code = main([*argv, "--json", "--quiet"])
    finally:
        stop.set()
        desk.join(timeout=10)
    out = capsys.readouterr()
    assert code == 0, out.err
    summary = json.loads(out.out)
    assert summary["mean_calls"] == 2 and summary["expired_requests"] == 0
    assert "warning" not in out.err
    # MiniGrid's rgb_array render of the 7 by 7 grid, 32 pixels a tile, as a PNG.
    assert seen == [("image/png", 224, 224, b"\x89PNG\r\n\x1a\n")] * 2
