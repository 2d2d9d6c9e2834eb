"""``hula reproduce --suite minigrid``: train HULA and the penalty baseline on MiniGrid, compare.

The suite runs through the pipeline of the paper's experiments: a plan of keyed runs
(:mod:`.minigrid_plan`: the trainings, then one evaluation per trained policy), each found
stored or run by :func:`~hula_service.reproduce.runner.cache_or_run` in the one worker pool
(:func:`~hula_service.reproduce.runner.locally`: this process for ``jobs`` 1, else a pool of
``jobs`` spawned workers), the work of a run in :mod:`.minigrid_work`, the aggregation over
seeds in :mod:`.minigrid_aggregate` and the figure and report in :mod:`.minigrid_report`.

Trainings are stored in ``DIR/minigrid/runs/<key>/`` (the policy artifact and ``run.json``),
evaluations in ``DIR/minigrid/evals/<key>.json`` (every episode of every run): a rerun, or one
after an interruption, loads what is stored and runs the rest. Each HULA policy is evaluated
at matched calls (:func:`~hula_service.reproduce.minigrid.matched_runs`: HULA vs random asking
vs the Q-gap) and along a deployment curve, each penalty policy at its own calls; the runs are
pooled over the seeds afterwards, so the numbers do not depend on ``jobs``. Writes
``DIR/minigrid.json``, ``DIR/minigrid.md``, ``DIR/figures/minigrid_<env>.png`` and, when a
paper reproduction's ``DIR/report.md`` is there, a MiniGrid section in it (between markers,
replaced on a rerun).

Training and evaluating build the environments: they import minigrid (``pip install
'hula-service[minigrid]'``).
"""

from __future__ import annotations

import re
import sys
import time
from collections.abc import Callable, Generator, Sequence
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from hula_service import __version__
from hula_service.reproduce.minigrid import RULES
from hula_service.reproduce.minigrid_aggregate import assemble_env, pool_curve, verdict
from hula_service.reproduce.minigrid_plan import (
    CURVE_FRACTIONS,
    PENALTY_COSTS,
    POLICY_DIR,
    QUICK_EVAL_EPISODES,
    QUICK_SEEDS,
    QUICK_TRAIN_EPISODES,
    RUN_FILE,
    RUN_FORMAT,
    EvalTask,
    MiniGridSuite,
    TrainRun,
    build_runs,
    eval_tasks,
    evals_root,
    parse_envs,
    plan_evaluations,
    require_minigrid,
    runs_root,
)
from hula_service.reproduce.minigrid_report import draw_figure, markdown, update_report
from hula_service.reproduce.minigrid_work import (
    HulaEval,
    eval_result,
    evaluate_in_worker,
    load_eval,
    load_run,
    store_eval,
    train_one,
)
from hula_service.reproduce.report import SECTION_BEGIN, SECTION_END
from hula_service.reproduce.runner import (
    RunSummary,
    atomic_write,
    cache_or_run,
    clean_json,
    dumps,
    locally,
    worker_pool,
)

__all__ = [
    "CURVE_FRACTIONS",
    "PENALTY_COSTS",
    "POLICY_DIR",
    "QUICK_EVAL_EPISODES",
    "QUICK_SEEDS",
    "QUICK_TRAIN_EPISODES",
    "RULES",
    "RUN_FILE",
    "SECTION_BEGIN",
    "SECTION_END",
    "EvalTask",
    "HulaEval",
    "MiniGridSuite",
    "SuiteResult",
    "TrainRun",
    "assemble_env",
    "build_runs",
    "eval_result",
    "eval_tasks",
    "evals_root",
    "evaluate_all",
    "evaluate_env",
    "evaluate_in_worker",
    "load_eval",
    "load_run",
    "parse_envs",
    "plan_evaluations",
    "pool_curve",
    "run_suite",
    "runs_root",
    "store_eval",
    "train_all",
    "train_one",
    "update_report",
    "verdict",
    "worker_pool",
]

T = TypeVar("T")
R = TypeVar("R")

Trained = RunSummary
"""The training runs' records by key, and which were computed, cached or failed."""


def _say(log: Callable[[str], None] | None) -> Callable[[str], None]:
    return log or (lambda msg: print(msg, file=sys.stderr))


