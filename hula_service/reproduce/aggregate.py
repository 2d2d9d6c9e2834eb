"""From the runs' records to the numbers of ``results.json``: Table 1, curves, comparisons.

Every statistic over seeds is a mean with a 95% interval, given only with at least
:data:`MIN_SEEDS` seeds (``low``/``high`` are ``None`` with fewer: two seeds are too few for an
interval). Table 1's top-N agreements are shares bounded in [0, 1]: their interval is Wilson's
score interval over the cells pooled across seeds (k of N cells agree in each seed), which stays
inside the bounds; its Spearman correlations get a t-interval over seeds clipped to [-1, 1]; the
rest (returns, calls, ...) a Student-t interval over seeds. Nothing here depends on timing or
on the order runs finished in.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

import numpy as np
from scipy import stats as st

from hula_service.reproduce.plan import Task
from hula_service.reproduce.reference import (
    AUTHORS_HULA,
    AUTHORS_PENALTY,
    PAPER_TABLE1,
    PAPER_TRAINING_CALLS,
    reference_dict,
)

HULA_RULES = ("hula", "qgap", "oracle", "random_states", "random_p")
RULE_LABELS = {
    "hula": "HULA (learned variance, top-N)",
    "penalty": "penalty agent (one point per c)",
    "qgap": "Q-gap top-N (max Q - min Q)",
    "oracle": "oracle: exact variance top-N",
    "random_states": "random N states",
    "random_p": "random, ask with prob. p",
}
AT_CALLS = (0.5, 1.0, 2.0, 4.0, 8.0)
"""Call budgets (mean calls per episode) at which the rules are compared head to head."""
MIN_SEEDS = 3
"""The fewest seeds an interval is computed from; with fewer, means only and no claims."""
CONFIDENCE = 0.95

T = TypeVar("T")


def too_few_seeds(stat: dict[str, Any] | None) -> bool:
    """Whether ``stat`` (from :func:`interval` or :func:`share_interval`) has no interval
    because it comes from fewer than :data:`MIN_SEEDS` seeds (but from at least one)."""
    return stat is not None and 0 < (stat.get("n") or 0) < MIN_SEEDS


def interval(values: list[float], *, bounds: tuple[float, float] | None = None) -> dict[str, Any]:
    """Mean, standard deviation and 95% t-interval of the finite values.

    No interval (``low``/``high`` ``None``) from fewer than :data:`MIN_SEEDS` values. With
    ``bounds``, the interval is clipped to them (the values cannot lie outside).
    """
    x = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    n = len(x)
    if n == 0:
        return {"n": 0, "mean": None, "std": None, "low": None, "high": None}
    mean = float(x.mean())
    sd = float(x.std(ddof=1)) if n > 1 else None
    if n < MIN_SEEDS or sd is None:
        return {"n": n, "mean": mean, "std": sd, "low": None, "high": None}
    half = float(st.t.ppf(0.5 + CONFIDENCE / 2, n - 1)) * sd / math.sqrt(n)
    low, high = mean - half, mean + half
    if bounds is not None:
        low, high = max(low, float(bounds[0])), min(high, float(bounds[1]))
    return {"n": n, "mean": mean, "std": sd, "low": low, "high": high}


def share_interval(shares: list[float], cells: int) -> dict[str, Any]:
    """Mean of per-seed shares of ``cells`` cells, with Wilson's 95% score interval.

    Each share is k of ``cells`` cells; the interval is that of the pooled proportion (all
    agreeing cells of all seeds, out of ``cells`` times the seeds), so it lies within [0, 1].
    It treats cells as independent trials. No interval from fewer than :data:`MIN_SEEDS` seeds.
    """
    if cells < 1:
        raise ValueError(f"a share needs at least one cell, got {cells}")
    base = interval(shares)
    n = base["n"]
    agreeing = round(sum(v * cells for v in shares if v is not None and math.isfinite(v)))
    out = {**base, "method": "wilson", "cells": n * cells, "agreeing": agreeing}
    if n >= MIN_SEEDS:
        ci = st.binomtest(agreeing, n * cells).proportion_ci(
            confidence_level=CONFIDENCE, method="wilson"
        )
        out["low"], out["high"] = float(ci.low), float(ci.high)
    return out


def interp(xs: list[float], ys: list[float], x: float) -> float | None:
    """The curve through ``(xs, ys)`` (sorted by x) at ``x``; ``None`` outside its range."""
    order = np.argsort(np.asarray(xs), kind="stable")
    xa, ya = np.asarray(xs)[order], np.asarray(ys)[order]
    if len(xa) == 0 or x < xa[0] - 1e-9 or x > xa[-1] + 1e-9:
        return None
    return float(np.interp(x, xa, ya))


def grouped(
    items: Iterable[T],
    by: Callable[[T], tuple[str, str]],
    order: Callable[[T], Any] | None = None,
) -> dict[str, dict[str, list[T]]]:
    """The runs of a plan by world (or environment) and algorithm, each group in ``order``
    (the plan's where ``None``): what every suite aggregates over."""
    out: dict[str, dict[str, list[T]]] = defaultdict(lambda: defaultdict(list))
    for item in items if order is None else sorted(items, key=order):
        world, algo = by(item)
        out[world][algo].append(item)
    return out


def _group(records: list[dict[str, Any]]) -> dict[str, dict[str, list[dict[str, Any]]]]:
    return grouped(
        records,
        lambda r: (r["spec"]["world"], r["spec"]["algo"]),
        lambda r: (r["spec"]["seed"], r["key"]),
    )


def _table1(hula: list[dict[str, Any]], world: str) -> dict[str, Any]:
    out: dict[str, Any] = {"seeds": [r["spec"]["seed"] for r in hula]}
    paper = PAPER_TABLE1.get(world, {})
    for source, prefix in (("agreement", ""), ("qgap_agreement", "qgap_")):
        for n in ("top5", "top10"):
            vals = [r["hula"][source][n]["overlap"] for r in hula if n in r["hula"][source]]
            entry = {**share_interval(vals, int(n.removeprefix("top"))), "values": vals}
            if not prefix:
                entry["paper"] = paper.get(n)
                entry["ties_at_cut"] = [r["hula"][source][n]["tied_true"] for r in hula]
                tie_aware = [
                    r["hula"][source][n]["overlap_tie_aware"]
                    for r in hula
                    if "overlap_tie_aware" in r["hula"][source].get(n, {})
                ]
                if tie_aware:  # results of an older run lack it
                    size = int(n.removeprefix("top"))
                    out[n + "_tie_aware"] = {**share_interval(tie_aware, size), "values": tie_aware}
            out[prefix + n] = entry
        sp = [r["hula"][source]["spearman"] for r in hula]
        out[prefix + "spearman"] = {**interval(sp, bounds=(-1.0, 1.0)), "values": sp}
    return out


def _curve_stats(points_by_seed: list[list[dict[str, Any]]], by: str) -> list[dict[str, Any]]:
    values = sorted({p[by] for pts in points_by_seed for p in pts})
    out = []
    for v in values:
        pts = [p for pts in points_by_seed for p in pts if p[by] == v]
        out.append(
            {
                by: v,
                "calls": interval([p["mean_calls"] for p in pts]),
                "return": interval([p["mean_return"] for p in pts]),
                "success": interval([p["success_rate"] for p in pts]),
            }
        )
    return out


def _penalty_curve(pen: list[dict[str, Any]]) -> list[dict[str, Any]]:
    by_c: dict[float, list[dict[str, Any]]] = defaultdict(list)
    for r in pen:
        by_c[r["spec"]["penalty"]].append(r)
    out = []
    for c in sorted(by_c, reverse=True):
        rs = by_c[c]
        pts = [r["penalty"]["point"] for r in rs]
        entry: dict[str, Any] = {
            "penalty": c,
            "seeds": [r["spec"]["seed"] for r in rs],
            "calls": interval([p["mean_calls"] for p in pts]),
            "return": interval([p["mean_return"] for p in pts]),
            "success": interval([p["success_rate"] for p in pts]),
            "call_states": interval([p["call_states"] for p in pts]),
            "training_expert_calls": interval([r["training"]["expert_calls"] for r in rs]),
            "training_episodes": interval([r["training"]["episodes"] for r in rs]),
            "capped": [
                {
                    "budget": cap[0]["budget"],
                    "calls": interval([c_["mean_calls"] for c_ in cap]),
                    "return": interval([c_["mean_return"] for c_ in cap]),
                }
                for cap in zip(*(r["penalty"]["capped"] for r in rs), strict=True)
            ],
        }
        if "authors_horizon" in rs[0]["penalty"]:
            ah = [r["penalty"]["authors_horizon"] for r in rs]
            entry["authors_horizon"] = {
                "horizon": ah[0]["horizon"],
                "calls": interval([a["mean_calls"] for a in ah]),
                "return": interval([a["mean_return"] for a in ah]),
            }
        out.append(entry)
    return out


def _seed_curves(
    hula: list[dict[str, Any]], pen: list[dict[str, Any]]
) -> dict[str, dict[int, Any]]:
    """Per rule and seed: the (calls, return) points of that seed's curve."""
    out: dict[str, dict[int, Any]] = {k: {} for k in (*HULA_RULES, "penalty")}
    for r in hula:
        for rule in HULA_RULES:
            pts = r["hula"]["curves"][rule]
            out[rule][r["spec"]["seed"]] = (
                [p["mean_calls"] for p in pts],
                [p["mean_return"] for p in pts],
            )
    by_seed: dict[int, list[dict[str, Any]]] = defaultdict(list)
    for r in pen:
        by_seed[r["spec"]["seed"]].append(r["penalty"]["point"])
    for seed, pts in by_seed.items():
        out["penalty"][seed] = ([p["mean_calls"] for p in pts], [p["mean_return"] for p in pts])
    return out


def _at_calls(seed_curves: dict[str, dict[int, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for rule, seeds in seed_curves.items():
        row = {}
        for x in AT_CALLS:
            vals = [interp(xs, ys, x) for xs, ys in seeds.values()]
            finite = [v for v in vals if v is not None]
            # A budget counts only where every seed's curve reaches it.
            row[f"{x:g}"] = interval(finite) if len(finite) == len(vals) and vals else None
        out[rule] = row
    return out


def _mean_xy(curve: list[dict[str, Any]]) -> tuple[list[float], list[float]]:
    xs = [p["calls"]["mean"] for p in curve if p["calls"]["mean"] is not None]
    ys = [p["return"]["mean"] for p in curve if p["return"]["mean"] is not None]
    return xs, ys


def _comparison(world: str, curves: dict[str, Any]) -> dict[str, Any]:
    hx, hy = _mean_xy(curves["hula"])
    hula_rows = []
    for ref in AUTHORS_HULA.get(world, ()):
        ours = interp(hx, hy, ref.calls)
        hula_rows.append(
            {
                **ref.as_dict(),
                "ours_return": ours,
                "difference": None if ours is None else ours - ref.ret,
                "ours_in_range": None
                if ours is None or not ref.is_range
                else ref.ret_range[0] <= ours <= ref.ret_range[1],
            }
        )
    pen_rows = []
    ours_by_c = {p["penalty"]: p for p in curves["penalty"]}
    px, py = _mean_xy(curves["penalty"])
    for ref in AUTHORS_PENALTY.get(world, ()):
        row: dict[str, Any] = ref.as_dict()
        if ref.penalty is not None and ref.penalty in ours_by_c:
            mine = ours_by_c[ref.penalty]
            row["ours_calls"] = mine["calls"]["mean"]
            row["ours_return"] = mine["return"]["mean"]
        else:  # unlabelled: our penalty curve at the same number of calls
            row["ours_return_at_calls"] = interp(px, py, ref.calls)
        pen_rows.append(row)
    return {"hula": hula_rows, "penalty": pen_rows}


def _mc_check(hula: list[dict[str, Any]], pen: list[dict[str, Any]]) -> dict[str, Any]:
    """How often the exact value lies inside the Monte Carlo point's 95% interval."""
    pairs = [p for r in hula for p in r["hula"]["curves"]["hula"] if "mc" in p]
    pairs += [r["penalty"]["point"] for r in pen]
    hits = {"mean_return": 0, "mean_calls": 0}
    for p in pairs:
        for k in hits:
            m = p["mc"][k]
            tol = 1e-9 * max(1.0, abs(p[k]))
            hits[k] += int(m["low"] - tol <= p[k] <= m["high"] + tol)
    n = len(pairs)
    return {
        "points": n,
        "episodes_per_point": pairs[0]["mc"]["episodes"] if pairs else None,
        "return_covered": hits["mean_return"] / n if n else None,
        "calls_covered": hits["mean_calls"] / n if n else None,
        "max_abs_return_gap": max(
            (abs(p["mc"]["mean_return"]["mean"] - p["mean_return"]) for p in pairs), default=None
        ),
    }


def summarize_world(
    world: str, hula: list[dict[str, Any]], pen: list[dict[str, Any]], horizon: int
) -> dict[str, Any]:
    curves: dict[str, Any] = {
        rule: _curve_stats(
            [r["hula"]["curves"][rule] for r in hula], "p" if rule == "random_p" else "n"
        )
        for rule in HULA_RULES
    }
    curves["penalty"] = _penalty_curve(pen)
    pen_calls = [r["training"]["expert_calls"] for r in pen]
    return {
        "horizon": horizon,
        "reference": reference_dict(world),
        "table1": _table1(hula, world),
        "curves": curves,
        "at_calls": _at_calls(_seed_curves(hula, pen)),
        "comparison": _comparison(world, curves),
        "monte_carlo_check": _mc_check(hula, pen),
        "training_expert_calls": {
            "hula": [r["training"]["expert_calls"] for r in hula],
            "penalty": interval(pen_calls),
            "penalty_total": int(sum(pen_calls)),
            "paper_per_penalty_agent": PAPER_TRAINING_CALLS if world != "partial" else None,
        },
    }


def summarize(tasks: list[Task], records: dict[str, dict[str, Any]]) -> dict[str, Any]:
    grouped = _group([records[t.key] for t in tasks if t.key in records])
    worlds = {}
    for world in dict.fromkeys(t.world for t in tasks):
        g = grouped.get(world, {})
        horizon = next(t.analysis["horizon"] for t in tasks if t.world == world)
        if g.get("hula") and g.get("penalty"):
            worlds[world] = summarize_world(world, g["hula"], g["penalty"], horizon)
    return worlds
