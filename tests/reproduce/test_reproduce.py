"""``hula reproduce`` end to end on a tiny configuration: files, numbers, caching, backends."""

from __future__ import annotations

import argparse
import json
import multiprocessing
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from hula_service import __version__
from hula_service.cli import reproduce as rcli
from hula_service.evaluate import analysis, exact
from hula_service.evaluate.deployment import hula_rule, penalty_rule
from hula_service.evaluate.exact import deploy_many
from hula_service.policies.artifact import load_policy
from hula_service.reproduce import runner
from hula_service.reproduce.core import reproduce
from hula_service.reproduce.plan import ReproductionSettings, Task, build_tasks
from hula_service.reproduce.reference import PAPER_TABLE1

TINY = ReproductionSettings(
    seeds=2,
    penalties={"trap": (-3.0, -25.0), "shortcut": (-10.0, -25.0), "partial": (-3.0, 1.0)},
    tabular_episodes=4_000,
    dqn_episodes=40,
    top_ns=(0, 1, 5, 10, 30),
    random_ps=(0.0, 0.5),
    budget_caps=(0, 1, 3),
    mc_episodes=400,
)
FIGURES = {
    "variance_trap.png", "variance_shortcut.png", "variance_partial.png",
    "curves_trap.png", "curves_shortcut.png", "curves_partial.png",
    "rollouts_shortcut.png",
}  # fmt: skip


def _strict_json(path: Path) -> Any:
    def no_constants(name: str) -> None:
        raise AssertionError(f"{path.name} holds {name}")

    return json.loads(path.read_text(), parse_constant=no_constants)


def _policy(out: Path, record: dict[str, Any]) -> Any:
    return load_policy(out / "runs" / record["key"] / "policy")


@pytest.fixture(scope="module")
def local_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("reproduce") / "local"
    result = reproduce(TINY, out, backend="local", jobs=2, progress=False, log=lambda _: None)
    assert result.ok, result.runs.failed
    return out


@pytest.fixture(scope="module")
def results(local_run: Path) -> dict[str, Any]:
    data: dict[str, Any] = _strict_json(local_run / "results.json")
    return data


# --- the files ------------------------------------------------------------------------------


@pytest.mark.slow
def test_writes_every_file(local_run: Path, results: dict[str, Any]) -> None:
    assert {p.name for p in (local_run / "figures").iterdir()} == FIGURES
    import matplotlib.image

    for name in FIGURES:
        img = matplotlib.image.imread(local_run / "figures" / name)
        assert img.shape[0] > 400 and img.shape[1] > 600, name
        assert float(np.std(img)) > 0.05, f"{name} is blank"
    tasks = build_tasks(TINY)
    assert len(results["runs"]) == len(tasks) == 3 * (2 + 2 * 2)
    for task in tasks:
        folder = local_run / "runs" / task.key
        assert (folder / "record.json").is_file()
        assert (folder / "policy" / "policy.json").is_file()
        assert (folder / "policy" / "weights.safetensors").is_file()
    leftovers = [p for p in local_run.rglob("*") if p.name.endswith(".tmp")]
    assert leftovers == []
    timings = _strict_json(local_run / "timings.json")
    assert timings["runs_computed"] == len(tasks) and timings["runs_cached"] == 0
    assert all(t["train_s"] >= 0 and t["cpu_s"] > 0 for t in timings["runs"].values())


@pytest.mark.slow
def test_results_record_settings_and_version(results: dict[str, Any]) -> None:
    assert results["package_version"] == __version__
    assert results["settings"]["seeds"] == 2
    assert results["settings"]["penalties"]["trap"] == [-3.0, -25.0]
    text = json.dumps(results)
    assert "wall" not in text and '_s"' not in text  # timings live in timings.json only
    for run in results["runs"]:
        spec = run["spec"]
        assert spec["config"]["seed"] == spec["seed"]
        if spec["algo"] == "penalty":
            assert spec["config"]["call_cost"] == -spec["penalty"]
        if spec["learner"] == "tabular" and spec["algo"] == "penalty":
            assert (spec["config"]["eps_start"], spec["config"]["eps_end"]) == (0.6, 0.07)


