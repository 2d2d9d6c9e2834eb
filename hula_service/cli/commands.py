"""The ``hula`` command: train, evaluate, inspect policies, and list worlds.

Every bad argument ends with one ``hula: error: ...`` line on stderr and exit status 2;
``hula train`` whose run did not learn ends with exit status 3 (:data:`EXIT_UNLEARNED`).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hula_envs.envargs import add_env_arguments
from hula_envs.maps import BUILTIN_WORLDS
from hula_envs.world import load_world
from hula_service.cli.argtypes import (
    OneLineParser,
    cwd_importable,
    finite_float,
    non_negative_int,
    positive_float,
    positive_int,
    run,
)
from hula_service.cli.envevaluate import (
    DEFAULT_EPISODES,
    add_env_evaluate_arguments,
    add_env_show_arguments,
    budget_text,
)


class CLIError(ValueError):
    """A user error: printed as one line, exit status 2 (:func:`~hula_service.cli.argtypes.run`)."""


EXIT_UNLEARNED = 3
"""Exit status of ``hula train`` when the run did not learn (its artifact is written all the
same), unless ``--allow-unlearned``."""

# --- commands ------------------------------------------------------------------------------


def cmd_worlds(args: argparse.Namespace) -> int:
    """List the built-in worlds: size, slip, start states, what the robot observes, and what
    each is for."""
    for name, b in BUILTIN_WORLDS.items():
        w = load_world(name)
        print(
            f"{name:<9} {w.rows}x{w.cols}  slip {w.slip:<4g} starts {len(w.start_states):>3}  "
            f"observation {w.observation:<8}  {b.description}"
        )
        if args.maps:
            print(w.draw())
    return 0


def _check_out(out: str, *, force: bool) -> None:
    """Refuse, before any training, to overwrite a policy (unless ``--force``) or a file."""
    from hula_service.policies.policy import POLICY_FILE, WEIGHTS_FILE

    path = Path(out)
    if path.exists() and not path.is_dir():
        raise CLIError(f"--out {out} is a file; the artifact is a directory")
    if not force and any((path / name).exists() for name in (POLICY_FILE, WEIGHTS_FILE)):
        raise CLIError(
            f"--out {out} already holds a policy: pass --force to overwrite it, or choose "
            "another directory"
        )


def cmd_train(args: argparse.Namespace) -> int:
    if args.world is None:
        return _train_env(args)
    given = [*args.env_options_given]
    only_env = (
        ("--num-envs", args.num_envs),
        ("--steps", args.steps),
        ("--return-scale", args.return_scale),
        ("--expert", args.expert),
    )
    given += [flag for flag, value in only_env if value is not None]
    if given:
        raise CLIError(f"{given[0]} applies to --env, not --world")
    window = load_world(args.world).observation == "window"  # seen through a window: DQN
    _check_out(args.out, force=args.force)
    if window and args.variance == "direct":
        raise CLIError(
            "--variance direct applies to tabular worlds and --env; a world seen "
            "through a window learns the second moment"
        )
    if args.call_cost is not None and args.algo != "penalty":
        raise CLIError("--call-cost applies to --algo penalty only")
    overrides: dict[str, Any] = {"world": args.world, "algo": args.algo, "seed": args.seed}
    for name in ("episodes", "call_cost", "variance", "slip"):
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    policy: Any
    if window:
        from hula_service.learn.dqn import DQNConfig
        from hula_service.learn.dqn import train as train_dqn

        policy = train_dqn(DQNConfig(**overrides), progress=not args.quiet)
    else:
        from hula_service.learn.tabular import TabularConfig
        from hula_service.learn.tabular import train as train_tabular

        if args.algo == "penalty":  # the authors' penalty schedule
            overrides.update(eps_start=0.6, eps_end=0.07)
        policy = train_tabular(TabularConfig(**overrides), progress=not args.quiet)
    return _saved(policy, args)


def _train_env(args: argparse.Namespace) -> int:
    """``hula train --env``: DQN HULA on a Gymnasium environment (imports what it names)."""
    from gymnasium.spaces import Box

    from hula_envs.envargs import env_spec, expert_for, import_targets

    if args.algo != "penalty" and (args.call_cost is not None or args.expert is not None):
        raise CLIError("--call-cost and --expert apply to --algo penalty only")
    spec = env_spec(args)
    _check_out(args.out, force=args.force)
    given_as = None if args.env_spec is None else f"--env-spec {args.env_spec}"
    import_targets(spec, given_as=given_as)  # a module not found: its option, what to check
    try:  # one copy first: a bad id, module or kwarg is one line, not a traceback
        probe = spec.make_env()
    except Exception as exc:  # whatever the named code raises
        raise CLIError(f"cannot build the environment {spec.name!r}: {exc}") from None
    continuous = isinstance(probe.action_space, Box)
    probe.close()
    if continuous:
        return _train_continuous(args, spec)
    if args.algo == "penalty":  # its expert, before training: the shipped one, or --expert
        expert_for(args.expert, spec.make_env)
    from hula_service.learn.dqn import DQNConfig, train_env

    overrides: dict[str, Any] = {"env": spec, "seed": args.seed, "algo": args.algo}
    names = ("episodes", "steps", "num_envs", "return_scale", "call_cost", "expert", "variance")
    for name in names:
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    policy = train_env(DQNConfig(**overrides), progress=not args.quiet)
    return _saved(policy, args)


def _train_continuous(args: argparse.Namespace, spec: Any) -> int:
    """``hula train --env`` on a ``Box`` action space: HULA's actor-critic (TD3 with an M
    critic, :mod:`hula_service.learn.actor_critic`)."""
    if args.episodes is not None:
        raise CLIError("--episodes applies to Discrete actions; a Box action space takes --steps")
    from hula_envs.envargs import expert_for
    from hula_service.learn.actor_critic import ContinuousConfig, train_continuous

    if args.algo == "penalty":  # its expert, before training: the shipped one, or --expert
        expert_for(args.expert, spec.make_env)

    overrides: dict[str, Any] = {"env": spec, "seed": args.seed, "algo": args.algo}
    for name in ("steps", "num_envs", "return_scale", "variance", "call_cost", "expert"):
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    try:
        config = ContinuousConfig(**overrides)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    policy = train_continuous(config, progress=not args.quiet)
    return _saved(policy, args)


def _saved(policy: Any, args: argparse.Namespace) -> int:
    """Save the artifact (always: a run that did not learn is kept to look at), print what
    was trained, and warn, with exit status 3, if it did not learn (unless allowed)."""
    from hula_service.cli.learning import summary, unlearned_warning
    from hula_service.policies.training import ALLOW_UNLEARNED

    if args.allow_unlearned:  # the service reads it: serve this artifact even if unlearned
        policy.stats[ALLOW_UNLEARNED] = True
    out = policy.save(args.out)
    s = policy.stats
    if _is_env(policy):
        print(summary(policy, out))
    else:
        print(
            f"trained {policy.algo} on {policy.name}: {s['episodes']} episodes, "
            f"{s['env_steps']} steps in {s['wall_time_s']:.1f} s, "
            f"{s['expert_calls']} expert calls in training -> {out}"
        )
    warning = unlearned_warning(policy, out, allowed=args.allow_unlearned)
    if not warning:
        return 0
    sys.stdout.flush()  # the summary first, then the warning, where both go to one terminal
    print(warning, file=sys.stderr)
    return 0 if args.allow_unlearned else EXIT_UNLEARNED


def _load(path: str) -> Any:
    """A grid world's policy (exact tables), or an environment policy (Monte Carlo)."""
    from hula_service.policies.artifact import load_policy

    return load_policy(path)


