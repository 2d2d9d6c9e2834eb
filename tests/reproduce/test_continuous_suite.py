"""``hula reproduce --suite continuous``: a tiny suite trains HULA and a penalty agent, scores
every rule on the same episodes, pools, reports and draws; a rerun reuses everything."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hula_service.cli import reproduce as rcli
from hula_service.reproduce import continuous_suite as cs
from hula_service.reproduce.continuous_report import _paired, assemble


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("continuous")
    argv = [
        "--suite", "continuous", "--quick", "--envs", "Pendulum-v1", "--steps", "300",
        "--eval-episodes", "3", "--out", str(out), "--jobs", "1", "--quiet",
    ]  # fmt: skip
    assert rcli.main(argv) == 0
    return out, json.loads((out / "continuous.json").read_text())


def test_a_tiny_suite_writes_everything(tiny: tuple[Path, dict[str, Any]]) -> None:
    out, result = tiny
    env = result["envs"]["Pendulum-v1"]
    assert env["seeds"] == 1 and env["call_steps"] == 10
    assert [row["target_calls"] for row in env["matched"]] == list(cs.AT_CALLS)
    for row in env["matched"]:
        assert {"hula", "random", "disagreement", "hula_minus_random"} <= set(row)
        assert row["hula"]["episodes"] == 3
    (agent,) = env["penalty"]
    assert agent["call_cost"] == cs.ENVS["Pendulum-v1"].costs[1] and agent["episodes"] == 3
    assert (out / env["figure"]).stat().st_size > 0
    text = (out / "continuous.md").read_text()
    assert "## Pendulum-v1" in text and "penalty agent, cost 10" in text and "Quick tier" in text
    runs = result["runs"]
    assert [r["algo"] for r in runs] == ["hula", "penalty"]
    # a call that begins before the budget ends may run past it by up to call_steps - 1
    assert all(300 <= r["training"]["env_steps"] < 300 + 10 for r in runs)


def test_a_rerun_reuses_the_runs_and_evaluations(
    tiny: tuple[Path, dict[str, Any]], capsys: pytest.CaptureFixture[str]
) -> None:
    out, result = tiny
    argv = [
        "--suite", "continuous", "--quick", "--envs", "Pendulum-v1", "--steps", "300",
        "--eval-episodes", "3", "--out", str(out), "--jobs", "1", "--quiet", "--no-figures",
    ]  # fmt: skip
    assert rcli.main(argv) == 0
    assert "0 runs trained, 2 reused" in capsys.readouterr().out
    again = json.loads((out / "continuous.json").read_text())
    assert again["envs"]["Pendulum-v1"]["matched"] == result["envs"]["Pendulum-v1"]["matched"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--suite", "continuous", "--worlds", "trap"], "--worlds does not apply"),
        (["--suite", "continuous", "--episodes", "5"], "--episodes does not apply"),
        (["--suite", "minigrid", "--steps", "5"], "--steps does not apply"),
        (["--suite", "continuous", "--envs", " , "], "name at least one environment"),
    ],
)
def test_option_errors_are_one_line(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert rcli.main(["--out", str(tmp_path), *argv]) == 2
    assert message in capsys.readouterr().err


def test_pooling_is_paired_episode_by_episode(tmp_path: Path) -> None:
    def part(returns: list[float]) -> dict[str, object]:
        return {"returns": returns, "calls": [1] * len(returns), "failed": [False] * len(returns)}

    hula, alone = [part([3.0, 5.0]), part([4.0, 6.0])], [part([1.0, 4.0]), part([2.0, 5.0])]
    diff = _paired(hula, alone)  # differences 2, 1, 2, 1
    assert diff["mean"] == pytest.approx(1.5) and diff["low"] > 0
    record = {
        "call_steps": 10,
        "never": alone[0],
        "points": [
            {"rule": r, "target_calls": t, **hula[0]} for t in cs.AT_CALLS for r in cs.RULES
        ],
        "penalty": [],
    }
    r = assemble("X", [record])
    assert r["never"]["mean_return"]["mean"] == pytest.approx(np.mean([1.0, 4.0]))
    row = r["matched"][0]
    assert row["verdict"]["hula_above_alone"] == (row["hula_minus_alone"]["low"] > 0)
    assert row["hula_minus_random"]["mean"] == 0 and not row["verdict"]["hula_above_random"]
