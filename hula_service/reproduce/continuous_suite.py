"""``hula reproduce --suite continuous``: HULA for continuous actions against random asking, the
twin critics' disagreement and the penalty baseline, on continuous-control envs with noise.

The suite runs through the same pipeline as the MiniGrid one: a plan of keyed runs (HULA over
seeds, the penalty agents over a sweep of call costs at seed 0), each found stored or trained by
:func:`~hula_service.reproduce.runner.cache_or_run` in one worker pool
(:func:`~hula_service.reproduce.minigrid_work.train_one` stores each in
``DIR/continuous/runs/<key>/``), then one evaluation per HULA seed
(``DIR/continuous/evals/<key>.json``, every episode of every rule): the robot alone, each rule
matched to 1 and 2 mean calls per episode on calibration episodes
(:meth:`~hula_service.evaluate.continuous.ContinuousEvaluator.curve`), and every penalty agent
of the env on the same episodes. :mod:`.continuous_report` pools the seeds and writes
``DIR/continuous.json``, ``DIR/continuous.md`` and a figure per env.

Training and evaluating build the environments (MuJoCo's need ``pip install mujoco``).
"""

from __future__ import annotations

import json
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from hula_envs.envspec import EnvSpec
from hula_service.learn.actor_critic import ContinuousConfig
from hula_service.policies.continuous import ContinuousPolicy
from hula_service.reproduce.minigrid_plan import TrainRun
from hula_service.reproduce.minigrid_work import load_run, train_one
from hula_service.reproduce.plan import spec_digest
from hula_service.reproduce.runner import (
    RunSummary,
    atomic_write,
    cache_or_run,
    clean_json,
    dumps,
    locally,
)


@dataclass(frozen=True)
class EnvSetting:
    """An env of the suite: its noise, and the call costs of its penalty agents (in units of
    its reward: a call of ``call_steps`` steps, so a cost near a few steps' rewards)."""

    slip: float
    noise: float
    costs: tuple[float, ...]


ENVS: dict[str, EnvSetting] = {
    # the swing-up: rewards -16 to 0 a step; the robot alone rarely fails, it swings up slower
    "Pendulum-v1": EnvSetting(slip=0.1, noise=0.0, costs=(2.0, 10.0, 50.0)),
    # 1 a step while upright: noise under which the robot alone falls
    "InvertedPendulum-v5": EnvSetting(slip=0.2, noise=0.3, costs=(1.0, 5.0, 25.0)),
}
"""The envs the suite knows, with the noise and costs it trains them with."""
OTHER_ENV = EnvSetting(slip=0.1, noise=0.0, costs=(0.1, 1.0, 10.0))
"""The setting of an env the suite does not know (``--envs ID``)."""
PENALTY_SEED = 0
AT_CALLS: tuple[float, ...] = (1.0, 2.0)
RULES: tuple[str, ...] = ("hula", "random", "disagreement")
"""The matched rules (the penalty agents make their own calls)."""
FULL_SEEDS, QUICK_SEEDS = 3, 1
EVAL_EPISODES, QUICK_EVAL_EPISODES = 200, 4
QUICK_CALIBRATION_EPISODES = 2
"""Calibration episodes of the quick tier (else half the scored ones, at least 10)."""
QUICK_STEPS = 600
"""Env steps of each training in the quick tier (plumbing, not learning)."""
EVAL_FORMAT = 1
"""Bump when what an evaluation stores changes: every stored evaluation is then redone."""
EVAL_SEED = 0
"""Scored episode ``i`` resets with ``EVAL_SEED + i``; calibration ones 10**6 on."""


def env_spec(env_id: str) -> EnvSpec:
    setting = ENVS.get(env_id, OTHER_ENV)
    return EnvSpec(id=env_id, slip=setting.slip, noise=setting.noise)


def check_env(env_id: str) -> None:
    """``ValueError`` unless ``env_id`` builds and has bounded ``Box`` actions: before any run."""
    from gymnasium import spaces

    try:
        probe = env_spec(env_id).make_env()
    except Exception as exc:  # whatever the env's own code raises
        raise ValueError(f"--envs: cannot build {env_id!r}: {exc}") from None
    try:
        if not isinstance(probe.action_space, spaces.Box):
            raise ValueError(
                f"--envs: {env_id} has {probe.action_space} actions; the continuous suite needs "
                "a Box (the minigrid suite takes Discrete ones)"
            )
    finally:
        probe.close()


def parse_envs(text: str) -> tuple[str, ...]:
    envs = tuple(e.strip() for e in text.split(",") if e.strip())
    if not envs:
        raise ValueError("--envs: name at least one environment")
    return envs


