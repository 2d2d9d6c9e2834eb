"""Variance thresholds against exact expected expert calls per episode, and their cache file.

The table is computed once per policy (about half a second for a 10x10 world) and can be stored
beside the artifact as ``calibration.json``, keyed by the artifact's digest. The exact analysis
(and scipy) is imported only to compute a table, so a service with cached tables starts fast.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hula_service.policies.continuous import ContinuousPolicy
from hula_service.policies.envpolicy import EnvDQNPolicy
from hula_service.policies.policy import (
    MAX_POLICY_JSON_BYTES,
    MAX_WEIGHTS_BYTES,
    POLICY_FILE,
    WEIGHTS_FILE,
    Algo,
    MissingFile,
    Policy,
    PolicyError,
    read_regular_file,
)

CALIBRATION_FILE = "calibration.json"
CALIBRATION_FORMAT = 1
DEFAULT_POINTS = 20
MAX_CALIBRATION_BYTES = 1 << 20
"""Largest ``calibration.json`` read (1 MiB; a table of 20 points is about 3 kB)."""
MAX_POINTS = 1000
MAX_HORIZON = 1_000_000
log = logging.getLogger("hula.service.calibration")


@dataclass(frozen=True)
class Point:
    """Asking where variance >= ``threshold`` (``None``: never), with unlimited budget."""

    threshold: float | None
    mean_calls: float
    mean_return: float
    success_rate: float


@dataclass(frozen=True)
class Calibration:
    """The table, ascending in threshold, and the episode length it was computed for."""

    horizon: int
    points: tuple[Point, ...]


def artifact_digest(path: Path) -> str:
    """SHA-256 of an artifact's metadata and weights (regular files within the size caps)."""
    h = hashlib.sha256()
    h.update(read_regular_file(path / POLICY_FILE, max_bytes=MAX_POLICY_JSON_BYTES))
    h.update(read_regular_file(path / WEIGHTS_FILE, max_bytes=MAX_WEIGHTS_BYTES))
    return h.hexdigest()


def calibrate(policy: Policy, *, points: int = DEFAULT_POINTS) -> Calibration:
    """Thresholds at quantiles of the free states' variance, ascending, then never asking.

    Penalty policies decide their own calls: their table is empty.
    """
    from hula_service.evaluate.analysis import evaluate_rule
    from hula_service.evaluate.deployment import hula_rule

    world = policy.world
    horizon = world.max_episode_steps
    if policy.algo != "hula":
        return Calibration(horizon=horizon, points=())
    _, _, var = policy.per_state()
    levels = np.linspace(0.0, 1.0, points)
    thresholds = np.unique(np.quantile(var[world.free_states], levels))
    table: list[Point] = []
    for t in [*thresholds.tolist(), None]:
        rule = hula_rule(policy, threshold=t)
        res = evaluate_rule(world, rule, budget=None, horizon=horizon)
        table.append(
            Point(
                threshold=t,
                mean_calls=0.0 if t is None else float(res["mean_calls"]),
                mean_return=float(res["mean_return"]),
                success_rate=float(res["success_rate"]),
            )
        )
    return Calibration(horizon=horizon, points=tuple(table))


ENV_EPISODES = 200
"""Monte Carlo episodes of each point of an environment policy's table."""
ENV_SEED = 2_000_000
"""The first seed of those episodes: episodes of their own, not those an evaluation scores
(which start at 0)."""


