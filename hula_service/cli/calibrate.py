"""``hula calibrate DIR``: the table of thresholds against expected calls, written beside an
artifact as ``calibration.json``, so that the service can answer ``target_calls`` for it.

A grid world's policy is calibrated exactly (the service would do so at start anyway; writing
the table saves that time). An environment's policy is calibrated by Monte Carlo over seeded
episodes, which rebuilds its environment and so imports the modules the artifact names (trust
it, as ``hula train --env`` did); the service itself never runs an environment, so without
this table it serves such a policy with ``threshold`` only.
"""

from __future__ import annotations

import argparse
from typing import Any

from hula_service.cli.argtypes import non_negative_int, positive_int, whole
from hula_service.cli.envevaluate import add_expert_argument

DEFAULT_POINTS = 20


def add_calibrate_parser(subparsers: Any) -> argparse.ArgumentParser:
    from hula_service.evaluate.calibration import ENV_EPISODES, ENV_SEED

    p: argparse.ArgumentParser = subparsers.add_parser(
        "calibrate",
        help="write a policy's table of thresholds against calls (calibration.json)",
        description="Write the policy's table of variance thresholds against expected expert "
        "calls per episode into DIR/calibration.json, so that the service can answer "
        "target_calls for it. A grid world's policy: exact. An environment's policy: Monte "
        "Carlo over seeded episodes, rebuilding its environment (which imports the modules its "
        "artifact names: trust it).",
    )
    p.add_argument("policy", help="artifact directory (the table is written into it)")
    p.add_argument(
        "--points",
        type=whole(2),
        default=DEFAULT_POINTS,
        metavar="P",
        help=f"thresholds in the table, at quantiles of the variance (default {DEFAULT_POINTS})",
    )
    p.add_argument(
        "--episodes",
        type=positive_int,
        metavar="K",
        help=f"env policies: Monte Carlo episodes of each point (default {ENV_EPISODES})",
    )
    p.add_argument(
        "--seed",
        type=non_negative_int,
        help=f"env policies: the first episode's seed (default {ENV_SEED}, apart from the "
        "seeds an evaluation scores)",
    )
    add_expert_argument(p)
    p.add_argument(
        "--horizon",
        type=positive_int,
        help="env policies: a step limit of each episode on top of the env's own (default: the "
        "env's own only)",
    )
    p.set_defaults(func=cmd_calibrate)
    return p


def cmd_calibrate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from hula_service.evaluate import calibration
    from hula_service.policies.artifact import load_policy
    from hula_service.policies.continuous import ContinuousPolicy
    from hula_service.policies.envpolicy import EnvDQNPolicy
    from hula_service.policies.policy import Policy

    path = Path(args.policy)
    policy = load_policy(path)
    if isinstance(policy, EnvDQNPolicy):
        from hula_envs.envargs import expert_for, import_targets

        import_targets(policy.env_spec, given_as=f"the env of {args.policy}")
        expert = expert_for(args.expert, policy.make_env)  # named by --expert, or the shipped one
        table = calibration.calibrate_env(
            policy,
            episodes=calibration.ENV_EPISODES if args.episodes is None else args.episodes,
            points=args.points,
            seed=calibration.ENV_SEED if args.seed is None else args.seed,
            expert=expert,
            max_steps=args.horizon,
            progress=True,
        )
    elif isinstance(policy, ContinuousPolicy):
        from hula_envs.envargs import expert_for, import_targets

        if args.horizon is not None:
            raise ValueError("--horizon applies to discrete environment policies")
        import_targets(policy.env_spec, given_as=f"the env of {args.policy}")
        table = calibration.calibrate_continuous(
            policy,
            episodes=calibration.ENV_EPISODES if args.episodes is None else args.episodes,
            points=args.points,
            seed=calibration.ENV_SEED if args.seed is None else args.seed,
            expert=expert_for(args.expert, policy.make_env),
            progress=True,
        )
    elif isinstance(policy, Policy):
        given = [
            f"--{k}"
            for k in ("episodes", "seed", "expert", "horizon")
            if getattr(args, k) is not None
        ]
        if given:
            raise ValueError(
                "a grid world's policy is calibrated exactly over its own world: "
                f"{', '.join(given)} apply to environment policies"
            )
        table = calibration.calibrate(policy, points=args.points)
    else:
        raise ValueError(f"{path}: a {type(policy).__name__} cannot be calibrated")
    out = calibration.write_cache(path, table)
    print(f"{out}: {len(table.points)} points (horizon {table.horizon})")
    for point in table.points:
        threshold = "never" if point.threshold is None else f"{point.threshold:.6g}"
        print(
            f"  threshold {threshold:>12}: {point.mean_calls:7.3f} calls, return "
            f"{point.mean_return:.3f}, success {point.success_rate:.3f}"
        )
    if not table.points:
        print("  (a penalty policy decides its own calls: no thresholds)")
    return 0
