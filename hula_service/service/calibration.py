"""Variance thresholds against exact expected expert calls per episode, and their cache file.

The table is computed once per policy (about half a second for a 10x10 world) and can be stored
beside the artifact as ``calibration.json``, keyed by the artifact's digest. The exact analysis
(and scipy) is imported only to compute a table, so a service with cached tables starts fast.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hula_service.policy import POLICY_FILE, WEIGHTS_FILE, Policy

CALIBRATION_FILE = "calibration.json"
CALIBRATION_FORMAT = 1
DEFAULT_POINTS = 20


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
    """SHA-256 of an artifact's metadata and weights."""
    h = hashlib.sha256()
    for name in (POLICY_FILE, WEIGHTS_FILE):
        h.update((path / name).read_bytes())
    return h.hexdigest()


def calibrate(policy: Policy, *, points: int = DEFAULT_POINTS) -> Calibration:
    """Thresholds at quantiles of the free states' variance, ascending, then never asking.

    Penalty policies decide their own calls: their table is empty.
    """
    from hula_service.analysis import default_horizon, evaluate_rule
    from hula_service.deployment import hula_rule

    world = policy.world
    horizon = default_horizon(world)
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


def for_target(table: tuple[Point, ...], target_calls: float) -> Point:
    """The lowest threshold whose expected calls do not exceed ``target_calls``."""
    for point in table:
        if point.mean_calls <= target_calls + 1e-9:
            return point
    raise ValueError("this policy has no calibration (penalty policies decide their own calls)")


def write_cache(path: Path, calibration: Calibration) -> Path:
    out = path / CALIBRATION_FILE
    data = {
        "format": CALIBRATION_FORMAT,
        "digest": artifact_digest(path),
        "horizon": calibration.horizon,
        "points": [asdict(p) for p in calibration.points],
    }
    out.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    return out


def read_cache(path: Path, digest: str) -> Calibration | None:
    """The stored table if it belongs to this exact artifact, else ``None``."""
    try:
        data: Any = json.loads((path / CALIBRATION_FILE).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(data, dict) or data.get("format") != CALIBRATION_FORMAT:
        return None
    if data.get("digest") != digest or not isinstance(data.get("points"), list):
        return None
    horizon = data.get("horizon")
    if not isinstance(horizon, int) or isinstance(horizon, bool) or horizon < 1:
        return None
    try:
        table = tuple(
            Point(
                threshold=None if p["threshold"] is None else float(p["threshold"]),
                mean_calls=float(p["mean_calls"]),
                mean_return=float(p["mean_return"]),
                success_rate=float(p["success_rate"]),
            )
            for p in data["points"]
        )
    except (KeyError, TypeError, ValueError):
        return None
    finite = all(
        math.isfinite(x)
        for p in table
        for x in (p.mean_calls, p.mean_return, p.success_rate, p.threshold or 0.0)
    )
    return Calibration(horizon=horizon, points=table) if finite else None
