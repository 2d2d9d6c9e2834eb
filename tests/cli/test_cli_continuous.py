"""``hula train --env`` on a ``Box`` action space (HULA's actor-critic) and ``hula evaluate``
of the policy it writes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hula_service.cli import main


@pytest.fixture(scope="module")
def pendulum(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "pendulum"
    argv = [
        "train", "--env", "Pendulum-v1", "--slip", "0.1", "--noise", "0.05",
        "--max-episode-steps", "50", "--steps", "400", "--out", str(out), "--quiet",
        "--allow-unlearned",  # a few hundred steps: plumbing, not learning
    ]  # fmt: skip
    assert main(argv) == 0
    return out


def test_train_picks_the_actor_critic_from_the_action_space(pendulum: Path) -> None:
    meta = json.loads((pendulum / "policy.json").read_text())
    assert meta["kind"] == "env-continuous"
    assert meta["action"]["shape"] == [1] and meta["action"]["low"] == [-2.0]
    assert meta["env"]["slip"] == 0.1 and meta["env"]["noise"] == 0.05
    assert meta["call_steps"] == 10  # half a second of Pendulum's 0.05 s steps
    assert meta["training"]["env_steps"] == 400
    assert meta["settings"]["steps"] == 400


def test_evaluate_a_continuous_policy(
    pendulum: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, plot = tmp_path / "eval.json", tmp_path / "curve.png"
    argv = [
        "evaluate", str(pendulum), "--episodes", "4", "--at-calls", "1", "--truth-states", "4",
        "--truth-rollouts", "6", "--out", str(out), "--plot", str(plot),
    ]  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "robot alone" in text and "Spearman" in text and "reliability" in text
    result = json.loads(out.read_text())
    assert {p["rule"] for p in result["points"]} == {"hula", "random", "disagreement"}
    assert result["never"]["mean_calls"]["mean"] == 0
    assert result["truth"]["states"] == 4 and result["truth"]["rollouts"] == 6
    halves = result["truth"]["spearman_mc_halves"]  # None where a half is constant
    assert halves is None or -1.0 <= halves <= 1.0
    assert plot.stat().st_size > 0


def test_show_draws_the_variance_along_an_episode(
    pendulum: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    trace, curve = tmp_path / "trace.png", tmp_path / "curve.png"
    argv = ["show", str(pendulum), "--out", str(trace), "--curve", str(curve), "--seed", "3"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "one episode of Pendulum-v1 alone (seed 3, 50 steps" in text
    assert trace.stat().st_size > 0 and curve.stat().st_size > 0


def test_a_penalty_agent_is_trained_and_scored_beside_hula(
    pendulum: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    agent = tmp_path / "penalty"
    argv = [
        "train", "--env", "Pendulum-v1", "--slip", "0.1", "--noise", "0.05",
        "--max-episode-steps", "50", "--steps", "400", "--algo", "penalty", "--call-cost", "2",
        "--out", str(agent), "--quiet", "--allow-unlearned",
    ]  # fmt: skip
    assert main(argv) == 0
    meta = json.loads((agent / "policy.json").read_text())
    assert meta["algorithm"] == "penalty" and meta["network"]["call_input"] is True
    assert meta["settings"]["call_cost"] == 2 and meta["training"]["expert_calls"] > 0
    out = tmp_path / "eval.json"
    argv = [
        "evaluate", str(pendulum), "--episodes", "3", "--at-calls", "1", "--penalty", str(agent),
        "--out", str(out), "--plot", str(tmp_path / "curve.png"),
    ]  # fmt: skip
    assert main(argv) == 0
    assert "penalty 2" in capsys.readouterr().out
    (scored,) = json.loads(out.read_text())["penalty"]
    assert scored["call_cost"] == 2 and scored["episodes"] == 3
    # the agent alone: the robot, and its own calls (no --at-calls)
    assert main(["evaluate", str(agent), "--episodes", "3", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["points"] == [] and len(result["penalty"]) == 1
    assert main(["evaluate", str(agent), "--episodes", "3", "--at-calls", "1"]) == 2
    assert "makes its own calls" in capsys.readouterr().err
    assert main(["evaluate", str(agent), "--episodes", "3", "--truth-states", "4"]) == 2
    assert "include its calls" in capsys.readouterr().err
    assert main(["evaluate", str(pendulum), "--episodes", "3", "--penalty", str(pendulum)]) == 2
    assert "not a continuous penalty agent" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--call-cost", "2"], "--call-cost and --expert apply to --algo penalty only"),
        (["--episodes", "3"], "--episodes applies to Discrete actions"),
    ],
)
def test_options_that_do_not_apply_are_one_line_errors(
    extra: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["train", "--env", "Pendulum-v1", "--out", str(tmp_path / "p"), "--quiet", *extra]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
