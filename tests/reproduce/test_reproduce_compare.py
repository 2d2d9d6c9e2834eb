"""``python -m hula_service.reproduce.compare``: two results.json, field by field."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from hula_service.reproduce.compare import compare, main

COMMITTED = Path(__file__).resolve().parents[2] / "docs" / "reproduction" / "results.json"


@pytest.fixture(scope="module")
def results() -> dict[str, Any]:
    data: dict[str, Any] = json.loads(COMMITTED.read_text(encoding="utf-8"))
    return data


def only_world(results: dict[str, Any], world: str) -> dict[str, Any]:
    """What ``hula reproduce --worlds WORLD`` writes: that world's runs and aggregates."""
    out = copy.deepcopy(results)
    out["runs"] = [r for r in out["runs"] if r["key"].startswith(world + "-")]
    out["worlds"] = {world: out["worlds"][world]}
    out["settings"]["worlds"] = [world]
    return out


def test_the_committed_results_agree_with_themselves(results: dict[str, Any]) -> None:
    out = compare(results, copy.deepcopy(results))
    assert out.agree and not out.last_digits and out.compared > 10_000


def test_timings_are_skipped_and_last_digits_listed(results: dict[str, Any]) -> None:
    second = only_world(results, "trap")
    run = second["runs"][0]
    run["training"]["wall_time_s"] = 1e9
    run["hula"]["agreement"]["spearman"] *= 1 + 1e-12
    out = compare(results, second)
    assert out.agree
    assert [p for p, _, _ in out.last_digits] == [f"runs[{run['key']}].hula.agreement.spearman"]


def test_differences_and_missing_runs_are_found(
    results: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    second = only_world(results, "shortcut")
    second["runs"][1]["hula"]["agreement"]["top5"]["overlap"] += 0.2
    second["runs"].append({**second["runs"][0], "key": "shortcut-hula-s9-000000000000"})
    out = compare(results, second)
    assert not out.agree and len(out.differences) == 2, out.differences
    first_file, second_file = tmp_path / "a.json", tmp_path / "b.json"
    first_file.write_text(json.dumps(results), encoding="utf-8")
    second_file.write_text(json.dumps(second), encoding="utf-8")
    assert main([str(first_file), str(second_file)]) == 1
    printed = capsys.readouterr().out
    assert "DIFFERS" in printed and "top5.overlap" in printed and "not in the first" in printed
    (tmp_path / "bad.json").write_text("{", encoding="utf-8")
    assert main([str(first_file), str(tmp_path / "bad.json")]) == 2


def test_the_finished_runs_of_an_interrupted_reproduction(
    results: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for run in results["runs"][:2]:
        record = copy.deepcopy(run)
        record["hula"]["agreement"]["spearman"] += 1e-13  # results.json keeps 10 digits
        (tmp_path / "runs" / run["key"]).mkdir(parents=True)
        (tmp_path / "runs" / run["key"] / "record.json").write_text(json.dumps(record))
    committed = tmp_path / "results.json"
    committed.write_text(json.dumps(results), encoding="utf-8")
    assert main([str(committed), str(tmp_path), "--rtol", "0"]) == 0
    assert capsys.readouterr().out.startswith("2 runs,")
    assert main([str(committed), str(tmp_path / "runs")]) == 2  # no runs/ in there
