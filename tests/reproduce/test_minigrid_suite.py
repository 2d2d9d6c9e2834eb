"""``hula reproduce --suite minigrid`` on a tiny configuration: files, numbers, cache, errors."""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hula_service.cli import reproduce as rcli
from hula_service.reproduce import minigrid_suite as ms
from tests.support.env_policies import env_policy, lavagap

TINY = ["--suite", "minigrid", "--episodes", "20", "--seeds", "2", "--eval-episodes", "4"]
PAPER_REPORT = "# Reproduction\n\nThe paper's part.\n"
TIMINGS = {"seconds_per_episode", "seconds", "wall_s", "train_s"}


def without_timings(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: without_timings(v) for k, v in x.items() if k not in TIMINGS}
    if isinstance(x, list):
        return [without_timings(v) for v in x]
    return x


@pytest.mark.slow
def test_tiny_suite_writes_everything_and_reuses_its_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("minigrid")
    (tmp_path / "report.md").write_text(PAPER_REPORT, encoding="utf-8")
    argv = [*TINY, "--out", str(tmp_path), "--jobs", "1", "--quiet"]
    assert rcli.main(argv) == 0

    result = json.loads((tmp_path / "minigrid.json").read_text())
    assert result["settings"]["seeds"] == 2 and result["settings"]["train_episodes"] == 20
    (env,) = result["envs"]
    assert env == "MiniGrid-LavaGapS7-v0"
    r = result["envs"][env]
    assert [row["target_calls"] for row in r["matched"]] == [1.0, 2.0]
    for row in r["matched"]:
        for kind in ("hula", "random", "qgap"):
            assert row[kind]["runs"] == 2 and row[kind]["episodes"] == 8  # 4 x 2 seeds
            m = row[kind]["mean_return"]
            assert m["low"] <= m["mean"] <= m["high"]
            assert row[kind]["mean_calls"]["mean"] >= 0
        assert set(row["verdict"]) == {"vs_random", "vs_qgap"}
        assert row["hula_minus_qgap"]["episodes"] == 8
    assert [p["call_cost"] for p in r["penalty"]] == list(ms.PENALTY_COSTS)
    for p in r["penalty"]:
        assert p["episodes"] == 8 and isinstance(p["training_calls"], int)
    for kind in ("hula", "random", "qgap"):
        assert len(r["curve"]["curves"][kind]) == len(ms.CURVE_FRACTIONS)
    assert r["curve"]["no_expert"]["runs"] == 2
    assert (tmp_path / r["figure"]).stat().st_size > 0
    runs = result["runs"]
    assert len(runs) == 2 + len(ms.PENALTY_COSTS) and not any(x["cached"] for x in runs)
    assert all(x["train_s"] > 0 for x in runs)
    assert all(x["training_expert_calls"] == 0 for x in runs if x["algo"] == "hula")

    md = (tmp_path / "minigrid.md").read_text()
    assert "| 1 |" in md and "| 2 |" in md and "penalty cost" in md and r["figure"] in md
    assert "| HULA - Q-gap, paired |" in md
    report = (tmp_path / "report.md").read_text()
    assert report.startswith(PAPER_REPORT.rstrip()) and md.strip() in report

    stored = sorted(ms.runs_root(tmp_path).glob(f"*/{ms.RUN_FILE}"))
    assert len(stored) == len(runs)
    mtimes = [p.stat().st_mtime_ns for p in stored]

    def no_training(*_: object) -> dict[str, object]:
        raise AssertionError("a stored run was trained again")

    def no_evaluation(*_: object) -> dict[str, object]:
        raise AssertionError("a stored evaluation was run again")

    monkeypatch.setattr(ms, "train_one", no_training)
    evals = sorted(ms.evals_root(tmp_path).glob("*.json"))
    assert len(evals) == len(runs)  # one evaluation per trained policy, stored
    monkeypatch.setattr(ms, "evaluate_in_worker", no_evaluation)
    capsys.readouterr()
    assert rcli.main(argv) == 0
    out, err = capsys.readouterr()
    assert "0 runs trained, 5 reused" in out and "5 evaluations, 5 already done, 0 to run" in err
    assert json.loads((tmp_path / "minigrid.json").read_text())["envs"] == result["envs"]
    monkeypatch.undo()

    for path in evals[:2]:  # as if killed during the evaluations: two are done again
        path.unlink()
    pooled = [*argv[:-3], "--jobs", "2", "--quiet"]  # evaluated in a pool of 2 this time
    assert rcli.main(pooled) == 0
    out, err = capsys.readouterr()
    assert "0 runs trained, 5 reused" in out and "5 evaluations, 3 already done, 2 to run" in err
    assert [p.stat().st_mtime_ns for p in stored] == mtimes
    again = json.loads((tmp_path / "minigrid.json").read_text())
    assert all(x["cached"] for x in again["runs"])
    assert without_timings(again["envs"]) == without_timings(result["envs"])
    report = (tmp_path / "report.md").read_text()
    assert report.count(ms.SECTION_BEGIN) == 1 and report.count(ms.SECTION_END) == 1
    assert report.count("\n## MiniGrid\n") == 1 and report.startswith(PAPER_REPORT.rstrip())


