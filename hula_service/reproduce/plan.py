"""What a reproduction runs: its settings, and the independent training runs they expand to.

A run (:class:`Task`) is one training of one agent with everything that determines its outcome
spelled out: the world, the algorithm, the seed, the penalty, the *resolved* trainer config (so a
change of a trainer's defaults changes the run) and the analysis settings. Its key is a hash of
that spec and the package version; a finished run is stored under ``runs/<key>/``.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from hula_envs.world import load_world
from hula_service import __version__
from hula_service.reproduce.reference import PENALTIES

RECORD_FORMAT = 1
"""Bump when what a run records changes: every cached run is then redone."""

AlgoName = Literal["hula", "penalty"]
"""What a training run trains: HULA, or the penalty baseline."""
WORLDS: tuple[str, ...] = ("trap", "shortcut", "partial")
DQN_WORLDS = frozenset({"partial"})

TOP_NS: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 60, 80, 100)
"""Numbers of states HULA (and the top-N heuristics) call the expert in; all free states too."""

MC_NS: tuple[int, ...] = (0, 5, 10, 20, 40)
"""HULA's points that are also estimated by Monte Carlo, as a check (and all free states)."""

RANDOM_PS: tuple[float, ...] = (0.0, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0)
"""Ask probabilities of the 'random, everywhere' heuristic."""

BUDGET_CAPS: tuple[int, ...] = tuple(range(9))
"""Per-episode call budgets of the capped penalty agents (the authors' partial-world sweep)."""

PENALTY_EPS = {"eps_start": 0.6, "eps_end": 0.07}
"""The authors' exploration schedule for the tabular penalty baseline."""

PENALTY_HORIZON = {"partial": 30}
"""The authors evaluated the partial world's penalty agent over 30 steps (HULA over 25)."""

QUICK_SEEDS = 2
QUICK_DQN_EPISODES = 600
"""A quick reproduction: 2 seeds, and 600 training episodes a DQN run (tabular runs as usual)."""
FULL_SEEDS = 5

Backend = Literal["local", "ray"]


@dataclass(frozen=True)
class ReproductionSettings:
    """A reproduction: which worlds, how many seeds, and how each run is trained and analysed."""

    quick: bool = False
    seeds: int = 5
    worlds: tuple[str, ...] = WORLDS
    penalties: dict[str, tuple[float, ...]] = field(default_factory=lambda: dict(PENALTIES))
    """The penalty ``c`` swept in each world (the trainers subtract ``-c`` per call)."""
    tabular_episodes: int | None = None
    """Training episodes of each tabular run; ``None``: the trainer's default."""
    dqn_episodes: int | None = None
    """Training episodes of each DQN run; ``None``: the trainer's default."""
    dqn_penalty_seeds: int = 3
    """Seeds of each DQN penalty agent, at most ``seeds``: the partial world's eight penalties
    are most of a full run's time, and 3 seeds keep it under 30 minutes on 2 cores."""
    top_ns: tuple[int, ...] = TOP_NS
    random_ps: tuple[float, ...] = RANDOM_PS
    budget_caps: tuple[int, ...] = BUDGET_CAPS
    mc_episodes: int = 1000
    """Monte Carlo episodes of each sanity point (the authors used 1000 a point)."""

    def __post_init__(self) -> None:
        if not isinstance(self.seeds, int) or isinstance(self.seeds, bool) or self.seeds < 1:
            raise ValueError(f"seeds must be a positive integer, got {self.seeds!r}")
        check_choice(self.worlds, WORLDS, "world")
        for w in self.worlds:
            if not self.penalties.get(w):
                raise ValueError(f"no penalties to sweep for world {w!r}")
        for name in ("tabular_episodes", "dqn_episodes"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < 1):
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if any(n < 0 for n in self.top_ns) or not self.top_ns:
            raise ValueError("top_ns must be non-negative state counts")
        if any(not 0.0 <= p <= 1.0 for p in self.random_ps):
            raise ValueError("random_ps must be probabilities")
        if any(k < 0 for k in self.budget_caps):
            raise ValueError("budget_caps must be non-negative")
        if not isinstance(self.dqn_penalty_seeds, int) or self.dqn_penalty_seeds < 1:
            raise ValueError("dqn_penalty_seeds must be a positive integer")
        if self.mc_episodes < 2:
            raise ValueError("mc_episodes must be at least 2")

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["worlds"] = list(self.worlds)
        out["penalties"] = {w: list(self.penalties[w]) for w in self.worlds}
        for name in ("top_ns", "random_ps", "budget_caps"):
            out[name] = list(out[name])
        return out


def check_choice(given: Sequence[str], known: Sequence[str], what: str) -> None:
    """``ValueError`` unless ``given`` names at least one of ``known`` (a ``what``), each once."""
    if not given:
        raise ValueError(f"give at least one {what}")
    unknown = [g for g in given if g not in known]
    if unknown:
        raise ValueError(f"unknown {what} {unknown[0]!r}: choose from {', '.join(known)}")
    if len(set(given)) != len(given):
        raise ValueError(f"each {what} may be given once")


