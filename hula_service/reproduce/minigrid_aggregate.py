"""The MiniGrid suite's aggregation: each rule's evaluation runs pooled over the trained seeds.

The runs are grouped as the paper's are (:func:`~hula_service.reproduce.aggregate.grouped`, by
environment and algorithm, in the plan's order), but the statistics differ: the paper's are
over seeds (a t-interval of per-seed values, exact deployment values), these over the pooled
episodes of the seeds (:func:`~hula_service.evaluate.env_deployment.pool_runs`, normal and
Wilson intervals of Monte Carlo runs, as if independent; ``per_run`` keeps each seed's means),
with HULA less each other rule paired by episode
(:func:`~hula_service.reproduce.minigrid.pool_matched`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from hula_service.evaluate.curves import interval_text
from hula_service.evaluate.env_deployment import pool_runs
from hula_service.reproduce.aggregate import grouped
from hula_service.reproduce.minigrid import RULES, pool_matched
from hula_service.reproduce.minigrid_plan import EvalTask, MiniGridSuite
from hula_service.reproduce.minigrid_work import CurveRuns, HulaEval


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


def assemble_env(
    suite: MiniGridSuite,
    env_id: str,
    tasks: Sequence[EvalTask],
    results: Sequence[HulaEval | dict[str, Any]],
) -> dict[str, Any]:
    """The result of ``env_id`` from its tasks' results: each rule pooled over the seeds."""
    groups = grouped(zip(tasks, results, strict=True), lambda tr: (tr[0].env_id, tr[0].algo))
    mine = groups.get(env_id, {})
    hula = [r for _, r in mine.get("hula", []) if isinstance(r, HulaEval)]
    pen = [r for _, r in mine.get("penalty", []) if isinstance(r, dict)]
    return {
        "env": env_id,
        "matched": pool_matched([h.matched for h in hula], suite.at_calls),
        "penalty": pen,
        "curve": pool_curve([h.curve for h in hula], suite.fractions),
    }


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
