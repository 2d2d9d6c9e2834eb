"""The reproduction end to end: plan the runs, execute them, aggregate, draw and report."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hula_service import __version__
from hula_service.evaluate.deployment import hula_rule, penalty_rule
from hula_service.evaluate.montecarlo import rollout, start_cell
from hula_service.policies.artifact import load_world_policy
from hula_service.reproduce.aggregate import summarize
from hula_service.reproduce.plan import Backend, ReproductionSettings, Task, build_tasks
from hula_service.reproduce.runner import (
    POLICY_DIR,
    RunSummary,
    atomic_write,
    clean_json,
    dumps,
    run_dir,
    run_tasks,
)

RESULTS_FORMAT = 1
SIG_DIGITS = 10
"""Floats in results.json keep this many significant digits."""

ROLLOUT_WORLD = "shortcut"
ROLLOUT_HULA_CALLS = 20
"""HULA's rollout calls the expert in its 20 highest-variance states..."""
ROLLOUT_BUDGET = 5
"""...at most 5 times an episode."""
ROLLOUT_PENALTY = -10.0
"""The penalty agent shown (the closest swept one when -10 is not swept)."""


@dataclass
class Reproduction:
    out: Path
    results: dict[str, Any] | None
    runs: RunSummary
    files: list[Path]
    wall_s: float

    @property
    def ok(self) -> bool:
        return not self.runs.failed and self.results is not None


def round_floats(obj: Any, digits: int = SIG_DIGITS) -> Any:
    if isinstance(obj, float):
        return float(f"{obj:.{digits}g}")
    if isinstance(obj, dict):
        return {k: round_floats(v, digits) for k, v in obj.items()}
    if isinstance(obj, list):
        return [round_floats(v, digits) for v in obj]
    return obj


def _pick(
    tasks: list[Task], world: str, algo: str, seed: int, penalty: float | None = None
) -> Task | None:
    for t in tasks:
        if (t.world, t.algo, t.seed) == (world, algo, seed) and (
            penalty is None or t.penalty == penalty
        ):
            return t
    return None


def make_rollouts(
    out: Path, tasks: list[Task], settings: ReproductionSettings
) -> dict[str, Any] | None:
    """One seeded episode each of HULA and the penalty agent (seed 0) in the shortcut world."""
    if ROLLOUT_WORLD not in settings.worlds:
        return None
    costs = settings.penalties[ROLLOUT_WORLD]
    cost = min(costs, key=lambda c: (abs(c - ROLLOUT_PENALTY), c))
    hula_task = _pick(tasks, ROLLOUT_WORLD, "hula", 0)
    pen_task = _pick(tasks, ROLLOUT_WORLD, "penalty", 0, float(cost))
    if hula_task is None or pen_task is None:
        return None
    hula = load_world_policy(run_dir(out, hula_task) / POLICY_DIR)
    pen = load_world_policy(run_dir(out, pen_task) / POLICY_DIR)
    world = hula.world
    horizon = int(hula_task.analysis["horizon"])
    start = start_cell(world, seed=0)
    h_rule = hula_rule(hula, top_states=ROLLOUT_HULA_CALLS)
    p_rule = penalty_rule(pen)
    h = rollout(world, h_rule, budget=ROLLOUT_BUDGET, horizon=horizon, seed=0, start=start)
    p = rollout(pen.world, p_rule, budget=None, horizon=horizon, seed=0, start=start)
    h["agent"] = (
        f"HULA (seed 0): asks in its top {ROLLOUT_HULA_CALLS} variance states, "
        f"budget {ROLLOUT_BUDGET}"
    )
    p["agent"] = f"penalty agent (seed 0, c={cost:g}): asks where its call action is greedy"
    h["ask_states"] = [int(s) for s in h_rule.called_states()]
    p["ask_states"] = [int(s) for s in p_rule.called_states()]
    return {"world": ROLLOUT_WORLD, "hula": h, "penalty": p, "penalty_c": cost}


def _figures(
    out: Path,
    results: dict[str, Any],
    tasks: list[Task],
    records: dict[str, dict[str, Any]],
    settings: ReproductionSettings,
) -> list[Path]:
    from hula_service.reproduce import figures

    folder = out / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    made: list[Path] = []
    for world, summary in results["worlds"].items():
        first = min(
            (t for t in tasks if t.world == world and t.algo == "hula"), key=lambda t: t.seed
        )
        path = folder / f"variance_{world}.png"
        figures.variance_figure(world, records[first.key], path)
        made.append(path)
        path = folder / f"curves_{world}.png"
        figures.curves_figure(world, summary, settings.seeds, path)
        made.append(path)
    if results.get("rollouts"):
        path = folder / f"rollouts_{ROLLOUT_WORLD}.png"
        figures.rollout_figure(ROLLOUT_WORLD, results["rollouts"], path)
        made.append(path)
    return made


def reproduce(
    settings: ReproductionSettings,
    out: str | Path,
    *,
    backend: Backend = "local",
    jobs: int | None = None,
    ray_address: str | None = None,
    progress: bool = True,
    figures: bool = True,
    log: Callable[[str], None] | None = None,
) -> Reproduction:
    """Run (or reuse) every run of ``settings`` in ``out``; write results, figures and report."""
    say = log or (lambda msg: print(msg, file=sys.stderr))
    start = time.perf_counter()
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    tasks = build_tasks(settings)
    runs = run_tasks(
        tasks, root, backend=backend, jobs=jobs, ray_address=ray_address, progress=progress, log=say
    )
    files: list[Path] = []
    results: dict[str, Any] | None = None
    if not runs.failed:
        results = {
            "format": RESULTS_FORMAT,
            "package_version": __version__,
            "settings": settings.as_dict(),
            "worlds": summarize(tasks, runs.records),
            "rollouts": make_rollouts(root, tasks, settings),
            "runs": [runs.records[t.key] for t in sorted(tasks, key=lambda t: t.key)],
        }
        results = round_floats(clean_json(results))
        atomic_write(root / "results.json", dumps(results))
        files.append(root / "results.json")
        if figures:
            files += _figures(root, results, tasks, runs.records, settings)
        from hula_service.reproduce.report import write_report

        files.append(write_report(root, results, figures=figures))
    wall = time.perf_counter() - start
    timings = {
        "wall_s": wall,
        "backend": backend,
        "jobs": jobs,
        "runs_total": len(tasks),
        "runs_computed": len(runs.computed),
        "runs_cached": len(runs.cached),
        "runs_failed": runs.failed,
        "compute_s_this_time": sum(
            runs.timings[k].get("train_s", 0.0) + runs.timings[k].get("analysis_s", 0.0)
            for k in runs.computed
        ),
        "runs": {t.key: runs.timings.get(t.key, {}) for t in tasks},
    }
    atomic_write(root / "timings.json", dumps(clean_json(timings)))
    files.append(root / "timings.json")
    return Reproduction(out=root, results=results, runs=runs, files=files, wall_s=wall)
