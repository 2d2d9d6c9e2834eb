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

from hula_service.cli.argtypes import non_negative_int, positive_int, whole
from hula_service.evaluate.curves import interval_text
from hula_service.policies.continuous import ContinuousPolicy

DEFAULT_EPISODES = 500
DEFAULT_SHOW_FILE = "variance.png"
DEFAULT_CURVE_FILE = "learning-curve.png"


def add_expert_argument(p: argparse.ArgumentParser) -> None:
    """``--expert MODULE:CALLABLE``, of the env evaluation and of calibration."""
    p.add_argument(
        "--expert",
        metavar="MODULE:CALLABLE",
        help="env policies: the expert, a function of the env that returns its action; imported, "
        "and MODULE may be a file MODULE.py in the current directory (default: the shipped "
        "one for the env, MiniGrid's planner for MiniGrid)",
    )


def add_env_evaluate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", metavar="FILE", help="env policies: write the result as JSON to FILE")
    p.add_argument("--plot", metavar="PNG", help="env policies: draw the deployment curve to PNG")
    add_expert_argument(p)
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
        help="env policies: also HULA, Q-gap and random asking matched to these mean calls "
        "(default: none; continuous policies: 1,2, with the critics' disagreement for Q-gap)",
    )
    p.add_argument(
        "--penalty",
        action="append",
        metavar="DIR",
        help="continuous policies: a penalty agent of the same env (hula train --algo penalty), "
        "scored on the same episodes at the calls it makes; repeatable, one per call cost",
    )
    p.add_argument(
        "--truth-states",
        type=non_negative_int,
        default=0,
        metavar="N",
        help="continuous policies: also the learned variance's Spearman correlation with the "
        "Monte Carlo variance at N states along the policy's episodes (default: 0, none; 200 "
        "takes minutes)",
    )
    p.add_argument(
        "--truth-rollouts",
        type=whole(4),
        default=32,
        metavar="K",
        help="continuous policies, with --truth-states: rollouts from each state (default: 32; "
        "at least 4: the two halves' agreement is printed as the Monte Carlo's reliability)",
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
        help=f"env policies: the MiniGrid variance map to write, or a continuous policy's "
        f"variance along one episode (default {DEFAULT_SHOW_FILE})",
    )
    p.add_argument(
        "--curve",
        metavar="PNG",
        help=f"env policies: where to draw the learning curve (default {DEFAULT_CURVE_FILE} "
        "beside --out)",
    )
    p.add_argument(
        "--seed",
        type=non_negative_int,
        default=0,
        help="env policies: the layout's seed (a continuous policy's: the episode's)",
    )


def budget_text(budget: int | None) -> str:
    """A budget of expert calls per episode, as a summary line says it."""
    return "unlimited" if budget is None else str(budget)


def _row(point: dict[str, Any]) -> str:
    calls, ret = interval_text(point["mean_calls"]), interval_text(point["mean_return"])
    success = interval_text(point["success_rate"])
    return f"  {point['name']:<28} calls {calls:<24} return {ret:<24} success {success}"


def evaluate_env(args: argparse.Namespace, policy: Any) -> dict[str, Any]:
    """``hula evaluate`` of an env policy: its result, written to ``--out`` and drawn in
    ``--plot`` where given."""
    from hula_envs.envargs import expert_for, import_targets
    from hula_service.evaluate.env_deployment import AskRule, EnvEvaluator

    if args.top_states is not None or args.exact:
        raise ValueError(
            "an env policy is evaluated by Monte Carlo over thresholds: --top-states and "
            "--exact apply to grid worlds' policies"
        )
    if args.threshold is not None and policy.algo == "penalty":
        raise ValueError("a penalty policy decides its own calls: --threshold applies to HULA")
    import_targets(policy.env_spec, given_as=f"the env of {args.policy}")
    expert = expert_for(args.expert, policy.make_env)  # named by --expert, or the shipped one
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
    result = {"policy": args.policy, **result, "exact": exact_variance(policy)}
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    if args.plot:
        from hula_service.evaluate.env_figures import draw_curve

        draw_curve(result, args.plot)
    return result