def calibrate_env(
    policy: EnvDQNPolicy,
    *,
    episodes: int = ENV_EPISODES,
    points: int = DEFAULT_POINTS,
    seed: int = ENV_SEED,
    expert: Callable[[Any], int] | None = None,
    max_steps: int | None = None,
    progress: bool = False,
) -> Calibration:
    """:func:`calibrate` for an environment policy, by Monte Carlo: thresholds at quantiles of
    the variance over the steps of ``episodes`` greedy episodes (from all steps above to a
    thousandth of them), each run over the same seeded episodes with no budget, then never
    asking; means over the episodes.

    It rebuilds the environment, which imports the modules the artifact names: run it on
    artifacts you trust (``hula calibrate``), and the service reads the table it writes.
    """
    from hula_service.evaluate.env_deployment import AskRule, EnvEvaluator

    if not isinstance(points, int) or isinstance(points, bool) or not 2 <= points <= MAX_POINTS:
        raise ValueError(f"points must be a whole number in 2..{MAX_POINTS}, got {points!r}")
    evaluator = EnvEvaluator(policy, expert=expert, max_steps=max_steps)
    try:
        kw: dict[str, Any] = {"episodes": episodes, "seed": seed, "progress": progress}
        if policy.algo != Algo.HULA:  # a penalty policy decides its own calls
            own = evaluator.run(AskRule("penalty"), desc="penalty", **kw)
            return Calibration(horizon=_horizon(policy, max_steps, own), points=())
        greedy = evaluator.run(AskRule("never"), record=True, desc="never asking", **kw)
        variance = np.asarray(greedy.trace.variance if greedy.trace else [], dtype=np.float64)
        if not np.isfinite(variance).all():
            raise ValueError(
                f"{policy.name}: the learned variance is not a finite number at some steps "
                "(the networks overflowed?): no table can be made"
            )
        # The share of steps at or above each threshold, from all of them to a thousandth,
        # evenly on a log scale: the few-calls end, where sessions ask, gets most points.
        levels = 1.0 - np.geomspace(1.0, 1e-3, points)
        table: list[Point] = []
        for t in np.unique(np.quantile(variance, levels)).tolist():
            made = evaluator.run(AskRule("hula", t), desc=f"threshold {t:.4g}", **kw)
            table.append(_point(t, made.calls, made.returns, made.success))
        table.append(_point(None, np.zeros(1), greedy.returns, greedy.success))
    finally:
        evaluator.close()
    return Calibration(horizon=_horizon(policy, max_steps, greedy), points=tuple(table))


def calibrate_continuous(
    policy: ContinuousPolicy,
    *,
    episodes: int = ENV_EPISODES,
    points: int = DEFAULT_POINTS,
    seed: int = ENV_SEED,
    expert: Callable[[Any], Any] | None = None,
    progress: bool = False,
) -> Calibration:
    """:func:`calibrate_env` for a continuous policy: thresholds at quantiles of the variance
    the robot meets in ``episodes`` greedy episodes, each run with calls of the policy's
    ``call_steps`` steps (:class:`~hula_service.evaluate.continuous.ContinuousEvaluator`)."""
    from hula_service.evaluate.continuous import ContinuousEvaluator
    from hula_service.progress import progress_bar

    if not isinstance(points, int) or isinstance(points, bool) or not 2 <= points <= MAX_POINTS:
        raise ValueError(f"points must be a whole number in 2..{MAX_POINTS}, got {points!r}")
    evaluator = ContinuousEvaluator(policy, expert=expert)
    limit = evaluator.episode_limit or 0
    try:
        seen: list[float] = []
        greedy = evaluator.run("never", 0.0, episodes=episodes, seed=seed, scores=seen)
        variance = np.asarray(seen, dtype=np.float64)
        if not np.isfinite(variance).all():
            raise ValueError(f"{policy.name}: the learned variance is not finite at some steps")
        levels = 1.0 - np.geomspace(1.0, 1e-3, points)
        thresholds = np.unique(np.quantile(variance, levels)).tolist()
        table: list[Point] = []
        with progress_bar(total=len(thresholds), desc="thresholds", enabled=progress) as bar:
            for t in thresholds:
                made = evaluator.run("hula", t, episodes=episodes, seed=seed)
                table.append(_point(t, made.calls, made.returns, made.success))
                bar.update(1)
        table.append(_point(None, np.zeros(1), greedy.returns, greedy.success))
    finally:
        evaluator.close()
    return Calibration(horizon=max(1, min(limit, MAX_HORIZON)), points=tuple(table))


def _point(threshold: float | None, calls: Any, returns: Any, success: Any) -> Point:
    return Point(
        threshold=threshold,
        mean_calls=float(np.mean(calls)),
        mean_return=float(np.mean(returns)),
        success_rate=float(np.mean(success)),
    )


def _horizon(policy: EnvDQNPolicy, max_steps: int | None, run: Any) -> int:
    """The episode limit the table holds for: the env's own, else ``max_steps``, else the
    longest episode run."""
    limit = policy.env_spec.max_episode_steps or max_steps or int(run.steps.max())
    return max(1, min(int(limit), MAX_HORIZON))