def _is_env(policy: Any) -> bool:
    from hula_service.policies.continuous import ContinuousPolicy
    from hula_service.policies.envpolicy import EnvDQNPolicy

    return isinstance(policy, EnvDQNPolicy | ContinuousPolicy)


def _is_continuous(policy: Any) -> bool:
    from hula_service.policies.continuous import ContinuousPolicy

    return isinstance(policy, ContinuousPolicy)


def _fmt(entry: Any) -> str:
    if isinstance(entry, dict):
        return f"{entry['mean']:.3f} [{entry['low']:.3f}, {entry['high']:.3f}]"
    return f"{entry:.3f}"


def cmd_evaluate(args: argparse.Namespace) -> int:
    """The deployment return, expert calls per episode and success rate of a policy that asks by
    a rule, within a budget of calls: exact (dynamic programming) or Monte Carlo for a grid
    world's policy; Monte Carlo over a curve of variance thresholds for an environment's policy,
    which rebuilds its environment (importing the modules its artifact names: trust it)."""
    if args.calls is not None:  # the old name of --top-states, which read like a call count
        print(
            "hula evaluate: warning: --calls is deprecated and will be removed: use --top-states "
            "(the same number of highest-variance states to call in)",
            file=sys.stderr,
        )
        args.top_states = args.calls
    policy = _load(args.policy)
    if _is_continuous(policy):
        from hula_service.cli.continuous_evaluate import (
            evaluate_continuous,
            print_continuous_summary,
        )

        result, print_summary = evaluate_continuous(args, policy), print_continuous_summary
    elif _is_env(policy):
        from hula_service.cli.envevaluate import evaluate_env, print_env_summary

        result, print_summary = evaluate_env(args, policy), print_env_summary
    else:
        result, print_summary = _evaluate_world(args, policy), _print_world_summary
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print_summary(args, policy, result)
    return 0