@dataclass(frozen=True)
class ContinuousSuite:
    """What the suite runs: envs, seeds, budgets, episodes."""

    envs: tuple[str, ...] = tuple(ENVS)
    seeds: int = FULL_SEEDS
    steps: int | None = None
    """Env steps of each training (``None``: the learner's default)."""
    eval_episodes: int = EVAL_EPISODES
    quick: bool = False

    @classmethod
    def make(
        cls,
        *,
        quick: bool = False,
        envs: Sequence[str] | None = None,
        seeds: int | None = None,
        steps: int | None = None,
        eval_episodes: int | None = None,
    ) -> ContinuousSuite:
        for name, value in (("seeds", seeds), ("steps", steps), ("eval_episodes", eval_episodes)):
            if value is not None and value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        return cls(
            envs=tuple(envs) if envs else tuple(ENVS),
            seeds=seeds or (QUICK_SEEDS if quick else FULL_SEEDS),
            steps=steps or (QUICK_STEPS if quick else None),
            eval_episodes=eval_episodes or (QUICK_EVAL_EPISODES if quick else EVAL_EPISODES),
            quick=quick,
        )

    @property
    def episodes(self) -> tuple[int, int]:
        """Scored and calibration episodes of each rule."""
        calibration = max(10, self.eval_episodes // 2)
        return self.eval_episodes, QUICK_CALIBRATION_EPISODES if self.quick else calibration

    def costs(self, env_id: str) -> tuple[float, ...]:
        costs = ENVS.get(env_id, OTHER_ENV).costs
        return costs[1:2] if self.quick else costs

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "costs": {e: list(self.costs(e)) for e in self.envs}}


def build_runs(suite: ContinuousSuite) -> list[TrainRun]:
    runs: list[TrainRun] = []
    extra: dict[str, Any] = {} if suite.steps is None else {"steps": suite.steps}
    for env_id in suite.envs:
        spec = env_spec(env_id)
        for seed in range(suite.seeds):
            config = ContinuousConfig(env=spec, seed=seed, **extra)
            runs.append(TrainRun(env_id, "hula", seed, None, config))
        for c in suite.costs(env_id):
            config = ContinuousConfig(
                env=spec, algo="penalty", call_cost=float(c), seed=PENALTY_SEED, **extra
            )
            runs.append(TrainRun(env_id, "penalty", PENALTY_SEED, float(c), config))
    return runs


def runs_root(out: Path) -> Path:
    return out / "continuous" / "runs"


def evals_root(out: Path) -> Path:
    return out / "continuous" / "evals"


@dataclass(frozen=True)
class EvalTask:
    """One HULA policy's evaluation, with the env's penalty agents on the same episodes."""

    env_id: str
    seed: int
    hula: str
    """The HULA run's policy folder."""
    penalty: tuple[tuple[float, str], ...]
    """Each penalty agent's cost and policy folder."""
    episodes: int
    calibration: int
    """Episodes the rules are matched on."""

    @property
    def key(self) -> str:
        content = {
            "hula": Path(self.hula).parent.name,
            "penalty": [Path(p).parent.name for _, p in self.penalty],
            "episodes": self.episodes,
            "calibration": self.calibration,
            "at_calls": list(AT_CALLS),
            "rules": list(RULES),
            "seed": EVAL_SEED,
        }
        return f"{Path(self.hula).parent.name}-{spec_digest(content, EVAL_FORMAT)}"

    @property
    def label(self) -> str:
        return f"{self.env_id} seed {self.seed}"


def plan_evaluations(suite: ContinuousSuite, runs: Sequence[TrainRun], out: Path) -> list[EvalTask]:
    root = runs_root(out)
    tasks = []
    for env_id in suite.envs:
        penalty = tuple(
            (float(r.call_cost or 0.0), str(root / r.key / "policy"))
            for r in runs
            if r.env_id == env_id and r.algo == "penalty"
        )
        for r in (r for r in runs if r.env_id == env_id and r.algo == "hula"):
            policy = str(root / r.key / "policy")
            # the penalty agents once, beside seed 0 (the same episodes for every seed)
            agents = penalty if r.seed == 0 else ()
            tasks.append(EvalTask(env_id, r.seed, policy, agents, *suite.episodes))
    return tasks


def _episodes(run: Any) -> dict[str, Any]:
    """A run's episodes as JSON: returns, calls, failures."""
    return {
        "returns": run.returns.tolist(),
        "calls": run.calls.tolist(),
        "failed": run.failed.tolist(),
    }


