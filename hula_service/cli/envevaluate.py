"""``hula evaluate`` and ``hula show`` on an environment policy (``hula train --env ...``).

Evaluating one rebuilds its environment, which imports the modules its artifact names: the
command runs them, as ``hula train --env`` did.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from hula_service.cli.argtypes import non_negative_int, positive_int

DEFAULT_EPISODES = 500
DEFAULT_SHOW_FILE = "variance.png"


def add_env_evaluate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", metavar="FILE", help="env policies: write the result as JSON to FILE")
    p.add_argument("--plot", metavar="PNG", help="env policies: draw the deployment curve to PNG")
    p.add_argument(
        "--expert",
        metavar="MODULE:CALLABLE",
        help="env policies: the expert (default: the shipped one, MiniGrid's planner); imported",
    )
    p.add_argument(
        "--min-visits",
        type=positive_int,
        default=30,
        metavar="K",
        help="env policies: agreement over observations seen at least K times (default 30)",
    )
    p.add_argument(
        "--at-calls",
        type=_targets,
        default=[],
        metavar="C1,C2",
        help="env policies: also HULA, Q-gap and random asking matched to these mean calls",
    )


def _targets(text: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers like 1,2, got {text!r}") from None
    if any(not math.isfinite(v) or v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected numbers >= 0, got {text!r}")
    return values


def add_env_show_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--out",
        metavar="PNG",
        default=DEFAULT_SHOW_FILE,
        help=f"env policies: the picture to write (default {DEFAULT_SHOW_FILE})",
    )
    p.add_argument(
        "--seed", type=non_negative_int, default=0, help="env policies: the layout's seed"
    )


def _fmt(e: dict[str, Any]) -> str:
    return f"{e['mean']:.3f} [{e['low']:.3f}, {e['high']:.3f}]"


def _row(point: dict[str, Any]) -> str:
    return (
        f"  {point['name']:<28} calls {_fmt(point['mean_calls']):<24} "
        f"return {_fmt(point['mean_return']):<24} success {_fmt(point['success_rate'])}"
    )


def evaluate_env(args: argparse.Namespace, policy: Any) -> int:
    from hula_envs.experts import load_expert
    from hula_service.evaluate.env_deployment import AskRule, EnvEvaluator

    if args.top_states is not None or args.exact:
        raise ValueError(
            "an env policy is evaluated by Monte Carlo over thresholds: --top-states and "
            "--exact apply to grid worlds' policies"
        )
    if args.threshold is not None and policy.algo == "penalty":
        raise ValueError("a penalty policy decides its own calls: --threshold applies to HULA")
    expert = load_expert(args.expert) if args.expert else None
    episodes = args.episodes or DEFAULT_EPISODES
    evaluator = EnvEvaluator(policy, expert=expert, max_steps=args.horizon)
    try:
        if args.threshold is not None:
            kw: dict[str, Any] = {"episodes": episodes, "seed": args.seed, "budget": args.budget}
            greedy = evaluator.run(AskRule("never"), progress=True, **kw)
            point = evaluator.run(AskRule("hula", args.threshold), progress=True, **kw)
            result: dict[str, Any] = {
                "env": policy.name,
                "algorithm": str(policy.algo),
                "episodes": episodes,
                "seed": args.seed,
                "budget": args.budget,
                "no_expert": greedy.as_dict(),
                "curves": {"hula": [point.as_dict()]},
                "agreement": None,
            }
        else:
            result = evaluator.curve(
                episodes=episodes,
                seed=args.seed,
                budget=args.budget,
                min_visits=args.min_visits,
                at_calls=args.at_calls,
                progress=True,
            )
    finally:
        evaluator.close()
    result = {"policy": args.policy, **result}
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    if args.plot:
        from hula_service.evaluate.env_figures import draw_curve

        draw_curve(result, args.plot)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    budget = "unlimited" if args.budget is None else str(args.budget)
    print(
        f"{policy.algo} on {policy.name}: {episodes} episodes (seeds {args.seed}..."
        f"{args.seed + episodes - 1}), budget {budget}, 95% intervals"
    )
    print(_row(result["no_expert"]))
    for points in result["curves"].values():
        for point in points:
            print(_row(point))
    for row in result.get("at_calls") or []:
        print(f"  at {row['target_calls']:g} mean calls per episode:")
        for kind in ("hula", "qgap", "random"):
            print("  " + _row(row[kind]))
        d = row["hula_minus_qgap"]["mean_return"]
        print(
            f"    hula - qgap return {d['mean']:+.4f} [{d['low']:+.4f}, {d['high']:+.4f}] "
            "(paired by episode)"
        )
    a = result.get("agreement")
    if a:
        print(
            f"  agreement over {a['observations_used']} of {a['observations_seen']} observations"
            f" seen >= {a['min_visits']} times ({a['visits_used']} visits):"
        )
        for key in ("top5", "top10"):
            if key in a:
                print(
                    f"    {key:<6} row-major {a[key]['overlap']:.2f}, "
                    f"tie-aware {a[key]['overlap_tie_aware']:.2f}"
                )
        rho = a["spearman"]
        print(f"    spearman {'n/a' if rho is None or math.isnan(rho) else f'{rho:.3f}'}")
    for path in (args.out, args.plot):
        if path:
            print(f"wrote {path}")
    return 0


def show_env(args: argparse.Namespace, policy: Any) -> int:
    from hula_service.evaluate.env_figures import draw_variance_map, minigrid_variance_map

    vmap = minigrid_variance_map(policy, seed=args.seed)
    out = draw_variance_map(vmap, args.out, title=f"{policy.name}, layout of seed {args.seed}")
    print(
        f"wrote {out}: learned variance of {policy.name} over the free cells of the layout of "
        f"seed {args.seed} (largest over the 4 directions: {float(_nanmax(vmap.variance)):.3g})"
    )
    return 0


def _nanmax(values: Any) -> float:
    import numpy as np

    return float(np.nanmax(values)) if np.isfinite(values).any() else math.nan
