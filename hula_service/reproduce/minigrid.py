"""HULA against random asking and the Q-gap heuristic at matched calls, pooled over seeds.

    python -m hula_service.reproduce.minigrid --hula runs/hula0 runs/hula1 runs/hula2 \\
        --penalty runs/pen0.02 runs/pen0.05 runs/pen0.2 --episodes 334 --out lavagap.json

For each HULA policy (one per training seed) and each target of mean calls per episode
(``--at-calls``, default 1 and 2): HULA's and the Q-gap's thresholds matched to the target on
the first episodes, random asking's probability matched to HULA's calls there, then each rule
run over ``--episodes`` seeded episodes (episode ``i`` reset with ``i``); the runs of each rule
are pooled over the seeds (mean return, success and calls with 95% intervals over all their
episodes). Each penalty policy runs its own calls over ``episodes`` x the number of HULA
policies, with the calls it made in training. Evaluating rebuilds each policy's environment:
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

from hula_service.evaluate.env_deployment import AskRule, EnvEvaluator, Run, pool_runs
from hula_service.policies.artifact import load_policy
from hula_service.policies.envpolicy import EnvDQNPolicy

RULES = ("hula", "random", "qgap")


def _policy(path: str) -> EnvDQNPolicy:
    policy = load_policy(path)
    if not isinstance(policy, EnvDQNPolicy):
        raise ValueError(f"{path}: not an environment policy")
    return policy


def matched(
    paths: Sequence[str], targets: Sequence[float], *, episodes: int, calibration: int
) -> list[dict[str, Any]]:
    """For each target of calls, each rule's runs over every HULA policy, pooled."""
    runs: dict[tuple[float, str], list[Run]] = {}
    for path in paths:
        ev = EnvEvaluator(_policy(path))
        try:
            greedy = ev.run(AskRule("never"), episodes=calibration, record=True)
            if greedy.trace is None:
                raise ValueError("the greedy run recorded no trace")
            var, gap = greedy.trace.variance, greedy.trace.gap
            values = {"hula": np.asarray(var), "qgap": np.asarray(gap)}
            kw: dict[str, Any] = {"episodes": calibration, "seed": 0, "budget": None}
            for goal in targets:
                for kind in ("hula", "qgap"):
                    t = ev.matched_threshold(kind, values[kind], goal, **kw)
                    runs.setdefault((goal, kind), []).append(
                        ev.run(AskRule(kind, t), episodes=episodes)
                    )
                made = runs[(goal, "hula")][-1]
                want = float(made.calls.mean())
                start = want / max(float(made.steps.mean()), 1.0)
                p = ev.matched_random(want, start_p=start, **kw)
                runs.setdefault((goal, "random"), []).append(
                    ev.run(AskRule("random", p), episodes=episodes)
                )
        finally:
            ev.close()
    return [
        {"target_calls": goal, **{kind: pool_runs(runs[(goal, kind)]) for kind in RULES}}
        for goal in targets
    ]


def penalties(paths: Sequence[str], *, episodes: int) -> list[dict[str, Any]]:
    out = []
    for path in paths:
        policy = _policy(path)
        ev = EnvEvaluator(policy)
        try:
            run = ev.run(AskRule("penalty"), episodes=episodes)
        finally:
            ev.close()
        out.append(
            {
                "policy": path,
                "call_cost": policy.settings.get("call_cost"),
                "training_calls": policy.stats.get("expert_calls"),
                **run.as_dict(),
            }
        )
    return out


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
                f"{kind} {m['mean']:.3f} [{m['low']:.3f}, {m['high']:.3f}] "
                f"({r['mean_calls']['mean']:.2f} calls, {r['episodes']} episodes)"
            )
        print(f"at {row['target_calls']:g} calls: " + "; ".join(cells))
    for r in result["penalty"]:
        m = r["mean_return"]
        print(
            f"penalty c={r['call_cost']}: {m['mean']:.3f} [{m['low']:.3f}, {m['high']:.3f}] at "
            f"{r['mean_calls']['mean']:.2f} calls ({r['training_calls']} calls in training)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