def _evaluate_world(args: argparse.Namespace, policy: Any) -> dict[str, Any]:
    """``hula evaluate`` of a grid world's policy: exact, or Monte Carlo with ``--episodes``."""
    from hula_service.evaluate.analysis import agreement, evaluate_rule
    from hula_service.evaluate.deployment import policy_rule

    rule = policy_rule(policy, threshold=args.threshold, top_states=args.top_states)
    horizon = args.horizon or policy.world.max_episode_steps
    result: dict[str, Any] = {
        "policy": args.policy,
        "world": policy.world.name,
        "algorithm": policy.algo,
        "rule": rule.name,
        "budget": args.budget,
        "horizon": horizon,
        **evaluate_rule(
            policy.world,
            rule,
            budget=args.budget,
            horizon=horizon,
            episodes=None if args.exact or args.episodes is None else args.episodes,
            seed=args.seed,
        ),
    }
    if policy.algo == "hula":
        result["agreement"] = agreement(policy)
    return result


def _print_world_summary(args: argparse.Namespace, policy: Any, result: dict[str, Any]) -> None:
    print(
        f"{policy.algo} on {policy.world.name}: rule {result['rule']}, "
        f"budget {budget_text(args.budget)}, "
        f"horizon {result['horizon']}, {result['method'].replace('_', ' ')}"
    )
    print(f"  mean return        {_fmt(result['mean_return'])}")
    print(f"  calls per episode  {_fmt(result['mean_calls'])}")
    print(f"  success rate       {_fmt(result['success_rate'])}")
    if "agreement" in result:
        a = result["agreement"]
        for key in ("top5", "top10"):
            if key in a:
                tie = (
                    "" if a[key]["tied_true"] <= 1 else f" ({a[key]['tied_true']} tied at the cut)"
                )
                print(f"  {key:<18} {a[key]['overlap']:.2f}{tie}")
        print(f"  spearman           {a['spearman']:.3f}")


