"""What the MiniGrid suite runs: its settings, its training runs and its evaluations, keyed.

The plan of ``hula reproduce --suite minigrid``, of the same kind as the paper's
(:mod:`~hula_service.reproduce.plan`): every run, a training (:class:`TrainRun`) or the
evaluation of one trained policy (:class:`EvalTask`), spells out what its outcome depends on
and is keyed by a hash of that and the package version, so that
:func:`~hula_service.reproduce.runner.cache_or_run` finds it stored or runs it.

For each environment: DQN HULA at seeds ``0..N-1`` and the DQN penalty baseline at each call
cost of :data:`PENALTY_COSTS` (seed 0), every other training setting
:class:`~hula_service.learn.dqn.DQNConfig`'s default. A training's key hashes its full config;
an evaluation's, the trained run's key, the asking rules and targets, the episode counts and
the episode seeds (:data:`~hula_service.reproduce.minigrid.CALIBRATION_SEED`, scored episodes
from 0).
"""

from __future__ import annotations

import importlib.util
import json
import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from hula_envs.envspec import EnvSpec, WrapperSpec
from hula_service.evaluate.env_deployment import DEFAULT_FRACTIONS
from hula_service.learn.actor_critic import ContinuousConfig
from hula_service.learn.dqn import DQNConfig
from hula_service.reproduce.minigrid import CALIBRATION_SEED, RULES
from hula_service.reproduce.plan import AlgoName, check_choice, run_label, spec_digest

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
EVAL_FORMAT = 1
"""Bump when what an evaluation stores changes: every stored evaluation is then redone."""
EVAL_DIR = "evals"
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
        check_choice(self.envs, ENVS, "environment")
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


# --- the runs ------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainRun:
    """One training: its environment, algorithm, seed and call cost, and the full config (a
    DQN's, or HULA's actor-critic's for the continuous suite)."""

    env_id: str
    algo: AlgoName
    seed: int
    call_cost: float | None
    config: DQNConfig | ContinuousConfig = field(repr=False)

    def config_json(self) -> dict[str, Any]:
        out = asdict(self.config)
        out["env"] = self.config.env.to_json() if self.config.env is not None else None
        data: dict[str, Any] = json.loads(json.dumps(out, allow_nan=False))
        return data

    @property
    def key(self) -> str:
        digest = spec_digest({"config": self.config_json()}, RUN_FORMAT)
        short = re.sub(r"[^A-Za-z0-9]+", "", self.env_id.removeprefix("MiniGrid-"))
        cost = "" if self.call_cost is None else f"{self.call_cost:g}"
        return f"{short}-{self.algo}{cost}-s{self.seed}-{digest}"

    @property
    def label(self) -> str:
        return run_label(self.env_id, self.algo, self.call_cost, self.seed)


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


def evals_root(out: Path) -> Path:
    return out / "minigrid" / EVAL_DIR


@dataclass(frozen=True)
class EvalTask:
    """The evaluation of one policy: a HULA one (its matched runs at each of ``at_calls`` and
    its curve runs) or a penalty one (its own calls over ``episodes``)."""

    env_id: str
    algo: AlgoName
    path: str
    episodes: int
    calibration: int = 0
    at_calls: tuple[float, ...] = ()
    fractions: tuple[float, ...] = ()
    run_key: str = ""
    """The key of the training run whose policy is evaluated (``""``: keyed by ``path``)."""

    def spec(self) -> dict[str, Any]:
        """What its outcome depends on: not where the policy lies, but which run made it."""
        return {
            "env": self.env_id,
            "algo": self.algo,
            "run": self.run_key or self.path,
            "episodes": self.episodes,
            "episode_seed": 0,
            "calibration": self.calibration,
            "calibration_seed": CALIBRATION_SEED if self.algo == "hula" else None,
            "rules": list(RULES) if self.algo == "hula" else ["penalty"],
            "at_calls": list(self.at_calls),
            "fractions": list(self.fractions),
        }

    @property
    def key(self) -> str:
        name = self.run_key or re.sub(r"[^A-Za-z0-9]+", "", Path(self.path).parent.name)
        return f"{name}-eval-{spec_digest({'spec': self.spec()}, EVAL_FORMAT)}"

    @property
    def label(self) -> str:
        return f"evaluation of {self.run_key or self.path}"


def eval_tasks(
    suite: MiniGridSuite,
    env_id: str,
    hula: Sequence[str],
    penalty: Sequence[str],
    keys: dict[str, str] | None = None,
) -> list[EvalTask]:
    """One task per HULA policy, then one per penalty policy (``episodes`` x the HULA ones);
    ``keys``: the training run's key of each policy path."""
    e, cal = suite.eval_episodes, suite.calibration_episodes
    k = keys or {}
    at, fr = tuple(suite.at_calls), tuple(suite.fractions)
    return [
        *(EvalTask(env_id, "hula", p, e, cal, at, fr, k.get(p, "")) for p in hula),
        *(EvalTask(env_id, "penalty", p, e * len(hula), run_key=k.get(p, "")) for p in penalty),
    ]


def plan_evaluations(suite: MiniGridSuite, runs: Sequence[TrainRun], out: Path) -> list[EvalTask]:
    """Every evaluation of the suite, environment by environment: one per trained policy."""
    folder = runs_root(out)
    tasks: list[EvalTask] = []
    for env_id in suite.envs:
        paths = {
            algo: {
                str(folder / r.key / POLICY_DIR): r.key
                for r in runs
                if (r.env_id, r.algo) == (env_id, algo)
            }
            for algo in ("hula", "penalty")
        }
        keys = {**paths["hula"], **paths["penalty"]}
        tasks += eval_tasks(suite, env_id, list(paths["hula"]), list(paths["penalty"]), keys)
    return tasks