def spec_digest(content: dict[str, Any], fmt: int) -> str:
    """A run's key's hash: the first 12 hex digits of the SHA-256 of ``content`` (what its
    outcome depends on), the package version and its record's format ``fmt``, as JSON."""
    blob = json.dumps(
        {**content, "package_version": __version__, "format": fmt},
        sort_keys=True,
        allow_nan=False,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def run_label(where: str, algo: str, call_cost: float | None, seed: int) -> str:
    """A training run as progress lines and errors name it: ``trap penalty c=3 seed 0``."""
    cost = "" if call_cost is None else f" c={call_cost:g}"
    return f"{where} {algo}{cost} seed {seed}"


@dataclass(frozen=True)
class Task:
    """One training run and its analysis, as a JSON-ready spec."""

    world: str
    algo: AlgoName
    seed: int
    penalty: float | None
    learner: Literal["tabular", "dqn"]
    config: dict[str, Any]
    analysis: dict[str, Any]

    def spec(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def key(self) -> str:
        digest = spec_digest({"spec": self.spec()}, RECORD_FORMAT)
        cost = "" if self.penalty is None else f"{self.penalty:+g}"
        return f"{self.world}-{self.algo}{cost}-s{self.seed}-{digest}"

    @property
    def label(self) -> str:
        return run_label(self.world, self.algo, self.penalty, self.seed)

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> Task:
        return cls(
            world=spec["world"],
            algo=spec["algo"],
            seed=int(spec["seed"]),
            penalty=None if spec["penalty"] is None else float(spec["penalty"]),
            learner=spec["learner"],
            config=dict(spec["config"]),
            analysis=dict(spec["analysis"]),
        )


ADDED_LATER: dict[str, Any] = {
    "env": None,
    "expert": None,
    "lr_final": 1.0,
    "average": 0.0,
    "steps": None,
    "n_step": None,
    "double_q": None,
    "normalize": None,
}
"""DQN settings added after runs were first keyed (environment training's, the step size
schedule's, the weight averaging's, the environments' budget in steps and targets), with the
value that leaves training as it was: left out of a run that has that value, so that its key
is the same as before they existed and earlier results still compare and resume."""

DQN_ADDED_LATER: dict[str, Any] = {**ADDED_LATER, "variance": "moment"}
"""... and a DQN's variance head (a tabular config has always had its ``variance``)."""


def _json_ready(config: Any, added_later: dict[str, Any] = ADDED_LATER) -> dict[str, Any]:
    out: dict[str, Any] = json.loads(json.dumps(asdict(config), allow_nan=False))
    for name, unchanged in added_later.items():
        if name in out and out[name] == unchanged:
            del out[name]
    return out


def resolve_config(
    world: str,
    algo: AlgoName,
    seed: int,
    penalty: float | None,
    s: ReproductionSettings,
) -> tuple[Literal["tabular", "dqn"], dict[str, Any]]:
    """The full trainer config of one run, every default filled in."""
    overrides: dict[str, Any] = {"world": world, "algo": algo, "seed": seed}
    if penalty is not None:
        overrides["call_cost"] = -penalty + 0.0  # + 0.0: no negative zero in the spec
    if world in DQN_WORLDS:
        from hula_service.learn.dqn import DQNConfig

        if s.dqn_episodes is not None:
            overrides["episodes"] = s.dqn_episodes
        return "dqn", _json_ready(DQNConfig(**overrides), DQN_ADDED_LATER)
    from hula_service.learn.tabular import TabularConfig

    if s.tabular_episodes is not None:
        overrides["episodes"] = s.tabular_episodes
    if algo == "penalty":
        overrides.update(PENALTY_EPS)
    return "tabular", _json_ready(TabularConfig(**overrides))


def analysis_spec(world: str, algo: str, s: ReproductionSettings) -> dict[str, Any]:
    w = load_world(world)
    n_free = len(w.free_states)
    ns = sorted({min(n, n_free) for n in s.top_ns} | {n_free})
    out: dict[str, Any] = {"horizon": w.max_episode_steps, "mc_episodes": s.mc_episodes}
    if algo == "hula":
        mc_ns = sorted({min(n, n_free) for n in MC_NS} | {n_free})
        out.update(top_ns=ns, random_ps=sorted(set(s.random_ps)), mc_ns=mc_ns)
    else:
        out["budget_caps"] = sorted(set(s.budget_caps))
        if world in PENALTY_HORIZON:
            out["authors_horizon"] = PENALTY_HORIZON[world]
    return out


def build_tasks(s: ReproductionSettings) -> list[Task]:
    """Every run of a reproduction: HULA per seed, the penalty agent per penalty and seed."""
    tasks: list[Task] = []
    for world in s.worlds:
        for seed in range(s.seeds):
            learner, config = resolve_config(world, "hula", seed, None, s)
            tasks.append(
                Task(world, "hula", seed, None, learner, config, analysis_spec(world, "hula", s))
            )
        for c in s.penalties[world]:
            for seed in range(s.seeds):
                learner, config = resolve_config(world, "penalty", seed, float(c), s)
                if learner == "dqn" and seed >= s.dqn_penalty_seeds:
                    continue
                tasks.append(
                    Task(
                        world,
                        "penalty",
                        seed,
                        float(c),
                        learner,
                        config,
                        analysis_spec(world, "penalty", s),
                    )
                )
    return tasks