# --- the numbers ----------------------------------------------------------------------------


def _runs(results: dict[str, Any], world: str, algo: str) -> list[dict[str, Any]]:
    runs = [r for r in results["runs"] if r["spec"]["world"] == world and r["spec"]["algo"] == algo]
    return sorted(runs, key=lambda r: (r["spec"]["penalty"] or 0, r["spec"]["seed"]))


@pytest.mark.parametrize("world", ["trap", "shortcut", "partial"])
@pytest.mark.slow
def test_table1_matches_the_policies(local_run: Path, results: dict[str, Any], world: str) -> None:
    t1 = results["worlds"][world]["table1"]
    hula = _runs(results, world, "hula")
    for key in ("top5", "top10"):
        assert t1[key]["paper"] == PAPER_TABLE1[world][key]
        values = [r["hula"]["agreement"][key]["overlap"] for r in hula]
        assert t1[key]["values"] == values
        assert t1[key]["mean"] == pytest.approx(np.mean(values))
        assert all(0.0 <= v <= 1.0 for v in values)
    for run in hula:  # recomputed from the saved artifact with the project's own analysis
        with threadpool_limits(
            limits=1, user_api="blas"
        ):  # as the runs did: the same bits from a DQN policy
            fresh = analysis.agreement(_policy(local_run, run))
        assert run["hula"]["agreement"]["top5"]["overlap"] == fresh["top5"]["overlap"]
        assert run["hula"]["agreement"]["top10"]["overlap"] == fresh["top10"]["overlap"]
        assert run["hula"]["agreement"]["spearman"] == pytest.approx(fresh["spearman"], abs=1e-8)


@pytest.mark.slow
def test_hula_curve_is_the_exact_deployment(local_run: Path, results: dict[str, Any]) -> None:
    for world in ("trap", "partial"):
        for run in _runs(results, world, "hula"):
            policy = _policy(local_run, run)
            horizon = policy.world.max_episode_steps
            assert run["spec"]["analysis"]["horizon"] == horizon
            for point in run["hula"]["curves"]["hula"]:
                with threadpool_limits(limits=1, user_api="blas"):
                    rule = hula_rule(policy, top_states=point["n"])
                want = exact.deployment(
                    policy.world, exact.move_probs(policy.world, rule.moves), rule.ask,
                    budget=None, horizon=horizon,
                )  # fmt: skip
                assert point["mean_return"] == pytest.approx(want.mean_return, abs=1e-7)
                assert point["mean_calls"] == pytest.approx(want.mean_calls, abs=1e-7)
                assert point["success_rate"] == pytest.approx(want.success_rate, abs=1e-9)
            assert run["hula"]["curves"]["hula"][0]["mean_calls"] == 0.0


@pytest.mark.slow
def test_calling_everywhere_is_the_experts_return(results: dict[str, Any]) -> None:
    """With every state in the ask set the expert walks each start's shortest safe path."""
    from hula_envs.world import load_world

    world = load_world("trap")
    d = world.goal_distance[world.start_states].astype(float)
    want_return = float(np.mean(98.0 - 2.0 * (d - 1)))
    for run in _runs(results, "trap", "hula"):
        for curve in ("hula", "oracle", "qgap", "random_states"):
            everywhere = run["hula"]["curves"][curve][-1]
            assert everywhere["n"] == len(world.free_states)
            assert everywhere["success_rate"] == pytest.approx(1.0)
            assert everywhere["mean_calls"] == pytest.approx(float(d.mean()))
            assert everywhere["mean_return"] == pytest.approx(want_return)
        p1 = run["hula"]["curves"]["random_p"][-1]
        assert p1["p"] == 0.5 and p1["mean_calls"] > 0.0