def cmd_show(args: argparse.Namespace) -> int:
    """A grid world's policy: print its learned variance map beside the exact variance of its
    greedy policy. An environment's policy: draw its learning curve and, for MiniGrid, its
    variance map over a layout, as PNG files."""
    from hula_service.evaluate.analysis import true_variance, variance_map

    policy = _load(args.policy)
    if _is_env(policy):
        from hula_service.cli.envevaluate import show_env

        return show_env(args, policy)
    _, _, est = policy.per_state()
    true = true_variance(policy)
    left = variance_map(policy.world, est).splitlines()
    right = variance_map(policy.world, true).splitlines()
    width = max(len(line) for line in left)
    truth = "exact" if policy.world.observation == "position" else "pooled by window"
    print(f"{'learned variance':<{width}}   true variance of its greedy policy ({truth})")
    for a, b in zip(left, right, strict=True):
        print(f"{a:<{width}}   {b}")
    print(
        f"0-9: tenths of each map's maximum (learned {est.max():.0f}, true {true.max():.0f}); "
        "# obstacle, T trap, G goal"
    )
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """One episode of the PettingZoo robot/expert environment (hula_envs.hitl_gridworld_v0): a
    robot moving at random that calls the expert now and then, drawn as text with its return and
    calls."""
    import numpy as np

    from hula_envs import hitl_gridworld_v0

    world = load_world(args.world)
    env = hitl_gridworld_v0.env(world=world, budget=args.budget, render_mode="ansi")
    env.reset(seed=args.seed)
    rng = np.random.default_rng(args.seed)
    total = 0.0
    for agent in env.agent_iter(max_iter=2 * 60):
        obs, reward, term, trunc, info = env.last()
        if agent == "robot":
            total += reward
        if term or trunc:
            env.step(None)
            continue
        if agent == "expert":
            action = int(info["suggested_action"])
        else:
            mask = obs["action_mask"]
            action = 4 if mask[4] and rng.random() < 0.3 else int(rng.integers(0, 4))
        env.step(action)
    print(env.unwrapped.render())
    print(f"robot's return {total:g} with {env.unwrapped.calls} expert calls")
    env.close()
    return 0


# --- parser --------------------------------------------------------------------------------


