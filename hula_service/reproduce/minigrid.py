"""HULA against random asking and the Q-gap heuristic at matched calls, pooled over seeds.

    python -m hula_service.reproduce.minigrid --hula runs/hula0 runs/hula1 runs/hula2 \\
        --penalty runs/pen0.02 runs/pen0.05 runs/pen0.2 --episodes 334 --out lavagap.json

For each HULA policy (one per training seed) and each target of mean calls per episode
(``--at-calls``, default 1 and 2): HULA's and the Q-gap's thresholds matched to the target on
``--calibration`` episodes of their own (seeds from :data:`CALIBRATION_SEED`), random asking's
probability matched there to the calls HULA made when scored, then each rule run over
``--episodes`` seeded episodes (episode ``i`` reset with ``i``); the runs of each rule are
pooled over the seeds (mean return, success and calls with 95% intervals over all their
episodes, as if independent: the spread between trained seeds is not in them). Each penalty
policy runs its own calls over ``episodes`` x the number of HULA policies, with the calls it
made in training. Evaluating rebuilds each policy's environment:
it imports the modules its artifact names (trust them).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hula_service.evaluate.curves import interval_text
from hula_service.evaluate.env_deployment import (
    AskRule,
    EnvEvaluator,
    Run,
    paired_difference,
    pool_runs,
)
from hula_service.policies.artifact import load_policy
from hula_service.policies.envpolicy import EnvDQNPolicy

RULES = ("hula", "random", "qgap")


def load_env_policy(path: str) -> EnvDQNPolicy:
    """The environment policy in ``path`` (``ValueError`` for a grid world's)."""
    policy = load_policy(path)
    if not isinstance(policy, EnvDQNPolicy):
        raise ValueError(f"{path}: not an environment policy")
    return policy


CALIBRATION_SEED = 1_000_000
"""First episode seed of the calibration runs (greedy trace, threshold and ``p`` matching):
apart from the scored episodes ``0..episodes-1``, so no rule is scored on its own fit."""

MatchedRuns = list[dict[str, Run]]
"""One policy's runs at matched calls: per target (in order), each rule's run."""


def matched_runs(
    path: str, targets: Sequence[float], *, episodes: int, calibration: int
) -> MatchedRuns:
    """For each target of calls, each rule's run of the HULA policy at ``path``."""
    out: MatchedRuns = []
    ev = EnvEvaluator(load_env_policy(path))
    try:
        greedy = ev.run(AskRule("never"), episodes=calibration, seed=CALIBRATION_SEED, record=True)
        if greedy.trace is None:
            raise ValueError("the greedy run recorded no trace")
        var, gap = greedy.trace.variance, greedy.trace.gap
        values = {"hula": np.asarray(var), "qgap": np.asarray(gap)}
        kw: dict[str, Any] = {"episodes": calibration, "seed": CALIBRATION_SEED, "budget": None}
        for goal in targets:
            row: dict[str, Run] = {}
            for kind in ("hula", "qgap"):
                t = ev.matched_threshold(kind, values[kind], goal, **kw)
                row[kind] = ev.run(AskRule(kind, t), episodes=episodes)
            made = row["hula"]
            want = float(made.calls.mean())
            start = want / max(float(made.steps.mean()), 1.0)
            p = ev.matched_random(want, start_p=start, **kw)
            row["random"] = ev.run(AskRule("random", p), episodes=episodes)
            out.append(row)
    finally:
        ev.close()
    return out


def pool_matched(
    per_policy: Sequence[MatchedRuns], targets: Sequence[float]
) -> list[dict[str, Any]]:
    """Each target's runs of each rule (:func:`matched_runs`, one per policy) pooled, and
    HULA's return less each other rule's, paired by episode (:func:`paired_difference`)."""
    for runs in per_policy:
        if len(runs) != len(targets):
            raise ValueError(f"{len(runs)} matched rows for {len(targets)} targets")
    rows = []
    for i, goal in enumerate(targets):
        row: dict[str, Any] = {
            "target_calls": goal,
            **{kind: pool_runs([runs[i][kind] for runs in per_policy]) for kind in RULES},
        }
        hula = [runs[i]["hula"] for runs in per_policy]
        for kind in ("qgap", "random"):
            other = [runs[i][kind] for runs in per_policy]
            row[f"hula_minus_{kind}"] = paired_difference(hula, other)
        rows.append(row)
    return rows


def matched(
    paths: Sequence[str], targets: Sequence[float], *, episodes: int, calibration: int
) -> list[dict[str, Any]]:
    """For each target of calls, each rule's runs over every HULA policy, pooled."""
    per_policy = [
        matched_runs(path, targets, episodes=episodes, calibration=calibration) for path in paths
    ]
    return pool_matched(per_policy, targets)


def penalty_point(path: str, *, episodes: int) -> dict[str, Any]:
    """The penalty policy at ``path`` run with its own calls, and the calls it made in training."""
    policy = load_env_policy(path)
    ev = EnvEvaluator(policy)
    try:
        run = ev.run(AskRule("penalty"), episodes=episodes)
    finally:
        ev.close()
    return {
        "policy": path,
        "call_cost": policy.settings.get("call_cost"),
        "training_calls": policy.stats.get("expert_calls"),
        **run.as_dict(),
    }


def penalties(paths: Sequence[str], *, episodes: int) -> list[dict[str, Any]]:
    return [penalty_point(path, episodes=episodes) for path in paths]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hula", nargs="+", required=True, help="HULA policies, one per seed")
    parser.add_argument("--penalty", nargs="*", default=[], help="penalty policies")
    parser.add_argument("--at-calls", default="1,2", help="targets of mean calls per episode")
    parser.add_argument("--episodes", type=int, default=334, help="episodes per policy and rule")
    parser.add_argument("--calibration", type=int, default=200, help="episodes to match calls")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    try:
        targets = [float(x) for x in args.at_calls.split(",")]
        result = {
            "matched": matched(
                args.hula, targets, episodes=args.episodes, calibration=args.calibration
            ),
            "penalty": penalties(args.penalty, episodes=args.episodes * len(args.hula)),
        }
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args.out.write_text(json.dumps(result, indent=2), encoding="utf-8")
    for row in result["matched"]:
        cells = []
        for kind in RULES:
            r = row[kind]
            m = r["mean_return"]
            cells.append(
                f"{kind} {interval_text(m)} "
                f"({r['mean_calls']['mean']:.2f} calls, {r['episodes']} episodes)"
            )
        d = row["hula_minus_qgap"]["mean_return"]
        cells.append(f"hula - qgap {interval_text(d, '+.4f')} (paired)")
        print(f"at {row['target_calls']:g} calls: " + "; ".join(cells))
    for r in result["penalty"]:
        m = r["mean_return"]
        print(
            f"penalty c={r['call_cost']}: {interval_text(m)} at "
            f"{r['mean_calls']['mean']:.2f} calls ({r['training_calls']} calls in training)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