def for_target(table: tuple[Point, ...], target_calls: float) -> Point:
    """The lowest threshold whose expected calls do not exceed ``target_calls``."""
    for point in table:
        if point.mean_calls <= target_calls + 1e-9:
            return point
    raise ValueError("this policy has no calibration (penalty policies decide their own calls)")


def write_cache(path: Path, calibration: Calibration) -> Path:
    """Write the table as ``path/calibration.json``: checked as a reader would check it, to a
    temporary file first and renamed (the service refuses to start on a torn one)."""
    out = path / CALIBRATION_FILE
    data = {
        "format": CALIBRATION_FORMAT,
        "digest": artifact_digest(path),
        "horizon": calibration.horizon,
        "points": [asdict(p) for p in calibration.points],
    }
    try:
        _parse_table(data, None)
        text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    except (PolicyError, ValueError) as exc:
        raise ValueError(f"{out}: not a usable table: {exc}") from None
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def read_cache(path: Path, digest: str, *, algorithm: str | None = None) -> Calibration | None:
    """The stored table if it belongs to this exact artifact, else ``None`` (none stored, or
    one for another version of the artifact: logged).

    A file that is there but cannot be used (not a regular file, too large, malformed, a table
    that cannot answer a target) raises :class:`PolicyError` naming it. ``algorithm`` (``hula``:
    the table must have points; ``penalty``: none) is checked when given.
    """
    file = path / CALIBRATION_FILE
    try:
        raw = read_regular_file(file, max_bytes=MAX_CALIBRATION_BYTES)
    except MissingFile:
        return None
    try:
        data: Any = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise PolicyError(f"cannot read {file}: {exc}") from None
    if not isinstance(data, dict):
        raise PolicyError(f"{file} must hold a JSON object")
    if data.get("format") != CALIBRATION_FORMAT or data.get("digest") != digest:
        log.warning(
            "%s is for another version of the artifact (format or digest differ): not used "
            "(a world's policy is calibrated again; an environment's needs `hula calibrate`)",
            file,
        )
        return None
    try:
        return _parse_table(data, algorithm)
    except PolicyError as exc:
        raise PolicyError(f"{file}: {exc}") from None


def _number(value: Any, name: str) -> float:
    if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
        raise PolicyError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _parse_table(data: dict[str, Any], algorithm: str | None) -> Calibration:
    horizon = data.get("horizon")
    if not isinstance(horizon, int) or isinstance(horizon, bool) or not 1 <= horizon <= MAX_HORIZON:
        raise PolicyError(f"horizon must be a whole number in 1..{MAX_HORIZON}, got {horizon!r}")
    raw_points = data.get("points")
    if not isinstance(raw_points, list) or len(raw_points) > MAX_POINTS:
        raise PolicyError(f"points must be a list of at most {MAX_POINTS} points")
    fields = {"threshold", "mean_calls", "mean_return", "success_rate"}
    table: list[Point] = []
    for i, p in enumerate(raw_points):
        where = f"points[{i}]"
        if not isinstance(p, dict) or set(p) != fields:
            raise PolicyError(f"{where} must be an object with exactly {sorted(fields)}")
        threshold = p["threshold"]
        point = Point(
            threshold=None if threshold is None else _number(threshold, f"{where}.threshold"),
            mean_calls=_number(p["mean_calls"], f"{where}.mean_calls"),
            mean_return=_number(p["mean_return"], f"{where}.mean_return"),
            success_rate=_number(p["success_rate"], f"{where}.success_rate"),
        )
        if point.mean_calls < 0 or not -1e-9 <= point.success_rate <= 1 + 1e-9:
            raise PolicyError(f"{where}: mean_calls must be >= 0 and success_rate in [0, 1]")
        table.append(point)
    if table:
        last = table[-1]
        if last.threshold is not None or last.mean_calls != 0.0:
            raise PolicyError("the last point must be threshold null (never ask) with 0 calls")
        rest = [p.threshold for p in table[:-1]]
        numbers = [t for t in rest if t is not None]
        if len(numbers) < len(rest) or any(b <= a for a, b in itertools.pairwise(numbers)):
            raise PolicyError("thresholds must be numbers ascending, then one null")
    if algorithm == "hula" and not table:
        raise PolicyError("points is empty: a HULA policy needs its table of thresholds")
    if algorithm == "penalty" and table:
        raise PolicyError("points must be empty for a penalty policy (it decides its own calls)")
    return Calibration(horizon=horizon, points=tuple(table))
