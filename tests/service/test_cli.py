"""The hula command: each subcommand end to end, and one clear error line with status 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hula_service.cli import main


@pytest.fixture(scope="module")
def artifact(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "trap"
    assert (
        main(["train", "--world", "trap", "--episodes", "4000", "--quiet", "--out", str(out)]) == 0
    )
    return out


def test_train_prints_summary(artifact: Path, capsys) -> None:
    out = artifact.parent / "pen"
    rc = main(
        [
            "train",
            "--world",
            "trap",
            "--algo",
            "penalty",
            "--call-cost",
            "5",
            "--episodes",
            "2000",
            "--quiet",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("trained penalty on trap") and "expert calls in training" in line
    assert (out / "policy.json").is_file()


def test_evaluate_exact_json(artifact: Path, capsys) -> None:
    assert main(["evaluate", str(artifact), "--calls", "10", "--budget", "3", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["method"] == "exact" and data["budget"] == 3 and data["horizon"] == 200
    assert 0 < data["mean_calls"] <= 3 and 0 <= data["success_rate"] <= 1
    assert set(data["agreement"]) == {"top5", "top10", "spearman"}


def test_evaluate_monte_carlo_text(artifact: Path, capsys) -> None:
    assert main(["evaluate", str(artifact), "--threshold", "100", "--episodes", "500"]) == 0
    out = capsys.readouterr().out
    assert "monte carlo" in out and "[" in out and "top5" in out


def test_show_and_worlds(artifact: Path, capsys) -> None:
    assert main(["show", str(artifact)]) == 0
    out = capsys.readouterr().out
    assert "learned variance" in out and "G" in out
    assert main(["worlds"]) == 0
    out = capsys.readouterr().out
    assert "trap" in out and "shortcut" in out and "partial" in out


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--world", "nowhere", "--out", "x"],
        ["evaluate", "/definitely/missing"],
        ["evaluate", "ARTIFACT", "--budget", "-1"],
        ["evaluate", "ARTIFACT", "--calls", "3", "--threshold", "1"],
        ["train", "--world", "trap", "--call-cost", "1", "--out", "x"],
        ["train", "--world", "trap", "--episodes", "zero", "--out", "x"],
        ["show", "/definitely/missing"],
        [],
    ],
)
def test_errors_are_one_line_with_status_2(argv, artifact: Path, capsys) -> None:
    argv = [str(artifact) if a == "ARTIFACT" else a for a in argv]
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(argv))
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hula") and "error:" in err and len(err.splitlines()) == 1
    assert "Traceback" not in err
