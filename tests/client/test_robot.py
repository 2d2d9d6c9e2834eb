"""``hula-robot`` against a real server."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from hula_client.robot import main
from tests.support.live_server import LiveServer, free_port

pytestmark = pytest.mark.slow  # a real server, and hula-robot in a subprocess


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_episodes_with_the_builtin_expert(
    live_server: LiveServer, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [
        "--server",
        live_server.url,
        "--world",
        "trap",
        "--episodes",
        "6",
        "--budget",
        "3",
        "--seed",
        "1",
        "--json",
        "--quiet",
    ]
    code, out, err = run(argv, capsys)
    assert code == 0, err
    summary = json.loads(out)
    assert summary["episodes"] == 6 and 0 < summary["mean_calls"] <= 3
    assert summary["success_rate"] > 0.5
    metrics = httpx.get(live_server.url + "/metrics").text
    assert 'hula_sessions_ended_total{policy="trap"}' in metrics
    assert 'hula_expert_reports_total{policy="trap"}' in metrics


def test_text_summary_and_progress_bar(
    live_server: LiveServer, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    argv = ["--server", live_server.url, "--world", "shortcut", "--episodes", "2"]
    code, out, err = run(argv, capsys)
    assert code == 0, err
    assert "mean return" in out and "calls per episode" in out and "success rate" in out
    assert "episodes" not in err  # no progress bar when stderr is not a terminal
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    code, _, err = run(argv, capsys)
    assert code == 0 and "episodes" in err  # tqdm writes to stderr


def test_human_expert_at_the_terminal(
    live_server: LiveServer, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(sys, "stdin", io.StringIO("x\nd\n" + "s\n" * 50))
    argv = [
        "--server",
        live_server.url,
        "--world",
        "trap",
        "--episodes",
        "1",
        "--budget",
        "2",
        "--threshold",
        "0",
        "--human",
        "--json",
    ]
    code, out, err = run(argv, capsys)
    assert code == 0, err
    assert json.loads(out)["mean_calls"] == 2
    assert "the robot asks for help" in err and "R" in err
    assert "'x' is not a move: type one of w/a/s/d, up/down/left/right or 0-3" in err


def test_errors(live_server: LiveServer, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(
        [
            "--server",
            live_server.url,
            "--world",
            "trap",
            "--policy",
            "shortcut",
            "--episodes",
            "1",
            "--quiet",
        ],
        capsys,
    )
    assert code == 0  # same size map: allowed
    code, _, err = run(["--server", live_server.url, "--world", "nowhere", "--quiet"], capsys)
    assert code == 2 and "unknown world" in err
    code, _, err = run(["--server", live_server.url, "--policy", "nope", "--quiet"], capsys)
    assert code == 1 and "no policy named 'nope' (it serves: partial, shortcut, trap)" in err
    dead = f"http://127.0.0.1:{free_port()}"
    code, _, err = run(["--server", dead, "--episodes", "1", "--quiet", "--timeout", "1"], capsys)
    assert code == 1 and "hula-robot: error" in err
    with pytest.raises(SystemExit) as exit_:
        run(["--episodes", "0"], capsys)
    assert exit_.value.code == 2


def test_a_map_file_without_policy_says_what_is_missing(
    live_server: LiveServer, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    world = tmp_path / "my_map.txt"
    world.write_text("S...\n.#.G\n", encoding="utf-8")
    code, _, err = run(["--server", live_server.url, "--world", str(world), "--quiet"], capsys)
    assert code == 2
    assert err.startswith("hula-robot: error: ") and len(err.strip().splitlines()) == 1
    assert "no policy named 'my_map'" in err  # what it looked for
    assert "it serves: partial, shortcut, trap" in err  # what there is
    assert "--policy NAME" in err and "map file" in err  # what to do
    assert "404 Not Found" not in err
    code, _, err = run(
        ["--server", live_server.url, "--world", str(world), "--policy", "trap", "--quiet"],
        capsys,
    )
    assert code == 2 and "policy 'trap' is for the trap world (10x10)" in err


def test_console_script(live_server: LiveServer) -> None:
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "hula_client.robot",
            "--server",
            live_server.url,
            "--episodes",
            "1",
            "--json",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["episodes"] == 1


def test_streamed_steps_give_the_same_episodes(
    live_server: LiveServer, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--server", live_server.url, "--world", "trap", "--episodes", "3", "--budget", "2"]
    argv += ["--seed", "5", "--json", "--quiet"]
    code, out, err = run(argv, capsys)
    assert code == 0, err
    code, streamed, err = run([*argv, "--stream"], capsys)
    assert code == 0, err
    assert json.loads(streamed) == json.loads(out)


def test_the_policy_alone_names_its_world(
    live_server: LiveServer, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--server", live_server.url, "--policy", "shortcut", "--episodes", "2", "--json"]
    code, out, err = run([*argv, "--quiet"], capsys)
    assert code == 0, err
    assert json.loads(out)["world"] == "shortcut"
    code, _, err = run([*argv, "--slip", "0.1"], capsys)
    assert code == 2 and "--slip applies to --env" in err
    code, _, err = run([*argv, "--world", "trap", "--env", "FrozenLake-v1"], capsys)
    assert code == 2 and "not both" in err
