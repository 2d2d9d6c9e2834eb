"""Agreement of an environment policy's learned variance with the Monte Carlo variance of the
discounted return-to-go, pooled by observation (its bytes) where observations repeat, over the
steps of recorded episodes (:class:`Trace`, from
:meth:`~hula_service.evaluate.env_deployment.EnvEvaluator.run` with ``record``).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hula_service.evaluate.agreement import spearman, top_n_agreement

DEFAULT_MIN_VISITS = 30


def positive_int(value: Any, name: str, *, zero: bool = False) -> int:
    low = 0 if zero else 1
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


@dataclass
class Trace:
    """Per step of the recorded episodes: the observation's key, the learned variance, the
    Q-gap, and the discounted return-to-go from there."""

    keys: list[bytes] = field(default_factory=list)
    variance: list[float] = field(default_factory=list)
    gap: list[float] = field(default_factory=list)
    return_to_go: list[float] = field(default_factory=list)


def observation_key(obs: Any) -> bytes:
    """A key of an observation's bytes (with its shape and dtype); a ``Dict`` one member by
    member, in key order."""
    h = hashlib.blake2b(digest_size=16)
    if isinstance(obs, dict):
        for k in sorted(obs):
            h.update(str(k).encode())
            h.update(observation_key(obs[k]))
        return h.digest()
    arr = np.ascontiguousarray(obs)
    h.update(f"{arr.dtype.str}{arr.shape}".encode())
    h.update(arr.tobytes())
    return h.digest()


@dataclass(frozen=True)
class PooledObservations:
    """Per observation seen (first-seen order): its key, visits, the learned variance and the
    Monte Carlo variance (``ddof=1``) of the discounted return-to-go over its visits."""

    keys: list[bytes]
    visits: NDArray[np.int64]
    learned: NDArray[np.float64]
    mc_variance: NDArray[np.float64]


def pool_by_observation(trace: Trace) -> PooledObservations:
    """The steps of ``trace`` pooled by observation key."""
    index: dict[bytes, int] = {}
    for k in trace.keys:
        index.setdefault(k, len(index))
    ids = np.fromiter((index[k] for k in trace.keys), dtype=np.int64, count=len(trace.keys))
    m = len(index)
    g = np.asarray(trace.return_to_go, dtype=np.float64)
    visits = np.bincount(ids, minlength=m).astype(np.int64)
    sums = np.bincount(ids, weights=g, minlength=m)
    squares = np.bincount(ids, weights=g * g, minlength=m)
    mean = np.divide(sums, visits, out=np.zeros(m), where=visits > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        var = (squares - visits * mean * mean) / (visits - 1)
    var = np.where(visits > 1, np.maximum(var, 0.0), np.nan)
    learned = np.zeros(m)
    learned[ids] = np.asarray(trace.variance, dtype=np.float64)  # same obs, same variance
    return PooledObservations(list(index), visits, learned, var)


def variance_agreement(
    trace: Trace,
    *,
    min_visits: int = DEFAULT_MIN_VISITS,
    ns: tuple[int, ...] = (5, 10),
    learned: NDArray[np.float64] | None = None,
) -> dict[str, Any]:
    """Top-N agreement (row-major in first-seen order, and tie-aware) and Spearman between the
    learned variance and the pooled Monte Carlo variance, over observations seen at least
    ``min_visits`` times; ``learned`` (per pooled observation) replaces the policy's.

    Also the counts: observations seen, used, and the visits of those used. A top-N with more
    than the observations used is left out.
    """
    min_visits = positive_int(min_visits, "min_visits")
    if min_visits < 2:
        raise ValueError("min_visits must be at least 2 (a variance needs two visits)")
    pooled = pool_by_observation(trace)
    est = pooled.learned if learned is None else np.asarray(learned, dtype=np.float64)
    if est.shape != pooled.learned.shape:
        raise ValueError(f"learned must hold {len(pooled.keys)} values, got {est.shape}")
    used = np.flatnonzero(pooled.visits >= min_visits)
    out: dict[str, Any] = {
        "min_visits": min_visits,
        "observations_seen": len(pooled.keys),
        "observations_used": len(used),
        "visits_used": int(pooled.visits[used].sum()),
        "steps": len(trace.keys),
    }
    for n in ns:
        if 0 < n <= len(used):
            out[f"top{n}"] = top_n_agreement(est, pooled.mc_variance, used, n).as_dict()
    rho = spearman(est[used], pooled.mc_variance[used]) if len(used) >= 2 else math.nan
    out["spearman"] = None if math.isnan(rho) else rho  # None: JSON has no NaN
    return out