def print_env_summary(args: argparse.Namespace, policy: Any, result: dict[str, Any]) -> None:
    """:func:`evaluate_env`'s result as text: a line a rule, then what it wrote."""
    episodes = args.episodes or DEFAULT_EPISODES
    print(
        f"{policy.algo} on {policy.name}: {episodes} episodes (seeds {args.seed}..."
        f"{args.seed + episodes - 1}), budget {budget_text(args.budget)}, 95% intervals"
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
        print(f"    hula - qgap return {interval_text(d, '+.4f')} (paired by episode)")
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
    for line in _exact_lines(result["exact"]):
        print(line)
    for path in (args.out, args.plot):
        if path:
            print(f"wrote {path}")


EXACT_LABEL = "exact variance (toy-text P table)"


def exact_variance(policy: Any) -> dict[str, Any] | None:
    """The learned variance against the exact one where the policy's env publishes a ``P``
    table (:func:`~hula_service.evaluate.toytext.toytext_agreement`); ``None`` where it has
    none, ``{"skipped": why}`` for a penalty policy or a table that cannot be read (a wrapper
    that may change it, say): the Monte Carlo evaluation stands either way."""
    from hula_service.evaluate.toytext import has_transition_table, toytext_agreement

    env = policy.make_env()
    try:
        if not has_transition_table(env):
            return None
        if policy.algo == "penalty":
            return {"skipped": "a penalty policy's moments include its expert calls"}
        return toytext_agreement(policy, env=env)
    except ValueError as exc:
        return {"skipped": str(exc)}
    finally:
        env.close()


def _exact_lines(exact: dict[str, Any] | None) -> list[str]:
    """The exact agreement: Spearman over the reachable states, then a line per horizon."""
    if not exact:
        return []
    if "skipped" in exact:
        return [f"  {EXACT_LABEL}: skipped, {exact['skipped']}"]

    def rho(e: dict[str, Any], name: str = "spearman") -> str:
        return "n/a" if e[name] is None else f"{e[name]:.3f}"

    def horizon(e: dict[str, Any]) -> str:
        if e["horizon"] == "infinite":
            return f"    as the variance of the unbounded return (gamma {exact['gamma']:g})"
        limit = exact["max_episode_steps"]
        return f"    as the variance of the return cut at the episode limit ({limit} steps)"

    why = f" ({exact['undefined']})" if exact["undefined"] else ""
    lines = [
        f"  {EXACT_LABEL}: spearman {rho(exact)} over {exact['reachable_states']} reachable "
        f"states{why}",
        f"{horizon(exact)}: pearson {rho(exact, 'pearson')}, "
        f"mean abs error {exact['mean_abs_error']:.4g}",
    ]
    other = exact.get("alternative")
    if other:
        lines.append(f"{horizon(other)} instead: spearman {rho(other)}")
    return lines


def show_env(args: argparse.Namespace, policy: Any) -> int:
    """The learning curve, then (MiniGrid only) the variance map; a note for what cannot be
    drawn, and an error only if neither can."""
    from hula_service.evaluate.env_figures import draw_variance_map, minigrid_variance_map

    out_path = Path(args.out)
    curve_path = Path(args.curve) if args.curve else out_path.with_name(DEFAULT_CURVE_FILE)
    if curve_path.resolve() == out_path.resolve():
        raise ValueError(f"--curve and --out both name {out_path}: give them different files")
    drew = _show_curve(args.policy, policy, curve_path)
    if isinstance(policy, ContinuousPolicy):
        try:
            return _show_trace(policy, out_path, seed=args.seed)
        except Exception as exc:  # the env's own code runs here: whatever it raises
            if not drew:
                raise ValueError(f"nothing to draw for {args.policy}: {exc}") from None
            print(f"no episode drawn: {exc}")
            return 0
    try:
        vmap = minigrid_variance_map(policy, seed=args.seed)
    except Exception as exc:  # the env's own code runs here: whatever it raises skips the map
        if not drew:
            raise ValueError(f"nothing to draw for {args.policy}: {exc}") from None
        print(f"no variance map: {exc}")
        return 0
    out = draw_variance_map(vmap, args.out, title=f"{policy.name}, layout of seed {args.seed}")
    print(
        f"wrote {out}: learned variance of {policy.name} over the free cells of the layout of "
        f"seed {args.seed} (largest over the 4 directions: {float(_nanmax(vmap.variance)):.3g})"
    )
    return 0


def _show_trace(policy: ContinuousPolicy, path: Path, *, seed: int) -> int:
    """A continuous policy's episode: reward, variance and disagreement by step."""
    from hula_service.evaluate.continuous_figures import (
        describe,
        draw_episode_trace,
        episode_trace,
    )

    trace = episode_trace(policy, seed=seed)
    out = draw_episode_trace(trace, path, title=f"{policy.name}, episode of seed {seed}")
    d = describe(trace)
    print(
        f"wrote {out}: one episode of {policy.name} alone (seed {seed}, {d['steps']} steps, "
        f"return {d['return']:.1f}); learned variance by step, median {d['median_variance']:.3g}, "
        f"highest {d['peak_variance']:.3g} at step {d['peak_step']}"
    )
    return 0


def _show_curve(where: str, policy: Any, path: Path) -> bool:
    """Draw the learning curve of ``policy`` to ``path`` and say so; or say why not."""
    from hula_service.cli.learning import draw_learning_curve, learning_curve

    try:
        curve = learning_curve(policy.stats)
    except ValueError as exc:
        print(f"no learning curve: {where}'s {exc}")
        return False
    if curve is None or not curve.env_steps:
        print(
            f"no learning curve: {where} was trained before hula train recorded one "
            "(retrain it to get one)"
        )
        return False
    random_return = policy.stats.get("random_return")
    if not isinstance(random_return, int | float) or not math.isfinite(random_return):
        random_return = None
    out = draw_learning_curve(
        curve, path, title=f"{policy.algo} on {policy.name}", random_return=random_return
    )
    known = [v for v in curve.mean_return if v is not None]
    last = f", mean return {known[-1]:.3f} at the end" if known else ""
    base = "" if random_return is None else f" (random actions {random_return:.3f})"
    print(
        f"wrote {out}: learning curve of {policy.name} over {curve.env_steps[-1]:,} env steps"
        f"{last}{base}"
    )
    return True


def _nanmax(values: Any) -> float:
    import numpy as np

    return float(np.nanmax(values)) if np.isfinite(values).any() else math.nan
