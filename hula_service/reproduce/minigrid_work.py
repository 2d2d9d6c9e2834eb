"""The MiniGrid suite's work, one run at a time in whatever process runs it.

:func:`train_one` trains a :class:`~hula_service.reproduce.minigrid_plan.TrainRun` and stores
it in ``DIR/minigrid/runs/<key>/`` (the policy artifact and ``run.json``; a temporary folder,
renamed when complete, so an interrupted suite loses nothing that had finished).
:func:`evaluate_one` evaluates one trained policy
(:class:`~hula_service.reproduce.minigrid_plan.EvalTask`): a HULA one's runs at matched calls
(:func:`~hula_service.reproduce.minigrid.matched_runs`) and its deployment curve runs
(:func:`curve_runs`), a penalty one's point. Its result, every episode of every run, is stored
as ``DIR/minigrid/evals/<key>.json`` (:func:`eval_record`, read back by :func:`load_eval`), so
that a rerun pools the same episodes without running them again.

Training and evaluating build the environments: they import minigrid.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from hula_service import __version__
from hula_service.evaluate.env_deployment import AskRule, EnvEvaluator, Run
from hula_service.reproduce.minigrid import (
    MatchedRuns,
    load_env_policy,
    matched_runs,
    penalty_point,
)
from hula_service.reproduce.minigrid_plan import (
    EVAL_FORMAT,
    POLICY_DIR,
    RUN_FILE,
    RUN_FORMAT,
    EvalTask,
    TrainRun,
)
from hula_service.reproduce.runner import atomic_write, clean_json, dumps, read_record

# --- training ------------------------------------------------------------------------------


def load_run(root: Path, run: TrainRun) -> dict[str, Any] | None:
    """The stored ``run.json`` of ``run``, or ``None`` when it is not complete."""
    folder = root / run.key
    try:
        record = json.loads((folder / RUN_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("key") != run.key:
        return None
    if record.get("config") != run.config_json() or not (folder / POLICY_DIR).is_dir():
        return None
    return record


def train_one(run: TrainRun, root: str) -> dict[str, Any]:
    """Train ``run`` and store it under ``root/<key>`` (a temporary folder, then a rename)."""
    from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

    from hula_service.learn.actor_critic import ContinuousConfig, train_continuous
    from hula_service.learn.dqn import train_env

    base = Path(root)
    base.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with threadpool_limits(limits=1, user_api="blas"):
        if isinstance(run.config, ContinuousConfig):  # the continuous suite's runs
            policy: Any = train_continuous(run.config, progress=False)
        else:
            policy = train_env(run.config, progress=False)
    wall = time.perf_counter() - start
    record = clean_json(
        {
            "format": RUN_FORMAT,
            "key": run.key,
            "package_version": __version__,
            "env": run.env_id,
            "algo": run.algo,
            "seed": run.seed,
            "call_cost": run.call_cost,
            "config": run.config_json(),
            "train_s": wall,
            "training": dict(policy.stats),
        }
    )
    tmp = Path(tempfile.mkdtemp(dir=base, prefix=f".{run.key}."))
    try:
        policy.save(tmp / POLICY_DIR)
        atomic_write(tmp / RUN_FILE, dumps(record))
        target = base / run.key
        if target.exists():  # an incomplete leftover (a complete one is never retrained)
            shutil.rmtree(target)
        os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dict(record)


# --- evaluation ----------------------------------------------------------------------------


CurveRuns = tuple[Run, list[dict[str, Run]]]
"""One policy's curve runs: its greedy run (no trace) and, per fraction, each rule's run."""


def curve_runs(
    path: str, *, fractions: Sequence[float], episodes: int, calibration: int
) -> CurveRuns:
    """The deployment curve of the HULA policy at ``path``.

    A greedy run (recorded) over ``episodes``; at each fraction ``f``, HULA's and the Q-gap's
    thresholds at the ``1 - f`` quantile of its variances and Q-gaps, random asking matched to
    HULA's calls; each rule run over the same ``episodes`` seeds.
    """
    points: list[dict[str, Run]] = []
    ev = EnvEvaluator(load_env_policy(path))
    try:
        g = ev.run(AskRule("never"), episodes=episodes, record=True)
        values = {
            "hula": np.asarray(g.trace.variance if g.trace else [], dtype=np.float64),
            "qgap": np.asarray(g.trace.gap if g.trace else [], dtype=np.float64),
        }
        for f in fractions:
            point: dict[str, Run] = {}
            for kind in ("hula", "qgap"):
                v = values[kind]
                t = -np.inf if f >= 1.0 or v.size == 0 else float(np.quantile(v, 1.0 - f))
                point[kind] = ev.run(AskRule(kind, t), episodes=episodes)
            made = point["hula"]
            want = float(made.calls.mean())
            p = ev.matched_random(
                want,
                start_p=want / max(float(made.steps.mean()), 1.0),
                episodes=min(calibration, episodes),
                seed=0,
                budget=None,
            )
            point["random"] = ev.run(AskRule("random", p), episodes=episodes)
            points.append(point)
    finally:
        ev.close()
    return replace(g, trace=None), points


@dataclass(frozen=True)
class HulaEval:
    matched: MatchedRuns
    curve: CurveRuns


def evaluate_one(task: EvalTask) -> HulaEval | dict[str, Any]:
    """Evaluate one policy (one BLAS thread, as a training): a :class:`HulaEval` of its runs,
    or a penalty policy's point (:func:`~hula_service.reproduce.minigrid.penalty_point`)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        if task.algo == "penalty":
            return penalty_point(task.path, episodes=task.episodes)
        e, cal = task.episodes, task.calibration
        return HulaEval(
            matched=matched_runs(task.path, task.at_calls, episodes=e, calibration=cal),
            curve=curve_runs(task.path, fractions=task.fractions, episodes=e, calibration=cal),
        )