@pytest.mark.slow
def test_penalty_points_and_caps(local_run: Path, results: dict[str, Any]) -> None:
    for world in ("shortcut", "partial"):
        for run in _runs(results, world, "penalty"):
            policy = _policy(local_run, run)
            assert policy.algo == "penalty"
            rule = penalty_rule(policy)
            horizon = run["spec"]["analysis"]["horizon"]
            probs = exact.move_probs(policy.world, rule.moves)
            want = exact.deployment(policy.world, probs, rule.ask, budget=None, horizon=horizon)
            point = run["penalty"]["point"]
            assert point["mean_return"] == pytest.approx(want.mean_return, abs=1e-7)
            assert point["mean_calls"] == pytest.approx(want.mean_calls, abs=1e-7)
            assert point["call_states"] == len(rule.called_states())
            for cap in run["penalty"]["capped"]:
                got = exact.deployment(
                    policy.world, probs, rule.ask, budget=cap["budget"], horizon=horizon
                )
                assert cap["mean_return"] == pytest.approx(got.mean_return, abs=1e-7)
                assert cap["mean_calls"] <= cap["budget"] + 1e-9
            assert run["penalty"]["capped"][0]["mean_calls"] == 0.0
            # Training calls are counted, and are the artifact's own count.
            assert run["training"]["expert_calls"] == policy.stats["expert_calls"] > 0
        if world == "partial":
            assert run["penalty"]["authors_horizon"]["horizon"] == 30


@pytest.mark.slow
def test_no_expert_calls_in_hula_training(results: dict[str, Any]) -> None:
    for world, summary in results["worlds"].items():
        assert summary["training_expert_calls"]["hula"] == [0, 0], world
        pen = [r["training"]["expert_calls"] for r in _runs(results, world, "penalty")]
        assert summary["training_expert_calls"]["penalty_total"] == sum(pen)


@pytest.mark.slow
def test_curves_are_mean_and_t_interval_over_seeds(results: dict[str, Any]) -> None:
    curves = results["worlds"]["shortcut"]["curves"]
    hula = _runs(results, "shortcut", "hula")
    point = next(p for p in curves["hula"] if p["n"] == 5)
    per_seed = [next(q for q in r["hula"]["curves"]["hula"] if q["n"] == 5) for r in hula]
    x = np.array([q["mean_return"] for q in per_seed])
    assert point["return"]["mean"] == pytest.approx(x.mean())
    assert point["return"]["std"] == pytest.approx(x.std(ddof=1), abs=1e-6)
    # Two seeds are too few for an interval (aggregate.MIN_SEEDS): the mean alone.
    assert point["return"]["n"] == 2
    assert point["return"]["low"] is None and point["return"]["high"] is None
    assert point["calls"]["mean"] == pytest.approx(np.mean([q["mean_calls"] for q in per_seed]))
    pen = {p["penalty"]: p for p in curves["penalty"]}
    assert set(pen) == {-10.0, -25.0}
    runs = [r for r in _runs(results, "shortcut", "penalty") if r["spec"]["penalty"] == -25.0]
    want = np.mean([r["penalty"]["point"]["mean_calls"] for r in runs])
    assert pen[-25.0]["calls"]["mean"] == pytest.approx(want)
    for rule in ("hula", "oracle", "qgap", "random_states", "random_p", "penalty"):
        assert rule in results["worlds"]["shortcut"]["at_calls"]


@pytest.mark.slow
def test_monte_carlo_agrees_with_exact(results: dict[str, Any]) -> None:
    for world, summary in results["worlds"].items():
        mc = summary["monte_carlo_check"]
        assert mc["points"] > 0 and mc["episodes_per_point"] == 400
        assert mc["return_covered"] >= 0.6, world
    run = _runs(results, "trap", "hula")[0]
    for p in run["hula"]["curves"]["hula"]:
        if "mc" in p:
            est = p["mc"]["mean_return"]
            width = est["high"] - est["low"]
            assert abs(est["mean"] - p["mean_return"]) < 2.5 * width


def test_batched_solver_equals_exact() -> None:
    from hula_envs.world import load_world

    world = load_world("shortcut")
    rng = np.random.default_rng(5)
    moves = rng.integers(0, 4, (6, world.n_states))
    ask = rng.random((6, world.n_states)) * (rng.random((6, world.n_states)) < 0.4)
    got = deploy_many(world, moves, ask, horizon=60, budget=3)
    for r in range(6):
        for b in range(4):
            want = exact.deployment(
                world, exact.move_probs(world, moves[r]), ask[r], budget=b, horizon=60
            )
            assert got.mean_return[r, b] == pytest.approx(want.mean_return, abs=1e-9)
            assert got.mean_calls[r, b] == pytest.approx(want.mean_calls, abs=1e-9)
            assert got.success_rate[r, b] == pytest.approx(want.success_rate, abs=1e-12)
    with pytest.raises(ValueError, match="probabilities"):
        deploy_many(world, moves, ask + 1.0, horizon=5)