def evaluate_one(task: EvalTask) -> dict[str, Any]:
    """The robot alone, each rule matched to each target, each penalty agent: every episode."""
    from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

    from hula_service.evaluate.continuous import ContinuousEvaluator
    from hula_service.policies.artifact import load_policy

    start = time.perf_counter()
    hula = _continuous(load_policy(task.hula), task.hula)
    out: dict[str, Any] = {"key": task.key, "format": EVAL_FORMAT, "points": [], "penalty": []}
    calibration = task.calibration
    with threadpool_limits(limits=1, user_api="blas"):
        ev = ContinuousEvaluator(hula)
        try:
            out["call_steps"] = ev.call_steps
            out["never"] = _episodes(ev.run("never", 0.0, episodes=task.episodes, seed=EVAL_SEED))
            for target in AT_CALLS:
                for rule in RULES:
                    cut, _ = ev.matched(rule, target, episodes=calibration, seed=EVAL_SEED + 10**6)
                    run = ev.run(rule, cut, episodes=task.episodes, seed=EVAL_SEED)
                    out["points"].append(
                        {"rule": rule, "target_calls": target, "cut": cut, **_episodes(run)}
                    )
        finally:
            ev.close()
        for cost, path in task.penalty:
            agent = _continuous(load_policy(path), path)
            scored = ContinuousEvaluator(agent, call_steps=out["call_steps"])
            try:
                run = scored.run("penalty", 0.0, episodes=task.episodes, seed=EVAL_SEED)
            finally:
                scored.close()
            run_key = Path(path).parent.name  # not the path: --out may be spelled otherwise
            out["penalty"].append({"call_cost": cost, "run": run_key, **_episodes(run)})
    out["seconds"] = time.perf_counter() - start
    return clean_json(out)  # type: ignore[no-any-return]


def _continuous(policy: Any, path: str) -> ContinuousPolicy:
    if not isinstance(policy, ContinuousPolicy):
        raise ValueError(f"{path} is not a continuous-action policy")
    return policy


def _load_eval(root: Path, task: EvalTask) -> dict[str, Any] | None:
    try:
        record = json.loads((root / f"{task.key}.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    ok = isinstance(record, dict) and record.get("key") == task.key
    return record if ok and record.get("format") == EVAL_FORMAT else None


@dataclass
class SuiteResult:
    out: Path
    result: dict[str, Any] | None
    trained: RunSummary
    wall_s: float
    what: str = "runs"
    """What :attr:`trained` counts: the trainings, or the evaluations that failed."""


def run_suite(
    suite: ContinuousSuite,
    out: str | Path,
    *,
    jobs: int = 1,
    progress: bool = True,
    figures: bool = True,
    log: Callable[[str], None] | None = None,
) -> SuiteResult:
    """Train (or reuse) every run of ``suite`` in ``out``, evaluate, pool, draw and report."""
    from hula_service.reproduce.continuous_report import assemble, draw_figure, markdown

    say = log or (lambda msg: print(msg, file=sys.stderr))
    start = time.perf_counter()
    root = Path(out)
    for env_id in suite.envs:
        check_env(env_id)
    runs = build_runs(suite)
    runs_dir = runs_root(root)
    trained = cache_or_run(
        runs,
        lambda run: load_run(runs_dir, run),
        lambda todo: locally(train_one, todo, lambda run: (run, str(runs_dir)), jobs),
        name="reproduce continuous",
        progress=progress,
        say=say,
    )
    if trained.failed:
        return SuiteResult(root, None, trained, time.perf_counter() - start)
    tasks = plan_evaluations(suite, runs, root)
    evals_dir = evals_root(root)

    def keep(task: EvalTask, record: dict[str, Any]) -> dict[str, Any]:
        atomic_write(evals_dir / f"{task.key}.json", dumps(record))
        return record

    evaluated = cache_or_run(
        tasks,
        lambda task: _load_eval(evals_dir, task),
        lambda todo: locally(evaluate_one, todo, lambda t: (t,), jobs),
        name="reproduce continuous",
        note=f" ({suite.eval_episodes} episodes a rule)",
        keep=keep,
        progress=progress,
        unit="evaluation",
        say=say,
    )
    if evaluated.failed:
        return SuiteResult(root, None, evaluated, time.perf_counter() - start, "evaluations")
    envs: dict[str, Any] = {}
    for env_id in suite.envs:
        records = [evaluated.records[t.key] for t in tasks if t.env_id == env_id]
        env_result = assemble(env_id, records)
        if figures:
            name = re.sub(r"[^A-Za-z0-9]+", "_", env_id)
            path = draw_figure(env_result, root / "figures" / f"continuous_{name}.png")
            env_result["figure"] = str(path.relative_to(root))
        envs[env_id] = env_result
    train_s = {r.key: trained.records[r.key].get("train_s") for r in runs}
    result = clean_json(
        {
            "settings": suite.as_dict(),
            "envs": envs,
            "runs": [
                {
                    "key": r.key,
                    "env": r.env_id,
                    "algo": r.algo,
                    "seed": r.seed,
                    "call_cost": r.call_cost,
                    "train_s": train_s[r.key],
                    "training": {
                        k: trained.records[r.key].get("training", {}).get(k)
                        for k in ("env_steps", "expert_calls", "mean_return_last_100")
                    },
                    "cached": r.key in trained.cached,
                }
                for r in runs
            ],
            "train_s_total": sum(t or 0.0 for t in train_s.values()),
            "wall_s": time.perf_counter() - start,
        }
    )
    atomic_write(root / "continuous.json", dumps(result))
    atomic_write(root / "continuous.md", markdown(result).encode("utf-8"))
    return SuiteResult(root, result, trained, time.perf_counter() - start)
