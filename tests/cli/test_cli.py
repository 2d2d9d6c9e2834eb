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
    assert main(["evaluate", str(artifact), "--top-states", "10", "--budget", "3", "--json"]) == 0
    captured = capsys.readouterr()
    data = json.loads(captured.out)
    assert data["method"] == "exact" and data["budget"] == 3 and data["horizon"] == 200
    assert data["rule"] == "top 10" and "deprecated" not in captured.err
    assert 0 < data["mean_calls"] <= 3 and 0 <= data["success_rate"] <= 1
    assert set(data["agreement"]) == {"top5", "top10", "spearman"}


def test_evaluate_calls_is_a_deprecated_alias_of_top_states(artifact: Path, capsys) -> None:
    assert main(["evaluate", str(artifact), "--calls", "10", "--budget", "3", "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["rule"] == "top 10"  # the same rule as --top-states 10
    assert captured.err.strip() == (
        "hula evaluate: warning: --calls is deprecated and will be removed: use --top-states "
        "(the same number of highest-variance states to call in)"
    )
    with pytest.raises(SystemExit):
        main(["evaluate", "--help"])
    shown = capsys.readouterr().out
    assert "--top-states N" in shown and "--calls" not in shown  # the old name is not advertised


def test_train_refuses_to_overwrite_a_policy(artifact: Path, capsys) -> None:
    before = (artifact / "policy.json").read_bytes()
    argv = ["train", "--world", "trap", "--episodes", "500", "--quiet", "--out", str(artifact)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"hula: error: --out {artifact} already holds a policy: pass --force to overwrite it, "
        "or choose another directory"
    )
    assert (artifact / "policy.json").read_bytes() == before
    copy = artifact.parent / "copy"
    copy.mkdir()
    (copy / "notes.txt").write_text("mine")  # a directory without a policy is fine
    assert main([*argv[:-1], str(copy)]) == 0
    assert main([*argv[:-1], str(copy), "--force"]) == 0
    assert "trained hula on trap" in capsys.readouterr().out
    assert (copy / "notes.txt").read_text() == "mine"
    blocker = artifact.parent / "a-file"
    blocker.write_text("x")
    assert main([*argv[:-1], str(blocker)]) == 2
    assert "is a file" in capsys.readouterr().err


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
        ["evaluate", "ARTIFACT", "--top-states", "3", "--threshold", "1"],
        ["evaluate", "ARTIFACT", "--top-states", "3", "--calls", "3"],
        ["train", "--world", "trap", "--call-cost", "1", "--out", "x"],
        ["train", "--world", "partial", "--variance", "direct", "--out", "x"],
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