@pytest.mark.slow
def test_report_shows_the_numbers(local_run: Path, results: dict[str, Any]) -> None:
    report = (local_run / "report.md").read_text()
    for name in FIGURES:
        assert f"(figures/{name})" in report
    t1 = results["worlds"]["trap"]["table1"]
    row = next(line for line in report.splitlines() if line.startswith("| top-5, ours |"))
    assert f"{t1['top5']['mean']:.2f}" in row
    assert "| top-5, paper | 0.8 | 0.2 | 0.8 |" in report
    assert "| top-10, paper | 0.8 | 0.6 | 0.7 |" in report
    # Two seeds: means only, and no claim about the paper's values from them.
    assert "**2 seeds are too few for an interval**" in report
    worlds = ("trap", "shortcut", "partial")  # the report's column order
    means = [f"{results['worlds'][w]['table1']['top5']['mean']:.2f}" for w in worlds]
    assert row == "| top-5, ours | " + " | ".join(means) + " |"
    assert "±" not in report.split("## Comparison")[0]
    assert "inside our interval" not in report and "outside our interval" not in report
    assert "too few for an interval, so no comparison" in report
    for topic in ("Slip semantics", "corrected second-moment", "Discounted ground truth"):
        assert topic in report
    ro = results["rollouts"]
    assert ro["world"] == "shortcut" and ro["penalty_c"] == -10.0
    for agent in ("hula", "penalty"):
        path = ro[agent]["path"]
        assert path[0] == ro[agent]["start"] and len(path) == ro[agent]["steps"] + 1
        assert all(cell in path for cell in ro[agent]["calls"])
    assert ro["hula"]["start"] == ro["penalty"]["start"]
    assert len(ro["hula"]["calls"]) <= ro["hula"]["budget"]


# --- caching, interruption, failures ----------------------------------------------------------


@pytest.mark.slow
def test_rerun_reuses_every_run_and_gives_the_same_results(local_run: Path) -> None:
    before = (local_run / "results.json").read_bytes()
    again = reproduce(TINY, local_run, jobs=2, progress=False, log=lambda _: None)
    assert again.runs.computed == [] and len(again.runs.cached) == len(build_tasks(TINY))
    assert (local_run / "results.json").read_bytes() == before


@pytest.mark.slow
def test_resume_after_a_crash_redoes_only_what_was_unfinished(
    local_run: Path, tmp_path: Path
) -> None:
    """Records gone (and a stray temporary file) as a crash leaves them; rerun in-process."""
    out = tmp_path / "resumed"
    shutil.copytree(local_run, out)
    tasks = build_tasks(TINY)
    lost = [t for t in tasks if t.seed == 1 and t.penalty in (None, -25.0, 1.0)]
    for t in lost:
        (out / "runs" / t.key / "record.json").unlink()
    (out / "runs" / lost[0].key / ".record.json.x1y2.tmp").write_text('{"half": ')
    no_policy = next(t for t in tasks if t.seed == 0 and t.algo == "penalty")
    shutil.rmtree(out / "runs" / no_policy.key / "policy")
    (out / "results.json").unlink()
    again = reproduce(TINY, out, jobs=1, progress=False, figures=False, log=lambda _: None)
    assert sorted(again.runs.computed) == sorted(t.key for t in [*lost, no_policy])
    # Retrained in this process instead of a pool worker: the same bytes.
    assert (out / "results.json").read_bytes() == (local_run / "results.json").read_bytes()


def _flaky(fail: set[str], exc: type[BaseException]) -> Any:
    real = runner.execute

    def execute(spec: dict[str, Any]) -> dict[str, Any]:
        if Task.from_spec(spec).key in fail:
            raise exc("injected")
        return real(spec)

    return execute