def test_an_interrupted_run_is_trained_again(tmp_path: Path) -> None:
    suite = ms.MiniGridSuite.make(seeds=1, train_episodes=5)
    run = ms.build_runs(suite)[0]
    folder = ms.runs_root(tmp_path) / run.key
    (folder / ms.POLICY_DIR).mkdir(parents=True)  # no run.json: not complete
    assert ms.load_run(ms.runs_root(tmp_path), run) is None


def test_runs_follow_the_trainer_defaults() -> None:
    from hula_service.learn.dqn import ENV_STEPS, DQNConfig

    runs = ms.build_runs(ms.MiniGridSuite.make())
    assert [(r.algo, r.seed, r.call_cost) for r in runs] == [
        ("hula", 0, None),
        ("hula", 1, None),
        ("hula", 2, None),
        *[("penalty", 0, c) for c in ms.PENALTY_COSTS],
    ]
    assert runs[0].config == DQNConfig(env=runs[0].config.env, seed=0)  # the env defaults
    assert runs[0].config.steps == ENV_STEPS and runs[0].config.episodes is None
    assert runs[3].config.call_cost == 0.02 and runs[3].config.algo == "penalty"
    spec = runs[0].config.env
    assert spec is not None and spec.actions == (0, 1, 2) and spec.slip == 0.2
    assert len({r.key for r in runs}) == len(runs)
    quick = ms.MiniGridSuite.make(quick=True)
    assert (quick.seeds, quick.train_episodes, quick.eval_episodes) == (
        ms.QUICK_SEEDS,
        ms.QUICK_TRAIN_EPISODES,
        ms.QUICK_EVAL_EPISODES,
    )
    assert ms.build_runs(quick)[0].key != runs[0].key


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["--suite", "minigrid", "--worlds", "trap"],
            "--worlds does not apply to --suite minigrid",
        ),
        (["--suite", "minigrid", "--dqn-episodes", "5"], "--dqn-episodes does not apply"),
        (["--suite", "minigrid", "--backend", "ray"], "--backend does not apply"),
        (["--envs", "MiniGrid-LavaGapS7-v0"], "--envs does not apply to --suite paper"),
        (["--eval-episodes", "3"], "--eval-episodes does not apply to --suite paper"),
        (["--suite", "minigrid", "--envs", "MiniGrid-Empty-5x5-v0"], "unknown environment"),
        (["--suite", "minigrid", "--envs", ","], "at least one environment"),
    ],
)
def test_option_errors_are_one_line(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert rcli.main(["--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hula reproduce: error:") and message in err[0]
    assert not (tmp_path / "minigrid").exists()


def test_missing_minigrid_is_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "minigrid", None)  # find_spec: not installed
    assert rcli.main(["--suite", "minigrid", "--out", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'hula-service[minigrid]'" in err[0]


def _same_run(a: Any, b: Any) -> None:
    assert (a.rule, a.budget, a.seed, a.trace) == (b.rule, b.budget, b.seed, b.trace)
    for name in ("returns", "calls", "steps", "success"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


@pytest.mark.slow
def test_a_pool_of_evaluations_gives_the_serial_results(tmp_path: Path) -> None:
    pytest.importorskip("minigrid")
    spec = lavagap(max_episode_steps=20)
    hula = [str(env_policy(spec=spec, seed=s).save(tmp_path / f"h{s}")) for s in (0, 1)]
    pen = [str(env_policy(spec=spec, algo="penalty").save(tmp_path / "p"))]
    suite = ms.MiniGridSuite.make(seeds=2, eval_episodes=4)
    tasks = ms.eval_tasks(suite, suite.envs[0], hula, pen)
    assert [t.algo for t in tasks] == ["hula", "hula", "penalty"] and tasks[2].episodes == 8
    serial = ms.evaluate_all(tasks, jobs=1, progress=False)
    pooled = ms.evaluate_all(tasks, jobs=2, progress=False)
    assert len(serial) == len(pooled) == len(tasks)
    for a, b in zip(serial, pooled, strict=True):
        if isinstance(a, dict):
            assert isinstance(b, dict) and without_timings(a) == without_timings(b)
            continue
        assert isinstance(a, ms.HulaEval) and isinstance(b, ms.HulaEval)
        for row_a, row_b in zip(a.matched, b.matched, strict=True):
            assert set(row_a) == set(row_b) == set(ms.RULES)
            for kind in ms.RULES:
                _same_run(row_a[kind], row_b[kind])
        _same_run(a.curve[0], b.curve[0])
        for pt_a, pt_b in zip(a.curve[1], b.curve[1], strict=True):
            for kind in ms.RULES:
                _same_run(pt_a[kind], pt_b[kind])
    env = suite.envs[0]
    assert without_timings(ms.assemble_env(suite, env, tasks, pooled)) == without_timings(
        ms.assemble_env(suite, env, tasks, serial)
    )


@pytest.mark.slow
def test_a_workers_error_comes_back_as_a_value_error(tmp_path: Path) -> None:
    tasks = [
        ms.EvalTask("MiniGrid-LavaGapS7-v0", "penalty", str(tmp_path / f"missing{i}"), 2)
        for i in range(2)
    ]
    with pytest.raises(ValueError, match="missing"):
        ms.evaluate_all(tasks, jobs=2, progress=False)


def test_the_section_survives_a_paper_report_and_a_lone_marker(tmp_path: Path) -> None:
    from hula_service.reproduce import report as paper

    path = tmp_path / "report.md"
    path.write_text("# Paper\n\nold text\n", encoding="utf-8")
    assert ms.update_report(path, "## MiniGrid\n\nfirst\n")
    assert ms.update_report(path, "## MiniGrid\n\nsecond\n")  # replaced, not added
    text = path.read_text(encoding="utf-8")
    assert text.count(ms.SECTION_BEGIN) == 1 and "second" in text and "first" not in text
    assert text.startswith("# Paper\n\nold text\n")
    # a paper rerun rewrites its own part and keeps the section at the end
    rerun = paper.with_added_section(path, "# Paper\n\nnew text\n")
    assert rerun.startswith("# Paper\n\nnew text\n") and "old text" not in rerun
    assert rerun.count(ms.SECTION_BEGIN) == 1 and "second" in rerun
    assert paper.with_added_section(tmp_path / "none.md", "# Paper\n") == "# Paper\n"
    # a begin marker whose end was lost: the section runs to the end, and is replaced whole
    path.write_text(f"# Paper\n\n{ms.SECTION_BEGIN}\n## MiniGrid\n\nstale\n", encoding="utf-8")
    assert ms.update_report(path, "## MiniGrid\n\nfresh\n")
    text = path.read_text(encoding="utf-8")
    assert "stale" not in text and "fresh" in text and text.startswith("# Paper\n")
    assert text.count(ms.SECTION_BEGIN) == 1 and text.count(ms.SECTION_END) == 1


def test_the_verdict_reads_the_paired_difference_against_the_q_gap() -> None:
    def est(m: tuple[float, float, float]) -> dict[str, Any]:
        return {"mean_return": dict(zip(("low", "mean", "high"), m, strict=True))}

    def row(h: tuple[float, float, float], d: tuple[float, float, float]) -> dict[str, Any]:
        return {
            "hula": est(h),
            "random": est((0.0, 0.1, 0.2)),
            "qgap": est((0.92, 0.93, 0.94)),
            "hula_minus_qgap": est(d),
        }

    v = ms.verdict(row((0.90, 0.92, 0.94), (-0.003, -0.001, 0.001)))
    assert v["vs_qgap"] == (
        "HULA level with the Q-gap (HULA - Q-gap -0.0010 [-0.0030, +0.0010], paired by episode: "
        "0 is inside)"
    )
    assert v["vs_random"] == "HULA above random asking (intervals apart)"
    v = ms.verdict(row((0.95, 0.96, 0.97), (0.01, 0.02, 0.03)))
    assert v["vs_qgap"].startswith("HULA above the Q-gap (HULA - Q-gap +0.0200")
    v = ms.verdict(row((0.15, 0.16, 0.17), (-0.03, -0.02, -0.01)))
    assert v["vs_qgap"].startswith("HULA below the Q-gap")
    assert v["vs_random"] == "HULA and random asking not separated (intervals overlap)"


def test_an_evaluation_is_keyed_by_what_it_depends_on(tmp_path: Path) -> None:
    suite = ms.MiniGridSuite.make(seeds=2, train_episodes=5)
    runs = ms.build_runs(suite)
    tasks = ms.plan_evaluations(suite, runs, tmp_path)
    assert [t.run_key for t in tasks] == [r.key for r in runs]
    assert len({t.key for t in tasks}) == len(tasks)
    assert all(t.key.startswith(f"{t.run_key}-eval-") for t in tasks)
    moved = ms.plan_evaluations(suite, runs, tmp_path / "elsewhere")
    assert [t.key for t in moved] == [t.key for t in tasks]  # not where the policy lies
    for other in (
        replace(suite, eval_episodes=7),
        replace(suite, calibration_episodes=3),
        replace(suite, at_calls=(1.0,)),
        replace(suite, fractions=(0.1,)),
    ):
        assert ms.plan_evaluations(other, runs, tmp_path)[0].key != tasks[0].key
    retrained = ms.build_runs(replace(suite, train_episodes=6))
    assert ms.plan_evaluations(suite, retrained, tmp_path)[0].key != tasks[0].key
    assert ms.load_eval(tmp_path, tasks[0]) is None


def test_a_stored_evaluation_reads_back_every_episode(tmp_path: Path) -> None:
    from hula_service.evaluate.env_deployment import AskRule, Run

    def run(kind: str, value: float | None, seed: int = 0) -> Run:
        rng = np.random.default_rng(seed)
        return Run(
            rule=AskRule(kind, value),
            budget=None,
            seed=0,
            returns=rng.random(5) / 3,
            calls=rng.integers(0, 4, 5),
            steps=rng.integers(1, 9, 5),
            success=rng.random(5) > 0.5,
            seconds=0.1 + seed,
        )

    row = {"hula": run("hula", -np.inf), "random": run("random", 0.3, 1), "qgap": run("qgap", 0.2)}
    result = ms.HulaEval(matched=[row], curve=(run("never", None, 2), [row, row]))
    task = ms.EvalTask("MiniGrid-LavaGapS7-v0", "hula", "p", 5, 2, (1.0,), (0.1, 1.0), "k")
    stored = ms.store_eval(tmp_path, task, result)
    assert ms.load_eval(tmp_path, task) == stored
    back = ms.eval_result(task, stored)
    assert isinstance(back, ms.HulaEval)
    _same_run(back.curve[0], result.curve[0])
    for got, want in zip([*back.matched, *back.curve[1]], [row, row, row], strict=True):
        for kind in ms.RULES:
            _same_run(got[kind], want[kind])
            assert got[kind].rule == want[kind].rule and got[kind].seconds == want[kind].seconds
    point = {"policy": "old/place", "call_cost": 0.05, "mean_return": {"mean": 0.5}}
    pen = ms.EvalTask("MiniGrid-LavaGapS7-v0", "penalty", "new/place", 10, run_key="k2")
    assert ms.eval_result(pen, ms.store_eval(None, pen, point)) == {**point, "policy": "new/place"}
    assert not (tmp_path / f"{pen.key}.json").exists()  # no root: not stored
