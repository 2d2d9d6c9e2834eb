"""``hula train --env``: DQN HULA on a Gymnasium environment from the command line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hula_service.cli import main

LAKE = "gymnasium.envs.toy_text.frozen_lake:FrozenLakeEnv"


@pytest.mark.slow
def test_train_env_writes_an_env_policy(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "lake"
    argv = [
        "train",
        "--entry-point",
        LAKE,
        "--env-kwargs",
        '{"is_slippery": false}',
        "--max-episode-steps",
        "8",
        "--slip",
        "0.2",
        "--actions",
        "0,1,2,3",
        "--episodes",
        "4",
        "--num-envs",
        "2",
        "--out",
        str(out),
        "--quiet",
        "--allow-unlearned",  # a few episodes: plumbing, not learning
    ]
    assert main(argv) == 0
    assert "trained hula on FrozenLakeEnv" in capsys.readouterr().out
    meta = json.loads((out / "policy.json").read_text())
    assert meta["kind"] == "env-dqn"
    assert meta["network"]["variance"] == "moment"  # the default: the second moment M
    assert meta["env"] == {
        "id": None,
        "entry_point": LAKE,
        "kwargs": {"is_slippery": False},
        "wrappers": [],
        "max_episode_steps": 8,
        "actions": [0, 1, 2, 3],
        "slip": 0.2,
        "slip_actions": None,
    }
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(meta["env"]))
    again = tmp_path / "again"
    argv = ["train", "--env-spec", str(spec), "--episodes", "2", "--out", str(again), "--quiet"]
    assert main([*argv, "--variance", "direct", "--allow-unlearned"]) == 0
    again_meta = json.loads((again / "policy.json").read_text())
    assert again_meta["env"] == meta["env"] and again_meta["network"]["variance"] == "direct"


@pytest.mark.slow
def test_train_minigrid_with_a_wrapper(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("minigrid")
    argv = [
        "train",
        "--env",
        "MiniGrid-LavaGapS7-v0",
        "--wrapper",
        "minigrid.wrappers:ImgObsWrapper",
        "--slip",
        "0.2",
        "--actions",
        "0,1,2",
        "--algo",
        "hula",
        "--max-episode-steps",
        "6",
        "--episodes",
        "2",
        "--out",
        str(tmp_path / "lavagap"),
        "--quiet",
        "--allow-unlearned",  # two episodes: plumbing, not learning
    ]
    assert main(argv) == 0
    meta = json.loads((tmp_path / "lavagap" / "policy.json").read_text())
    assert meta["actions"] == ["left", "right", "forward"]
    assert meta["observation"]["shape"] == [7, 7, 3]
    penalty = [*argv[: argv.index("--out")], "--out", str(tmp_path / "pen")]
    penalty[penalty.index("hula")] = "penalty"
    assert main([*penalty, "--call-cost", "0.05", "--quiet", "--allow-unlearned"]) == 0
    meta = json.loads((tmp_path / "pen" / "policy.json").read_text())
    assert meta["algorithm"] == "penalty" and meta["actions"][-1] == "call"
    assert meta["training"]["expert_calls"] > 0


@pytest.mark.slow
def test_evaluate_runs_on_an_env_policy(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("minigrid")
    from tests.support.env_policies import env_policy

    out = env_policy().save(tmp_path / "p")
    assert main(["evaluate", str(out), "--episodes", "5", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 5


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--env", "Nope-v0"], "cannot build the environment 'Nope-v0'"),
        (["--env", "CartPole-v1", "--algo", "penalty"], "no shipped expert for CartPoleEnv"),
        (["--env", "CartPole-v1", "--call-cost", "1"], "apply to --algo penalty only"),
        (["--world", "trap", "--expert", "m:f"], "--expert applies to --env"),
        (["--env", "CartPole-v1", "--actions", "1,1"], "distinct"),
        (["--env", "CartPole-v1", "--wrapper", "nope"], "'module:Name'"),
        (["--env", "CartPole-v1", "--env-kwargs", "[1]"], "expected a JSON object"),
        (["--world", "trap", "--actions", "0,1"], "--actions applies to --env"),
        (["--world", "trap", "--env", "CartPole-v1"], "not allowed with argument"),
        (["--env", "CartPole-v1", "--wrapper", "os:nope"], "--wrapper os:nope: "),
        (["--env", "CartPole-v1", "--wrapper", "os:nope"], "has no attribute 'nope'"),
    ],
)
def test_env_errors_are_one_line(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    try:
        code = main(["train", *argv, "--out", str(tmp_path / "x"), "--quiet"])
    except SystemExit as exit_:  # argparse's own errors
        code = int(exit_.code or 0)
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