SMALL = ReproductionSettings(
    seeds=1, worlds=("trap",), penalties={"trap": (-3.0, -10.0)}, tabular_episodes=2000
)


def test_failed_runs_are_reported_and_the_rest_kept(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    tasks = build_tasks(SMALL)
    bad = {tasks[1].key}
    monkeypatch.setattr(runner, "execute", _flaky(bad, RuntimeError))
    args = _parse(["--out", str(tmp_path), "--worlds", "trap", "--seeds", "1", "--episodes",
                   "2000", "--jobs", "1", "--quiet", "--no-figures"])  # fmt: skip
    args_settings = rcli.settings_from_args(args)
    assert build_tasks(args_settings)[1].key == tasks[1].key
    assert rcli.cmd_reproduce(args) == rcli.EXIT_FAILED_RUNS
    assert "failed" in capsys.readouterr().err
    assert not (tmp_path / "results.json").exists()
    assert (tmp_path / "runs" / tasks[0].key / "record.json").is_file()
    monkeypatch.undo()
    assert rcli.cmd_reproduce(args) == 0
    shown = capsys.readouterr().out
    assert "1 seed is too few for an interval: means only" in shown
    trap = next(line for line in shown.splitlines() if line.startswith("  trap "))
    assert "top-5 " in trap and "[" not in trap  # the mean, no interval
    assert json.loads((tmp_path / "timings.json").read_text())["runs_computed"] == 1


def test_ctrl_c_keeps_finished_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    tasks = build_tasks(SMALL)
    monkeypatch.setattr(runner, "execute", _flaky({tasks[2].key}, KeyboardInterrupt))
    with pytest.raises(KeyboardInterrupt):
        reproduce(SMALL, tmp_path, jobs=1, progress=False, log=lambda _: None)
    done = {p.parent.name for p in tmp_path.glob("runs/*/record.json")}
    assert done == {tasks[0].key, tasks[1].key}
    assert [p for p in tmp_path.rglob("*.tmp")] == []


def _stalling_execute(spec: dict[str, Any]) -> dict[str, Any]:
    """In a pool worker (spawn imports it from here): the first run is real, the third (next on
    the first run's worker) fails after a second, the others hang until stopped."""
    task = Task.from_spec(spec)
    keys = [t.key for t in build_tasks(FOUR)]
    if task.key == keys[0]:
        return runner.execute(spec)
    time.sleep(1.0 if task.key == keys[2] else 600.0)
    raise RuntimeError("injected")


FOUR = ReproductionSettings(
    seeds=1, worlds=("trap",), penalties={"trap": (-3.0, -10.0, -25.0)}, tabular_episodes=2000
)


@pytest.mark.slow
def test_ctrl_c_in_a_pool_stops_its_workers_and_keeps_finished_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    tasks = build_tasks(FOUR)
    assert len(tasks) == 4 and all(t.learner != "dqn" for t in tasks)  # kept in this order
    monkeypatch.setattr(runner, "execute", _stalling_execute)
    before = set(multiprocessing.active_children())

    def log(msg: str) -> None:  # Ctrl-C as the failure of the third run is reported
        if "failed" in msg:
            raise KeyboardInterrupt

    start = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        runner.run_tasks(tasks, tmp_path, jobs=2, progress=False, log=log)
    assert time.perf_counter() - start < 120  # the hanging runs were stopped, not awaited
    done = {p.parent.name for p in tmp_path.glob("runs/*/record.json")}
    assert done == {tasks[0].key}
    assert [p for p in tmp_path.rglob("*.tmp")] == []
    deadline = time.monotonic() + 10
    while set(multiprocessing.active_children()) - before and time.monotonic() < deadline:
        time.sleep(0.1)
    assert set(multiprocessing.active_children()) - before == set()


# --- the command line -------------------------------------------------------------------------


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="hula")
    sub = parser.add_subparsers(dest="command", required=True)
    rcli.add_parser(sub)
    return parser.parse_args(["reproduce", *argv])