def train_all(
    runs: Sequence[TrainRun],
    root: Path,
    *,
    jobs: int = 1,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> Trained:
    """Train every run not yet stored under ``root``; failures are collected, not raised
    (:func:`~hula_service.reproduce.runner.cache_or_run`)."""
    return cache_or_run(
        runs,
        lambda run: load_run(root, run),
        lambda todo: locally(train_one, todo, lambda run: (run, str(root)), jobs),
        name="reproduce minigrid",
        progress=progress,
        say=_say(log),
    )


def _first_error_raised(
    stream: Generator[tuple[T, R | None, BaseException | None], None, None],
) -> Generator[tuple[T, R | None, BaseException | None], None, None]:
    """``stream``'s outcomes until its first error, raised (closing it stops its pool)."""
    with closing(stream):
        for item, result, error in stream:
            if error is not None:
                raise error
            yield item, result, None


def evaluate_all(
    tasks: Sequence[EvalTask],
    *,
    jobs: int = 1,
    progress: bool = True,
    root: Path | None = None,
    log: Callable[[str], None] | None = None,
    episodes: int | None = None,
) -> list[HulaEval | dict[str, Any]]:
    """Each task's result, in order: the one stored under ``root`` (none where ``None``), else
    evaluated in this process (``jobs`` 1) or in a pool of ``jobs`` spawned workers, and stored.
    The first error (a worker's ``ValueError`` as one) stops them all."""
    note = "" if episodes is None else f" ({episodes} episodes a rule)"
    summary = cache_or_run(
        tasks,
        lambda task: None if root is None else load_eval(root, task),
        lambda todo: _first_error_raised(locally(evaluate_in_worker, todo, lambda t: (t,), jobs)),
        name="reproduce minigrid",
        note=note,
        keep=lambda task, result: store_eval(root, task, result),
        progress=progress,
        unit="evaluation",
        say=_say(log) if log is not None or root is not None else (lambda _: None),
    )
    return [eval_result(t, summary.records[t.key]) for t in tasks]


def evaluate_env(
    suite: MiniGridSuite,
    env_id: str,
    hula: Sequence[str],
    penalty: Sequence[str],
    *,
    jobs: int = 1,
    progress: bool = False,
) -> dict[str, Any]:
    tasks = eval_tasks(suite, env_id, hula, penalty)
    return assemble_env(suite, env_id, tasks, evaluate_all(tasks, jobs=jobs, progress=progress))


@dataclass
class SuiteResult:
    out: Path
    result: dict[str, Any] | None
    trained: Trained
    wall_s: float


def run_suite(
    suite: MiniGridSuite,
    out: str | Path,
    *,
    jobs: int = 1,
    progress: bool = True,
    figures: bool = True,
    log: Callable[[str], None] | None = None,
) -> SuiteResult:
    """Train (or reuse) every run of ``suite`` in ``out``, evaluate, draw and report."""
    require_minigrid()
    say = log or (lambda msg: print(msg, file=sys.stderr))
    start = time.perf_counter()
    root = Path(out)
    runs = build_runs(suite)
    trained = train_all(runs, runs_root(root), jobs=jobs, progress=progress, log=say)
    if trained.failed:
        return SuiteResult(root, None, trained, time.perf_counter() - start)
    tasks = plan_evaluations(suite, runs, root)
    results = evaluate_all(
        tasks,
        jobs=jobs,
        progress=progress,
        root=evals_root(root),
        log=say,
        episodes=suite.eval_episodes,
    )
    envs: dict[str, Any] = {}
    for env_id in suite.envs:
        r = assemble_env(suite, env_id, tasks, results)
        for row in r["matched"]:
            row["verdict"] = verdict(row)
        for p in r["penalty"]:
            p["policy"] = str(Path(p["policy"]).relative_to(root))
        if figures:
            name = re.sub(r"[^A-Za-z0-9]+", "_", env_id)
            path = draw_figure(r, root / "figures" / f"minigrid_{name}.png", seeds=suite.seeds)
            r["figure"] = str(path.relative_to(root))
        envs[env_id] = r
    result: dict[str, Any] = clean_json(
        {
            "format": RUN_FORMAT,
            "package_version": __version__,
            "settings": suite.as_dict(),
            "envs": envs,
            "runs": [
                {
                    "key": r.key,
                    "env": r.env_id,
                    "algo": r.algo,
                    "seed": r.seed,
                    "call_cost": r.call_cost,
                    "train_s": trained.records[r.key].get("train_s"),
                    "training_expert_calls": trained.records[r.key]
                    .get("training", {})
                    .get("expert_calls"),
                    "cached": r.key in trained.cached,
                }
                for r in runs
            ],
            "wall_s": time.perf_counter() - start,
        }
    )
    atomic_write(root / "minigrid.json", dumps(result))
    section = markdown(result)
    atomic_write(root / "minigrid.md", section.encode("utf-8"))
    update_report(root / "report.md", section)
    return SuiteResult(root, result, trained, time.perf_counter() - start)
