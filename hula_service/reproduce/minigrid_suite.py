"""``hula reproduce --suite minigrid``: train HULA and the penalty baseline on MiniGrid, compare.

For each environment of the suite: DQN HULA at seeds ``0..N-1`` and the DQN penalty baseline at
each call cost of :data:`PENALTY_COSTS` (seed 0), every other training setting
:class:`~hula_service.learn.dqn.DQNConfig`'s default. Each training run is stored in
``DIR/minigrid/runs/<key>/`` (the policy artifact and ``run.json``); its key hashes the run's
config and the package version, and a stored run is loaded instead of trained again. A run is
written into a temporary folder and renamed when complete, so an interrupted suite loses nothing
that had finished.

Then :func:`~hula_service.reproduce.minigrid.matched` (HULA vs random asking vs the Q-gap at
matched mean calls, pooled over the seeds), :func:`~hula_service.reproduce.minigrid.penalties`,
and a deployment curve pooled over the seeds (the episodes of each rule at each fraction of
asked steps, :func:`~hula_service.evaluate.env_deployment.pool_runs`). Each policy is evaluated
in a task of its own (:func:`evaluate_all`: a HULA one's matched runs and curve runs, a penalty
one's point), in a pool of ``jobs`` workers like the trainings, and the tasks' runs are pooled over
the seeds here: the numbers do not depend on ``jobs``. Writes
``DIR/minigrid.json``, ``DIR/minigrid.md``, ``DIR/figures/minigrid_<env>.png`` and, when a
paper reproduction's ``DIR/report.md`` is there, a MiniGrid section in it (between markers,
replaced on a rerun).

Training and evaluating build the environments: they import minigrid (``pip install
'hula-service[minigrid]'``).
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import re
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Generator, Sequence
from contextlib import closing
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from hula_envs.envspec import EnvSpec, WrapperSpec
from hula_service import __version__
from hula_service.evaluate.curves import interval_text
from hula_service.evaluate.env_deployment import (
    DEFAULT_FRACTIONS,
    AskRule,
    EnvEvaluator,
    Run,
    pool_runs,
)
from hula_service.learn.dqn import DQNConfig
from hula_service.progress import progress_bar
from hula_service.reproduce.minigrid import RULES as RULES
from hula_service.reproduce.minigrid import (
    MatchedRuns,
    load_env_policy,
    matched_runs,
    penalty_point,
    pool_matched,
)
from hula_service.reproduce.report import SECTION_BEGIN, SECTION_END, added_section
from hula_service.reproduce.runner import (
    RunSummary,
    atomic_write,
    cache_or_run,
    clean_json,
    dumps,
    pooled,
    serially,
)
from hula_service.reproduce.runner import worker_pool as worker_pool

ENVS: tuple[str, ...] = ("MiniGrid-LavaGapS7-v0", "MiniGrid-LavaCrossingS9N1-v0")
"""The environments the suite knows."""
DEFAULT_ENVS: tuple[str, ...] = ("MiniGrid-LavaGapS7-v0",)
PENALTY_COSTS: tuple[float, ...] = (0.02, 0.05, 0.2)
"""Call costs of the DQN penalty baseline (seed 0 each)."""
PENALTY_SEED = 0
AT_CALLS: tuple[float, ...] = (1.0, 2.0)
"""Targets of mean calls per episode of the matched comparison."""
WRAPPERS: tuple[WrapperSpec, ...] = (WrapperSpec("minigrid.wrappers:ImgObsWrapper"),)
ACTIONS: tuple[int, ...] = (0, 1, 2)
"""MiniGrid's left, right and forward."""
SLIP = 0.2

FULL_SEEDS = 3
QUICK_SEEDS = 2
QUICK_TRAIN_EPISODES = 600
EVAL_EPISODES = 500
"""Scored episodes per HULA policy and rule (1500 pooled over 3 seeds)."""
QUICK_EVAL_EPISODES = 60
CALIBRATION_EPISODES = 500
QUICK_CALIBRATION_EPISODES = 40
CURVE_FRACTIONS: tuple[float, ...] = DEFAULT_FRACTIONS
"""Fractions of the greedy run's steps whose variance (Q-gap) is above each curve threshold."""