def test_cli_parses_into_settings() -> None:
    quick = _parse(["--quick", "--out", "x"])
    assert quick.func is rcli.cmd_reproduce
    s = rcli.settings_from_args(quick)
    assert (s.quick, s.seeds, s.dqn_episodes, s.tabular_episodes) == (True, 2, 600, None)
    assert s.worlds == ("trap", "shortcut", "partial")
    full = rcli.settings_from_args(_parse(["--out", "x", "--seeds", "3", "--worlds", "partial"]))
    assert (full.seeds, full.dqn_episodes, full.worlds) == (3, None, ("partial",))
    assert len(build_tasks(full)) == 3 * (1 + 8)
    both = rcli.settings_from_args(
        _parse(["--out", "x", "--quick", "--episodes", "900", "--dqn-episodes", "70"])
    )
    assert (both.tabular_episodes, both.dqn_episodes) == (900, 70)
    partial = next(t for t in build_tasks(both) if t.world == "partial")
    trap = next(t for t in build_tasks(both) if t.world == "trap")
    assert (partial.config["episodes"], trap.config["episodes"]) == (70, 900)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--worlds", "moon"], "unknown world 'moon'"),
        (["--worlds", "trap,trap"], "once"),
        (["--ray-address", "auto"], "--backend ray"),
    ],
)
def test_cli_user_errors_are_one_line(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(ValueError, match=message):
        rcli.cmd_reproduce(_parse(["--out", str(tmp_path), *argv]))
    assert rcli.main(["--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hula reproduce: error:") and message in err[0]


def test_cli_bad_numbers_exit_2(tmp_path: Path) -> None:
    for argv in (["--seeds", "0"], ["--jobs", "x"], ["--backend", "spark"]):
        with pytest.raises(SystemExit) as info:
            rcli.main(["--out", str(tmp_path), *argv])
        assert info.value.code == 2


def test_module_entry_point() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "hula_service", "reproduce", "--help"],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 0 and "--backend" in done.stdout and "--quick" in done.stdout


def test_main_cli_registers_reproduce() -> None:
    from hula_service.cli import commands as cli

    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    if "reproduce" not in sub.choices:
        pytest.skip("hula_service/cli.py does not register `reproduce` yet")
    args = parser.parse_args(["reproduce", "--out", "x", "--quick"])
    assert args.func is rcli.cmd_reproduce


# --- Ray --------------------------------------------------------------------------------------


@pytest.mark.slow
def test_ray_backend_gives_the_same_results(local_run: Path, tmp_path: Path) -> None:
    reason = "Ray is not installed (pip install 'hula-service[ray]')"
    ray = pytest.importorskip("ray", reason=reason)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        out = tmp_path / "ray"
        result = reproduce(TINY, out, backend="ray", progress=False, log=lambda _: None)
        assert result.ok, result.runs.failed
        assert len(result.runs.computed) == len(build_tasks(TINY))
        assert ray.is_initialized()  # a cluster it did not start is left running
    finally:
        ray.shutdown()
    assert (out / "results.json").read_bytes() == (local_run / "results.json").read_bytes()
    assert {p.name for p in (out / "figures").iterdir()} == FIGURES


def test_ray_missing_is_a_clear_error(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    import importlib

    real = importlib.import_module

    def no_ray(name: str, *args: Any) -> Any:
        if name == "ray":
            raise ImportError("No module named 'ray'")
        return real(name, *args)

    monkeypatch.setattr(importlib, "import_module", no_ray)
    with pytest.raises(ValueError, match=r"pip install 'hula-service\[ray\]'"):
        reproduce(SMALL, tmp_path, backend="ray", progress=False, log=lambda _: None)


def test_the_committed_reproduction_still_matches_the_plan_run_for_run() -> None:
    """Settings added for environments (unset for the worlds) leave the runs' keys as they
    were, so docs/reproduction compares with (and resumes) a new run."""
    from hula_service.reproduce.plan import ReproductionSettings, build_tasks

    committed = Path(__file__).resolve().parents[2] / "docs" / "reproduction" / "results.json"
    keys = {run["key"] for run in json.loads(committed.read_text())["runs"]}
    tasks = build_tasks(ReproductionSettings())
    assert {t.key for t in tasks} == keys
    dqn = [t for t in tasks if t.learner == "dqn"]
    assert dqn and all("env" not in t.config and "expert" not in t.config for t in dqn)
