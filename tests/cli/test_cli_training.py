"""``hula train`` that tells the truth: the summary, the warning and exit status 3 of a run that
did not learn, ``--steps`` and ``--allow-unlearned``; ``hula show``'s learning curve."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, ClassVar

import pytest

from hula_envs.envspec import EnvSpec
from hula_service.cli import main
from hula_service.cli.commands import EXIT_UNLEARNED
from hula_service.cli.learning import sparkline
from hula_service.policies.envpolicy import EnvDQNPolicy
from tests.support.env_policies import LAVAGAP, env_policy

LAKE_SPACE = {"type": "Discrete", "shape": [], "dtype": "int64", "low": 0, "high": 15}
CARTPOLE_SPACE = {
    "type": "Box",
    "shape": [4],
    "dtype": "float32",
    "low": [-4.8, -1e30, -0.42, -1e30],
    "high": [4.8, 1e30, 0.42, 1e30],
}
REASONS = [
    "no reward other than 0.0 was ever seen in 149 env steps",
    "only 0 gradient updates (at least 1000 are needed)",
]
PNG = b"\x89PNG\r\n\x1a\n"


def curve(points: int = 100, *, success: bool = True) -> dict[str, Any]:
    """A learning curve rising from 0 to 0.8 (its success rate with it, or none)."""
    returns = [0.8 * i / (points - 1) for i in range(points)]
    return {
        "env_steps": [100 * (i + 1) for i in range(points)],
        "episodes": [10 * (i + 1) for i in range(points)],
        "mean_return": returns,
        "success_rate": returns if success else [None] * points,
    }


def stats(**more: Any) -> dict[str, Any]:
    """The statistics of a run as the trainer writes them (over ``more``)."""
    return {
        "env_steps": 10_000,
        "episodes": 1_000,
        "gradient_updates": 2_500,
        "wall_time_s": 4.0,
        "expert_calls": 0,
        "mean_return_last_100": 0.8,
        "success_rate_last_100": 0.8,
        "random_return": 0.015,
        "curve": curve(),
        "unlearned": [],
        **more,
    }


def lake_policy(**more: Any) -> EnvDQNPolicy:
    policy = env_policy(
        LAKE_SPACE, actions=["left", "down", "right", "up"], spec=EnvSpec(id="FrozenLake-v1")
    )
    policy.stats = stats(**more)
    return policy


class FakeConfig:
    """Stands in for DQNConfig: records what the command passed."""

    given: ClassVar[dict[str, Any]] = {}

    def __init__(self, **kwargs: Any) -> None:
        FakeConfig.given = kwargs


@pytest.fixture
def trained(monkeypatch: pytest.MonkeyPatch) -> list[EnvDQNPolicy]:
    """``hula train --env`` returns the policy appended here, without training."""
    import hula_service.learn.dqn as dqn

    made: list[EnvDQNPolicy] = []
    monkeypatch.setattr(dqn, "DQNConfig", FakeConfig)
    monkeypatch.setattr(dqn, "train_env", lambda config, progress: made[-1])
    return made


def train(out: Path, *more: str) -> list[str]:
    return ["train", "--env", "FrozenLake-v1", "--out", str(out), "--quiet", *more]


def test_a_learned_run_prints_its_summary(
    trained: list[EnvDQNPolicy], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    trained.append(lake_policy())
    assert main(train(tmp_path / "lake", "--steps", "10000")) == 0
    assert FakeConfig.given["steps"] == 10_000 and "episodes" not in FakeConfig.given
    out, err = capsys.readouterr()
    assert err == ""
    lines = out.splitlines()
    assert lines[0] == f"trained hula on FrozenLake-v1 -> {tmp_path / 'lake'}"
    assert "10,000 env steps, 1,000 episodes, 2,500 gradient updates in 4.0 s, 2,500 steps/s" in out
    assert "random actions    mean return 0.015" in out
    assert "last 100 episodes mean return 0.800, success rate 0.80" in out
    assert "expert calls      0 in training" in out
    assert f"{sparkline(curve()['mean_return'])} (0.000 -> 0.800) over 10,000 env steps" in out
    assert len(lines) <= 24  # one screen
    meta = json.loads((tmp_path / "lake" / "policy.json").read_text())
    assert meta["training"]["unlearned"] == [] and "allow_unlearned" not in meta["training"]


def test_an_unlearned_run_is_saved_warned_of_and_exits_3(
    trained: list[EnvDQNPolicy], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    trained.append(lake_policy(unlearned=REASONS, curve=curve(success=False)))
    assert main(train(tmp_path / "lake", "--episodes", "20")) == EXIT_UNLEARNED == 3
    assert FakeConfig.given["episodes"] == 20 and "steps" not in FakeConfig.given
    out, err = capsys.readouterr()
    assert out.startswith("trained hula on FrozenLake-v1") and "WARNING" not in out
    assert "success rate" in out and "\n  success rate" not in out  # no success sparkline
    assert err.startswith("hula: WARNING: hula on FrozenLake-v1 did not learn:\n")
    for reason in REASONS:
        assert f"  - {reason}\n" in err
    assert "the service will not serve it" in err and "--allow-unlearned" in err
    meta = json.loads((tmp_path / "lake" / "policy.json").read_text())
    assert meta["training"]["unlearned"] == REASONS  # kept, to look at
    assert "allow_unlearned" not in meta["training"]


def test_allow_unlearned_exits_0_and_marks_the_artifact(
    trained: list[EnvDQNPolicy], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    trained.append(lake_policy(unlearned=REASONS))
    assert main(train(tmp_path / "lake", "--allow-unlearned")) == 0
    err = capsys.readouterr().err
    assert "did not learn" in err and "marked servable" in err
    meta = json.loads((tmp_path / "lake" / "policy.json").read_text())
    assert meta["training"]["allow_unlearned"] is True


def test_an_older_artifacts_stats_still_summarize(
    trained: list[EnvDQNPolicy], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    old = lake_policy()
    old.stats = {"env_steps": 8, "episodes": 1, "wall_time_s": 0.0, "expert_calls": 0}
    trained.append(old)  # no curve, no random return, no "unlearned": learned
    assert main(train(tmp_path / "lake")) == 0
    out = capsys.readouterr().out
    assert "random actions    mean return n/a" in out and "steps/s" not in out
    assert "  all 1 episode     mean return n/a" in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["--env", "FrozenLake-v1", "--steps", "100", "--episodes", "5"],
            "argument --episodes: not allowed with argument --steps",
        ),
        (["--world", "trap", "--steps", "100"], "--steps applies to --env, not --world"),
        (["--env", "FrozenLake-v1", "--steps", "0"], "argument --steps: must be >= 1"),
    ],
)
def test_bad_budgets_are_one_line(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    try:
        code = main(["train", *argv, "--out", str(tmp_path / "x"), "--quiet"])
    except SystemExit as exit_:  # argparse's own errors
        code = int(exit_.code or 0)
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "x").exists()


def test_train_help_documents_the_exit_status(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "3 the run did not learn" in text and "--allow-unlearned" in text


@pytest.mark.slow  # the first training of a process: over 2 s, mostly torch warming up
def test_a_frozenlake_run_of_20_episodes_does_not_learn(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The real learner: 20 episodes are far too few (no gradient update, and a reward of 1
    seen rarely if ever), and the command says so."""
    out = tmp_path / "lake"
    assert main(train(out, "--episodes", "20")) == EXIT_UNLEARNED
    stdout, err = capsys.readouterr()
    assert stdout.startswith("trained hula on FrozenLake-v1 ->")
    assert "random actions" in stdout and "did not learn" in err
    training = json.loads((out / "policy.json").read_text())["training"]
    assert training["unlearned"] and training["episodes"] >= 20