def _add_command(
    sub: Any, run: Callable[[argparse.Namespace], int], about: str, description: str | None = None
) -> argparse.ArgumentParser:
    """Add the command that ``run`` runs, named after it (``cmd_show``: ``show``), with ``about``
    for its help and ``run``'s docstring for its description unless one is given."""
    p: argparse.ArgumentParser = sub.add_parser(
        run.__name__.removeprefix("cmd_"), help=about, description=description or run.__doc__
    )
    p.set_defaults(func=run)
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="hula",
        description="HULA: robots that learn when to ask a human for help. Train, evaluate and "
        "serve policies; 'hula COMMAND --help' shows each command's options.",
    )
    sub = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=OneLineParser
    )

    p = _add_command(sub, cmd_worlds, "list the built-in worlds")
    p.add_argument("--maps", action="store_true", help="also draw each map")

    p = _add_command(
        sub,
        cmd_train,
        "train a policy and write its artifact directory",
        description="Train a policy and write its artifact directory. Exit status: 0 trained, "
        f"2 a bad argument, {EXIT_UNLEARNED} the run did not learn (the artifact is written "
        "all the same, and the reasons printed; see --allow-unlearned).",
    )
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument(
        "--world", help="a built-in world (trap, shortcut, partial: see hula worlds) or a map file"
    )
    add_env_arguments(p, what)
    p.add_argument(
        "--algo",
        choices=["hula", "penalty"],
        default="hula",
        help="hula: learn the variance of the return, to ask where it is high; penalty: the "
        "baseline that learns an action calling the expert at a cost",
    )
    p.add_argument(
        "--variance",
        choices=["moment", "direct"],
        help="how HULA learns the variance: moment (the second moment M, read as M - Q^2, as "
        "in the paper) or direct (the variance itself, by TD; with --env by the law of total "
        "variance; not for a world seen through a window) (default: moment; direct for an env "
        "with continuous actions, whose returns are large beside their spread)",
    )
    p.add_argument(
        "--call-cost",
        type=finite_float,
        help="--algo penalty: penalty per expert call in training (default: 3 in a tabular "
        "world, 1 for DQN)",
    )
    budget = p.add_mutually_exclusive_group()
    budget.add_argument(
        "--episodes",
        type=positive_int,
        help="training episodes (default: the trainer's, for a world or an env)",
    )
    budget.add_argument(
        "--steps",
        type=positive_int,
        metavar="N",
        help="--env: train for N env steps, over all copies (default: the trainer's budget)",
    )
    p.add_argument(
        "--seed",
        type=non_negative_int,
        default=0,
        help="seeds the environment, the exploration and the initial weights",
    )
    p.add_argument(
        "--num-envs",
        type=positive_int,
        help="--env: copies stepped at once (default: 8 for Discrete actions, 1 for a Box)",
    )
    p.add_argument(
        "--expert",
        metavar="MODULE:CALLABLE",
        help="--env with --algo penalty: the expert called in training, a function of the env "
        "that returns its action; imported, and MODULE may be a file MODULE.py in the current "
        "directory (default: the shipped one for the env, MiniGrid's planner for MiniGrid)",
    )
    p.add_argument(
        "--return-scale",
        type=positive_float,
        help="--env: Q is learned in units of this return, about its largest (default: "
        "picked from the returns of the random warm-up steps)",
    )
    p.add_argument(
        "--out", required=True, help="artifact directory to write (policy.json and weights)"
    )
    p.add_argument("--force", action="store_true", help="overwrite a policy already in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--allow-unlearned",
        action="store_true",
        help=f"if the run did not learn, exit 0 rather than {EXIT_UNLEARNED} and mark the "
        "artifact servable (default: off; the service refuses it)",
    )

    p = _add_command(sub, cmd_evaluate, "deployment return, calls and success of a policy")
    p.add_argument("policy", help="artifact directory")
    rule = p.add_mutually_exclusive_group()
    rule.add_argument(
        "--top-states",
        type=non_negative_int,
        metavar="N",
        help="call the expert in the N states of highest estimated variance (grid worlds; "
        "default: a world's policy calls nowhere unless --threshold)",
    )
    # The old name of --top-states, hidden: cmd_evaluate warns and takes it for --top-states.
    rule.add_argument("--calls", type=non_negative_int, metavar="N", help=argparse.SUPPRESS)
    rule.add_argument(
        "--threshold",
        type=finite_float,
        metavar="EPS",
        help="call the expert where the estimated variance >= EPS (default: a world's policy "
        "calls nowhere; an environment's is evaluated over a curve of thresholds)",
    )
    p.add_argument(
        "--budget", type=non_negative_int, help="expert calls per episode (default: unlimited)"
    )
    how = p.add_mutually_exclusive_group()
    how.add_argument("--exact", action="store_true", help="exact dynamic programming (default)")
    how.add_argument(
        "--episodes",
        type=positive_int,
        metavar="K",
        help=f"Monte Carlo with K episodes (default: exact for a world's policy, "
        f"{DEFAULT_EPISODES} for an environment's)",
    )
    p.add_argument("--horizon", type=positive_int, help="steps per episode (default: the world's)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="Monte Carlo seed")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_env_evaluate_arguments(p)

    p = _add_command(
        sub,
        cmd_show,
        "draw the learned variance map next to the exact one; an env policy's learning curve",
    )
    p.add_argument("policy", help="artifact directory")
    add_env_show_arguments(p)

    p = _add_command(sub, cmd_demo, "one episode of the robot/expert environment, drawn as text")
    p.add_argument(
        "--world", default="trap", help="a built-in world (trap, shortcut, partial) or a map file"
    )
    p.add_argument(
        "--budget", type=non_negative_int, default=3, help="expert calls the robot may make"
    )
    p.add_argument(
        "--seed",
        type=non_negative_int,
        default=0,
        help="seeds the world and the robot's random moves",
    )

    from hula_service.cli.calibrate import add_calibrate_parser
    from hula_service.cli.database import add_db_parser
    from hula_service.cli.reproduce import add_parser as add_reproduce_parser
    from hula_service.cli.serve import add_keys_parser, add_serve_parser, add_sessions_parser

    add_calibrate_parser(sub)
    add_reproduce_parser(sub)
    add_serve_parser(sub)
    add_keys_parser(sub)
    add_sessions_parser(sub)
    add_db_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    with cwd_importable():  # --expert mymod:fn finds mymod.py here, as with python -m
        return run(build_parser().parse_args(argv), prog="hula")


if __name__ == "__main__":
    sys.exit(main())
