"""The continuous suite's pooling, figure and report (``continuous.md``).

Each HULA seed's evaluation scores every rule on the same episode seeds, so the seeds' episodes
are pooled and a rule's difference from another is taken episode by episode (a paired 95%
interval, :func:`~hula_service.evaluate.montecarlo.mean_interval` of the differences). A
verdict says whether HULA's calls raise the return over the robot alone and over random asking
with the interval above 0.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hula_service.evaluate.curves import interval_text
from hula_service.evaluate.montecarlo import mean_interval, wilson_interval
from hula_service.reproduce.continuous_suite import AT_CALLS, RULES


def _pool(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """Pooled episodes of one rule: mean return, mean calls, failure rate (95% intervals)."""
    returns = np.concatenate([np.asarray(p["returns"], float) for p in parts])
    calls = np.concatenate([np.asarray(p["calls"], float) for p in parts])
    failed = np.concatenate([np.asarray(p["failed"], bool) for p in parts])
    return {
        "episodes": len(returns),
        "mean_return": mean_interval(returns).as_dict(),
        "mean_calls": mean_interval(calls).as_dict(),
        "failure_rate": wilson_interval(int(failed.sum()), len(failed)).as_dict(),
        "seed_means": [float(np.mean(p["returns"])) for p in parts],
    }


def _paired(first: list[dict[str, Any]], second: list[dict[str, Any]]) -> dict[str, Any]:
    """``first - second`` episode by episode (the same episode seeds), pooled: 95% interval."""
    diff = np.concatenate(
        [
            np.asarray(a["returns"], float) - np.asarray(b["returns"], float)
            for a, b in zip(first, second, strict=True)
        ]
    )
    return mean_interval(diff).as_dict()


def _above(stat: dict[str, Any]) -> bool:
    low = stat.get("low")
    return low is not None and low > 0


def assemble(env_id: str, records: list[dict[str, Any]]) -> dict[str, Any]:
    """One env's pooled result from its HULA seeds' evaluations."""
    never = [r["never"] for r in records]
    matched = []
    for target in AT_CALLS:
        runs = {
            rule: [
                next(p for p in r["points"] if p["rule"] == rule and p["target_calls"] == target)
                for r in records
            ]
            for rule in RULES
        }
        row: dict[str, Any] = {"target_calls": target}
        row.update({rule: _pool(parts) for rule, parts in runs.items()})
        row["hula_minus_alone"] = _paired(runs["hula"], never)
        row["hula_minus_random"] = _paired(runs["hula"], runs["random"])
        row["hula_minus_disagreement"] = _paired(runs["hula"], runs["disagreement"])
        row["verdict"] = {
            "hula_above_alone": _above(row["hula_minus_alone"]),
            "hula_above_random": _above(row["hula_minus_random"]),
            "hula_above_disagreement": _above(row["hula_minus_disagreement"]),
        }
        matched.append(row)
    penalty = []
    for r in records:
        for p in r["penalty"]:
            point = {"call_cost": p["call_cost"], **_pool([p])}
            point["policy"] = f"continuous/runs/{p['run']}/policy"
            penalty.append(point)
    return {
        "env": env_id,
        "seeds": len(records),
        "call_steps": records[0]["call_steps"] if records else None,
        "never": _pool(never),
        "matched": matched,
        "penalty": sorted(penalty, key=lambda p: p["call_cost"]),
        "eval_s": sum(float(r.get("seconds", 0.0)) for r in records),
    }


def draw_figure(env_result: dict[str, Any], path: Path) -> Path:
    """Return and failure rate against mean calls: the matched rules (95% intervals), the
    penalty agents labelled with their cost, the robot alone at 0 calls."""
    from hula_service.evaluate.continuous_figures import draw_calls_figure

    curves = {
        rule: [{**row[rule], "target_calls": row["target_calls"]} for row in env_result["matched"]]
        for rule in RULES
    }
    return draw_calls_figure(
        curves,
        env_result["never"],
        path,
        title=f"{env_result['env']}: {env_result['seeds']} seeds pooled, calls of "
        f"{env_result['call_steps']} steps, 95% intervals",
        penalty=env_result["penalty"],
        penalty_name="penalty agent (seed 0)",
    )


def markdown(result: dict[str, Any]) -> str:
    """``continuous.md``: per env, the matched table, the paired differences, the penalty agents."""
    settings = result["settings"]
    lines = [
        "# Continuous actions: HULA against random asking, the critics' disagreement and the "
        "penalty baseline",
        "",
        f"{settings['seeds']} HULA seeds an env, {settings['eval_episodes']} scored episodes a "
        "seed and rule (pooled over the seeds: the intervals leave out the seeds' spread, "
        "shown by each seed's mean in continuous.json), each rule matched to the mean calls "
        "on calibration episodes; a call holds control for the env's `call_steps`. Mean "
        "return [95% interval] (mean calls). The differences are paired, episode by episode.",
        "",
    ]
    if settings.get("quick"):
        lines += ["**Quick tier**: plumbing only, too few steps and episodes to compare.", ""]
    for env_id, r in result["envs"].items():
        alone = r["never"]
        lines += [
            f"## {env_id}",
            "",
            f"Robot alone: {interval_text(alone['mean_return'], '.1f')}, failures "
            f"{interval_text(alone['failure_rate'], '.3f')}.",
            "",
            "| calls | HULA | random | disagreement | HULA - alone | HULA - random | "
            "HULA - disagreement |",
            "|---|---|---|---|---|---|---|",
        ]
        for row in r["matched"]:
            cells = [
                f"{interval_text(row[k]['mean_return'], '.1f')} "
                f"({row[k]['mean_calls']['mean']:.2f})"
                for k in RULES
            ]
            diffs = [
                interval_text(row[k], "+.1f")
                for k in ("hula_minus_alone", "hula_minus_random", "hula_minus_disagreement")
            ]
            lines.append(f"| {row['target_calls']:g} | " + " | ".join(cells + diffs) + " |")
        lines.append("")
        for p in r["penalty"]:
            lines.append(
                f"- penalty agent, cost {p['call_cost']:g}: "
                f"{interval_text(p['mean_return'], '.1f')} at "
                f"{p['mean_calls']['mean']:.2f} calls, failures "
                f"{interval_text(p['failure_rate'], '.3f')}"
            )
        if r.get("figure"):
            lines += ["", f"![{env_id}]({r['figure']})"]
        lines.append("")
    lines.append(
        f"Training took {result['train_s_total'] / 60:.1f} min of run time in all "
        f"(the suite's wall time: {result['wall_s'] / 60:.1f} min)."
    )
    return "\n".join(lines) + "\n"