def sparks(text: str) -> str:
    return "".join(c for c in text if c in "▁▂▃▄▅▆▇█")


def test_sparkline_spans_the_lowest_to_the_highest() -> None:
    assert sparkline([0.0, 0.5, 1.0]) == "▁▅█"
    assert sparkline([0.0, None, 1.0], ascii=True) == "_ #"
    assert sparkline([2.0, 2.0]) == "▄▄" and sparkline([None]) == " "
    assert len(sparks(sparkline([float(i) for i in range(100)], width=48))) == 48


# --- hula show ----------------------------------------------------------------------------


def cartpole_policy(**more: Any) -> EnvDQNPolicy:
    policy = env_policy(CARTPOLE_SPACE, actions=["left", "right"], spec=EnvSpec(id="CartPole-v1"))
    policy.stats = stats(**more)
    return policy


def test_show_draws_the_learning_curve_and_skips_a_non_minigrid_map(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cartpole_policy().save(tmp_path / "cart")
    png = tmp_path / "curve.png"
    argv = ["show", str(tmp_path / "cart"), "--curve", str(png)]
    assert main([*argv, "--out", str(tmp_path / "v.png")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"wrote {png}: learning curve of CartPole-v1 over 10,000 env ")
    assert "mean return 0.800 at the end (random actions 0.015)" in lines[0]
    assert lines[1].startswith("no variance map: hula show draws MiniGrid envs, got CartPole")
    assert len(lines) == 2
    assert png.read_bytes().startswith(PNG) and not (tmp_path / "v.png").exists()


def test_show_puts_the_curve_beside_out_by_default(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cartpole_policy(curve=curve(success=False), random_return=None).save(tmp_path / "cart")
    (tmp_path / "figs").mkdir()
    assert main(["show", str(tmp_path / "cart"), "--out", str(tmp_path / "figs" / "v.png")]) == 0
    assert (tmp_path / "figs" / "learning-curve.png").read_bytes().startswith(PNG)
    assert "random actions" not in capsys.readouterr().out


def test_show_without_a_curve_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    old = cartpole_policy()
    old.stats = {"env_steps": 8, "episodes": 1, "wall_time_s": 0.0, "expert_calls": 0}
    old.save(tmp_path / "cart")
    assert main(["show", str(tmp_path / "cart"), "--out", str(tmp_path / "v.png")]) == 2
    out, err = capsys.readouterr()
    assert "no learning curve:" in out and "was trained before hula train recorded one" in out
    assert err.startswith("hula: error: nothing to draw for") and len(err.splitlines()) == 1


def test_show_refuses_one_file_for_both_pictures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cartpole_policy().save(tmp_path / "cart")
    png = str(tmp_path / "a.png")
    assert main(["show", str(tmp_path / "cart"), "--out", png, "--curve", png]) == 2
    assert "--curve and --out both name" in capsys.readouterr().err


def test_show_on_minigrid_draws_both(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("minigrid")
    policy = env_policy(spec=LAVAGAP)
    policy.stats = stats()
    policy.save(tmp_path / "lava")
    assert main(["show", str(tmp_path / "lava"), "--out", str(tmp_path / "v.png")]) == 0
    out = capsys.readouterr().out
    assert "learning curve of MiniGrid-LavaGapS7-v0" in out and "learned variance" in out
    for name in ("v.png", "learning-curve.png"):
        assert (tmp_path / name).read_bytes().startswith(PNG)