def evaluate_in_worker(task: EvalTask) -> HulaEval | dict[str, Any]:
    try:
        return evaluate_one(task)
    except ValueError as exc:  # a plain one: any subclass comes back to the parent intact
        raise ValueError(str(exc)) from None


# --- the stored evaluations ----------------------------------------------------------------


def _number(x: float | None) -> float | str | None:
    """A float as JSON takes it: a non-finite one (an ``-inf`` threshold) as its text."""
    return x if x is None or math.isfinite(x) else repr(float(x))


def run_json(run: Run) -> dict[str, Any]:
    """Every episode of ``run`` (a run without a trace), exactly: :func:`run_from_json`."""
    if run.trace is not None:
        raise ValueError("a stored run keeps no trace")
    return {
        "rule": run.rule.kind,
        "value": _number(run.rule.value),
        "budget": run.budget,
        "seed": run.seed,
        "returns": [float(v) for v in run.returns],
        "calls": [int(v) for v in run.calls],
        "steps": [int(v) for v in run.steps],
        "success": [bool(v) for v in run.success],
        "seconds": run.seconds,
    }


def run_from_json(data: dict[str, Any]) -> Run:
    value = data["value"]
    return Run(
        rule=AskRule(data["rule"], None if value is None else float(value)),
        budget=data["budget"],
        seed=int(data["seed"]),
        returns=np.asarray(data["returns"], dtype=np.float64),
        calls=np.asarray(data["calls"], dtype=np.int64),
        steps=np.asarray(data["steps"], dtype=np.int64),
        success=np.asarray(data["success"], dtype=np.bool_),
        seconds=float(data["seconds"]),
    )


def _rows_json(rows: Sequence[dict[str, Run]]) -> list[dict[str, Any]]:
    return [{kind: run_json(r) for kind, r in row.items()} for row in rows]


def _rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, Run]]:
    return [{kind: run_from_json(r) for kind, r in row.items()} for row in rows]


def eval_record(task: EvalTask, result: HulaEval | dict[str, Any]) -> dict[str, Any]:
    """What is stored of an evaluation: its key and spec, and its result as plain JSON."""
    if isinstance(result, HulaEval):
        greedy, points = result.curve
        body: dict[str, Any] = {
            "matched": _rows_json(result.matched),
            "curve": {"no_expert": run_json(greedy), "points": _rows_json(points)},
        }
    else:
        body = {"point": result}
    record: dict[str, Any] = clean_json(
        {
            "format": EVAL_FORMAT,
            "key": task.key,
            "package_version": __version__,
            "spec": task.spec(),
            **body,
        }
    )
    return record


def eval_result(task: EvalTask, record: dict[str, Any]) -> HulaEval | dict[str, Any]:
    """The result an evaluation's record holds (:func:`eval_record`); a penalty point names
    the policy where it lies now."""
    if "point" in record:
        return {**record["point"], "policy": task.path}
    curve = record["curve"]
    return HulaEval(
        matched=_rows(record["matched"]),
        curve=(run_from_json(curve["no_expert"]), _rows(curve["points"])),
    )


def eval_path(root: Path, task: EvalTask) -> Path:
    return root / f"{task.key}.json"


def load_eval(root: Path, task: EvalTask) -> dict[str, Any] | None:
    """The stored record of ``task``'s evaluation, or ``None`` when there is none (or another)."""
    return read_record(eval_path(root, task), task.key, EVAL_FORMAT, task.spec())


def store_eval(
    root: Path | None, task: EvalTask, result: HulaEval | dict[str, Any]
) -> dict[str, Any]:
    """Store ``task``'s evaluation under ``root`` (atomically; nowhere when ``None``) and return
    its record as stored: a computed result and a stored one read the same."""
    record = eval_record(task, result)  # every episode: on one line, not one a line
    data = (
        json.dumps(record, separators=(",", ":"), sort_keys=True, allow_nan=False) + "\n"
    ).encode()
    if root is not None:
        atomic_write(eval_path(root, task), data)
    stored: dict[str, Any] = json.loads(data)
    return stored