RUN_FILE = "run.json"
POLICY_DIR = "policy"
RUN_FORMAT = 1
"""Bump when what a run stores changes: every stored run is then trained again."""
INSTALL_HINT = "pip install 'hula-service[minigrid]'"


def require_minigrid() -> None:
    if importlib.util.find_spec("minigrid") is None:
        raise ValueError(
            f"the minigrid suite needs minigrid, which is not installed: {INSTALL_HINT}"
        )


def env_spec(env_id: str) -> EnvSpec:
    return EnvSpec(id=env_id, wrappers=WRAPPERS, actions=ACTIONS, slip=SLIP)


def parse_envs(text: str) -> tuple[str, ...]:
    envs = tuple(e.strip() for e in text.split(",") if e.strip())
    if not envs:
        raise ValueError("--envs: give at least one environment")
    return envs


@dataclass(frozen=True)
class MiniGridSuite:
    """What the suite trains and how it evaluates; ``None`` episodes: the trainer's default."""

    envs: tuple[str, ...] = DEFAULT_ENVS
    seeds: int = FULL_SEEDS
    quick: bool = False
    train_episodes: int | None = None
    eval_episodes: int = EVAL_EPISODES
    calibration_episodes: int = CALIBRATION_EPISODES
    penalty_costs: tuple[float, ...] = PENALTY_COSTS
    at_calls: tuple[float, ...] = AT_CALLS
    fractions: tuple[float, ...] = CURVE_FRACTIONS

    def __post_init__(self) -> None:
        if not self.envs:
            raise ValueError("give at least one environment")
        unknown = [e for e in self.envs if e not in ENVS]
        if unknown:
            raise ValueError(f"unknown environment {unknown[0]!r}: choose from {', '.join(ENVS)}")
        if len(set(self.envs)) != len(self.envs):
            raise ValueError("each environment may be given once")
        for name in ("seeds", "eval_episodes", "calibration_episodes"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.train_episodes is not None and (
            not isinstance(self.train_episodes, int) or self.train_episodes < 1
        ):
            raise ValueError(
                f"train_episodes must be a positive integer, got {self.train_episodes!r}"
            )

    @classmethod
    def make(
        cls,
        *,
        quick: bool = False,
        envs: Sequence[str] | None = None,
        seeds: int | None = None,
        train_episodes: int | None = None,
        eval_episodes: int | None = None,
    ) -> MiniGridSuite:
        """The suite, full or quick, with the given overrides."""
        evals = (
            eval_episodes
            if eval_episodes is not None
            else (QUICK_EVAL_EPISODES if quick else EVAL_EPISODES)
        )
        cal = QUICK_CALIBRATION_EPISODES if quick else CALIBRATION_EPISODES
        return cls(
            envs=tuple(envs) if envs else DEFAULT_ENVS,
            seeds=seeds if seeds is not None else (QUICK_SEEDS if quick else FULL_SEEDS),
            quick=quick,
            train_episodes=train_episodes
            if train_episodes is not None
            else (QUICK_TRAIN_EPISODES if quick else None),
            eval_episodes=evals,
            calibration_episodes=min(cal, evals),
        )

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        for k, v in out.items():
            if isinstance(v, tuple):
                out[k] = list(v)
        return out


# --- the training runs ---------------------------------------------------------------------


@dataclass(frozen=True)
class TrainRun:
    """One training: its environment, algorithm, seed and call cost, and the full config."""

    env_id: str
    algo: Literal["hula", "penalty"]
    seed: int
    call_cost: float | None
    config: DQNConfig = field(repr=False)

    def config_json(self) -> dict[str, Any]:
        out = asdict(self.config)
        out["env"] = self.config.env.to_json() if self.config.env is not None else None
        data: dict[str, Any] = json.loads(json.dumps(out, allow_nan=False))
        return data

    @property
    def key(self) -> str:
        blob = json.dumps(
            {"config": self.config_json(), "package_version": __version__, "format": RUN_FORMAT},
            sort_keys=True,
            allow_nan=False,
        )
        digest = hashlib.sha256(blob.encode()).hexdigest()[:12]
        short = re.sub(r"[^A-Za-z0-9]+", "", self.env_id.removeprefix("MiniGrid-"))
        cost = "" if self.call_cost is None else f"{self.call_cost:g}"
        return f"{short}-{self.algo}{cost}-s{self.seed}-{digest}"

    @property
    def label(self) -> str:
        cost = "" if self.call_cost is None else f" c={self.call_cost:g}"
        return f"{self.env_id} {self.algo}{cost} seed {self.seed}"


def build_runs(suite: MiniGridSuite) -> list[TrainRun]:
    runs: list[TrainRun] = []
    extra: dict[str, Any] = {}
    if suite.train_episodes is not None:
        extra["episodes"] = suite.train_episodes
    for env_id in suite.envs:
        spec = env_spec(env_id)
        for seed in range(suite.seeds):
            config = DQNConfig(env=spec, algo="hula", seed=seed, **extra)
            runs.append(TrainRun(env_id, "hula", seed, None, config))
        for c in suite.penalty_costs:
            config = DQNConfig(
                env=spec, algo="penalty", call_cost=float(c), seed=PENALTY_SEED, **extra
            )
            runs.append(TrainRun(env_id, "penalty", PENALTY_SEED, float(c), config))
    return runs


def runs_root(out: Path) -> Path:
    return out / "minigrid" / "runs"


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

    from hula_service.learn.dqn import train_env

    base = Path(root)
    base.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with threadpool_limits(limits=1, user_api="blas"):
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


Trained = RunSummary
"""The training runs' records by key, and which were computed, cached or failed."""
Trainings = tuple[TrainRun, dict[str, Any] | None, BaseException | None]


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

    def execute_all(todo: list[TrainRun]) -> Generator[Trainings, None, None]:
        def args(run: TrainRun) -> tuple[TrainRun, str]:
            return run, str(root)

        if jobs <= 1 or len(todo) <= 1:
            return serially(train_one, todo, args)
        return pooled(train_one, todo, args, min(jobs, len(todo)))

    return cache_or_run(
        runs,
        lambda run: load_run(root, run),
        execute_all,
        name="reproduce minigrid",
        progress=progress,
        say=log or (lambda msg: print(msg, file=sys.stderr)),
    )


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


def pool_curve(per_policy: Sequence[CurveRuns], fractions: Sequence[float]) -> dict[str, Any]:
    """Each point of the curves (:func:`curve_runs`, one per policy) pooled over the policies
    (:func:`pool_runs`), and the greedy runs pooled."""
    curves = {
        kind: [
            {**pool_runs([points[i][kind] for _, points in per_policy]), "fraction": f}
            for i, f in enumerate(fractions)
        ]
        for kind in RULES
    }
    return {"no_expert": pool_runs([g for g, _ in per_policy]), "curves": curves}


def pooled_curve(
    paths: Sequence[str], *, fractions: Sequence[float], episodes: int, calibration: int
) -> dict[str, Any]:
    """The deployment curve of each HULA policy (:func:`curve_runs`), each point pooled over
    the policies (:func:`pool_curve`)."""
    per_policy = [
        curve_runs(path, fractions=fractions, episodes=episodes, calibration=calibration)
        for path in paths
    ]
    return pool_curve(per_policy, fractions)


@dataclass(frozen=True)
class EvalTask:
    """The evaluation of one policy: a HULA one (its matched runs at each of ``at_calls`` and
    its curve runs) or a penalty one (its own calls over ``episodes``)."""

    env_id: str
    algo: Literal["hula", "penalty"]
    path: str
    episodes: int
    calibration: int = 0
    at_calls: tuple[float, ...] = ()
    fractions: tuple[float, ...] = ()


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


def _evaluate_in_worker(task: EvalTask) -> HulaEval | dict[str, Any]:
    try:
        return evaluate_one(task)
    except ValueError as exc:  # a plain one: any subclass comes back to the parent intact
        raise ValueError(str(exc)) from None


def eval_tasks(
    suite: MiniGridSuite, env_id: str, hula: Sequence[str], penalty: Sequence[str]
) -> list[EvalTask]:
    """One task per HULA policy, then one per penalty policy (``episodes`` x the HULA ones)."""
    e, cal = suite.eval_episodes, suite.calibration_episodes
    return [
        *(
            EvalTask(env_id, "hula", path, e, cal, tuple(suite.at_calls), tuple(suite.fractions))
            for path in hula
        ),
        *(EvalTask(env_id, "penalty", path, e * len(hula)) for path in penalty),
    ]


def evaluate_all(
    tasks: Sequence[EvalTask], *, jobs: int = 1, progress: bool = True
) -> list[HulaEval | dict[str, Any]]:
    """Each task's result, in order: in this process (``jobs`` 1) or in a pool of ``jobs``
    spawned workers; the first error (a worker's ``ValueError`` as one) stops them all."""
    results: list[HulaEval | dict[str, Any] | None] = [None] * len(tasks)
    with progress_bar(total=len(tasks), desc="evaluations", enabled=progress, unit="policy") as bar:
        if jobs <= 1 or len(tasks) <= 1:
            for i, task in enumerate(tasks):
                results[i] = evaluate_one(task)
                bar.update(1)
        else:
            jobs = min(jobs, len(tasks))
            indexed = list(enumerate(tasks))
            with closing(pooled(_evaluate_in_worker, indexed, lambda it: (it[1],), jobs)) as ran:
                for (i, _), result, error in ran:
                    if error is not None:
                        raise error  # the worker's error; closing the pool stops the others
                    results[i] = result
                    bar.update(1)
    return [r for r in results if r is not None]


def assemble_env(
    suite: MiniGridSuite,
    env_id: str,
    tasks: Sequence[EvalTask],
    results: Sequence[HulaEval | dict[str, Any]],
) -> dict[str, Any]:
    """The result of ``env_id`` from its tasks' results: each rule pooled over the seeds."""
    hula = [
        r
        for t, r in zip(tasks, results, strict=True)
        if t.env_id == env_id and isinstance(r, HulaEval)
    ]
    pen = [
        r for t, r in zip(tasks, results, strict=True) if t.env_id == env_id and isinstance(r, dict)
    ]
    return {
        "env": env_id,
        "matched": pool_matched([h.matched for h in hula], suite.at_calls),
        "penalty": pen,
        "curve": pool_curve([h.curve for h in hula], suite.fractions),
    }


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


def verdict(row: dict[str, Any]) -> dict[str, str]:
    """HULA against random asking (their intervals apart or not) and against the Q-gap (the
    interval of the return difference, paired by episode: above, below, or level where it
    holds 0)."""
    h, r = (row[k]["mean_return"] for k in ("hula", "random"))
    if h["low"] > r["high"]:
        vs_random = "HULA above random asking (intervals apart)"
    elif h["high"] < r["low"]:
        vs_random = "HULA below random asking (intervals apart)"
    else:
        vs_random = "HULA and random asking not separated (intervals overlap)"
    d = row["hula_minus_qgap"]["mean_return"]
    said = f"HULA - Q-gap {interval_text(d, '+.4f')}, paired by episode"
    if d["low"] > 0:
        vs_qgap = f"HULA above the Q-gap ({said})"
    elif d["high"] < 0:
        vs_qgap = f"HULA below the Q-gap ({said})"
    else:
        vs_qgap = f"HULA level with the Q-gap ({said}: 0 is inside)"
    return {"vs_random": vs_random, "vs_qgap": vs_qgap}


# --- figure and report ---------------------------------------------------------------------


def draw_figure(env_result: dict[str, Any], path: Path, *, seeds: int) -> Path:
    """Mean return against mean calls: HULA, random and Q-gap curves (95% intervals), the
    penalty agents labelled with their cost, the greedy point at 0 calls."""
    from hula_service.evaluate.curves import plot_deployment

    curve = env_result["curve"]
    return plot_deployment(
        {rule: curve["curves"][rule] for rule in RULES},
        path,
        title=f"{env_result['env']}: {seeds} seeds pooled, 95% intervals",
        baseline=curve["no_expert"]["mean_return"],
        baseline_at_zero=True,
        labelled=[(p, f"c={p['call_cost']:g}") for p in env_result["penalty"]],
        labelled_name="penalty agent (seed 0)",
        figsize=(6.4, 4.4),
    )


def markdown(result: dict[str, Any]) -> str:
    """The report section of a suite's result (``minigrid.json``)."""
    s = result["settings"]
    lines = [
        "## MiniGrid",
        "",
        f"DQN HULA at {s['seeds']} seeds and the DQN penalty baseline (seed {PENALTY_SEED}) per "
        f"environment; training episodes: {s['train_episodes'] or 'the trainer default'}; "
        f"{s['eval_episodes']} evaluation episodes per policy and rule (pooled over the seeds), "
        f"{s['calibration_episodes']} to match calls. Intervals are 95%.",
        "",
    ]
    if s["quick"]:
        lines += [
            "**Quick mode:** its few seeds and short training and evaluation cannot support the "
            "comparison; run without `--quick` for numbers to read.",
            "",
        ]
    for env_id, r in result["envs"].items():
        lines += [
            f"### {env_id}",
            "",
            "| mean calls | HULA | random | Q-gap | HULA - Q-gap, paired |",
            "|---|---|---|---|---|",
        ]
        for row in r["matched"]:
            cells = [
                f"{interval_text(row[k]['mean_return'])} ({row[k]['mean_calls']['mean']:.2f})"
                for k in RULES
            ]
            cells.append(interval_text(row["hula_minus_qgap"]["mean_return"], "+.4f"))
            lines.append(f"| {row['target_calls']:g} | " + " | ".join(cells) + " |")
        lines += [
            "",
            "Cells: mean return [95% interval] (mean calls per episode at deployment); the "
            "intervals are over the pooled episodes, as if independent. The last column is "
            "HULA's return less the Q-gap's, episode by episode (both rules run the same "
            "episode seeds), with its 95% interval.",
            "",
        ]
        for row in r["matched"]:
            if all("per_run" in row[k] for k in RULES):
                seeds = "; ".join(
                    f"{k} " + " / ".join(f"{x['mean_return']:.3f}" for x in row[k]["per_run"])
                    for k in RULES
                )
                n = row["target_calls"]
                lines.append(f"- per trained seed at {n:g} call{'' if n == 1 else 's'}: {seeds}")
        lines += [
            "",
            "| penalty cost | return | calls at deployment | calls in training |",
            "|---|---|---|---|",
        ]
        for p in r["penalty"]:
            lines.append(
                f"| {p['call_cost']:g} | {interval_text(p['mean_return'])} | "
                f"{p['mean_calls']['mean']:.2f} | {p['training_calls']} |"
            )
        lines.append("")
        for row in r["matched"]:
            v = row["verdict"]
            n = row["target_calls"]
            lines.append(
                f"- at {n:g} call{'' if n == 1 else 's'}: {v['vs_random']}; {v['vs_qgap']}."
            )
        if r.get("figure"):
            lines += ["", f"![{env_id}: mean return against mean calls]({r['figure']})"]
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def update_report(report: Path, section: str) -> bool:
    """Put ``section`` between the markers in ``report`` (replacing one that is there)."""
    if not report.is_file():
        return False
    text = report.read_text(encoding="utf-8")
    block = f"{SECTION_BEGIN}\n{section.rstrip()}\n{SECTION_END}\n"
    old = added_section(text)
    if old:
        at = text.find(old.rstrip("\n"))
        text = text[:at] + block + text[at + len(old.rstrip("\n")) :].lstrip("\n")
    else:
        text = text.rstrip("\n") + "\n\n" + block
    atomic_write(report, text.encode("utf-8"))
    return True


# --- end to end ----------------------------------------------------------------------------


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
    folder = runs_root(root)
    tasks: list[EvalTask] = []
    for env_id in suite.envs:
        hula = [
            str(folder / r.key / POLICY_DIR) for r in runs if (r.env_id, r.algo) == (env_id, "hula")
        ]
        pen = [
            str(folder / r.key / POLICY_DIR)
            for r in runs
            if (r.env_id, r.algo) == (env_id, "penalty")
        ]
        tasks += eval_tasks(suite, env_id, hula, pen)
    say(
        f"reproduce minigrid: evaluating {len(tasks)} policies of {', '.join(suite.envs)} "
        f"({suite.eval_episodes} episodes a rule)"
    )
    results = evaluate_all(tasks, jobs=jobs, progress=progress)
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
