"""``hula-robot``: run episodes of a local grid world or Gymnasium environment, asking the
service what to do each step.

When the service says ``ask``, the expert moves instead: the world's built-in expert (its
shortest safe move from the true state), a person at the terminal (``--expert human``), or
people answering the service's help requests at its console (``--expert service``; a request
nobody answers in ``--expert-timeout`` seconds is refunded and the robot makes its own move).
With ``--expert service`` an env with an ``rgb_array`` render (Pendulum, MiniGrid, ...) is built
with ``render_mode="rgb_array"``, and each help request gets its render as a PNG, which the
person sees beside the numbers (the grid worlds have their map drawn instead).
The expert's move is reported to the service and made without slip; each episode's session
ends with its outcome. A summary (mean return, calls and success) is printed at the end.

A bad argument ends with one ``hula-robot: error: ...`` line on stderr and exit status 2, as in
``hula``; a run that fails on the way (no server, an error answer) exits with status 1.

The environments come from the ``hula-envs`` distribution (``pip install 'hula-client[envs]'``
brings it), imported when the program runs; the client modules themselves import nothing from
it, and without it ``hula-robot`` says what to install.

With ``--policy NAME`` alone, the robot drives what that policy was trained on: its world, or
its env spec as the service reports it (building that env imports the modules the spec names:
point the robot at a service you trust).

With ``--env ID`` (or ``--entry-point MODULE:CALLABLE``, or ``--env-spec FILE``) the robot runs
a Gymnasium environment instead, built as ``hula train --env`` builds it (the same options:
``--env-kwargs``, ``--wrapper``, ``--actions``, ``--slip``, ``--slip-actions``,
``--max-episode-steps``); the served policy must have been trained on exactly that environment.
The expert is ``hula_envs.experts.default_expert`` (MiniGrid's planner for MiniGrid), or
``--expert MODULE:CALLABLE``; its move is made through the slip wrapper's ``step_without_slip``.
For a policy with continuous actions (a ``Box`` env, such as ``--env Pendulum-v1``), each call
hands control to the expert for the policy's ``call_steps`` steps (:mod:`hula_client.control`).
An episode is a success where it terminates with a positive reward. Building the environment
imports the modules named: name only code you trust.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

from hula_client.client import HulaClient
from hula_client.control import run_box_episode
from hula_client.episodes import Episode, SessionTerms, ask_person, run_env_episode, run_episode
from hula_client.errors import HulaError, NotFound, RequestTimedOut, ServiceUnreachable
from hula_client.robot_args import HelpFormatter, Parser, cwd_importable, expert, number, whole

PROG = "hula-robot"
DESCRIPTION = (
    "Run episodes of a local grid world or Gymnasium environment, asking the HULA service at "
    "each step whether to act or to call an expert, and print the mean return, expert calls and "
    "success rate. An expert is the world's built-in one, you at the terminal, people at the "
    "service's console, or a function of your own (--env with --expert MODULE:CALLABLE)."
)
EPILOG = (
    "Exit status: 0 done, 1 a failure on the way (no server, an error answer), 2 a bad "
    "argument. Options that name MODULE:CALLABLE import MODULE (a file MODULE.py in the current "
    "directory, or an installed module): name only code you trust."
)
EXIT_FAILED, EXIT_USAGE = 1, 2
INSTALL_ENVS = "pip install 'hula-client[envs]'"
"""What brings the environments the robot drives (the hula-envs distribution and tqdm)."""


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description=DESCRIPTION, epilog=EPILOG, formatter_class=HelpFormatter)
    p.add_argument("--server", default="http://127.0.0.1:8000", help="the service's URL")
    p.add_argument(
        "--world",
        help="a built-in world (trap, shortcut, partial) or a map file (default: the world or "
        "env --policy was trained on; trap without --policy)",
    )
    p.add_argument(
        "--episodes",
        type=whole(1),
        default=20,
        metavar="N",
        help="episodes to run, each in a session of its own",
    )
    p.add_argument(
        "--budget", type=whole(0), default=3, metavar="N", help="expert calls per episode"
    )
    p.add_argument(
        "--policy",
        help="the served policy to ask (default: the world's name; a map file needs it unless "
        "a policy is served under the map file's name; --env needs it); alone, it names the "
        "environment too",
    )
    how = p.add_mutually_exclusive_group()
    how.add_argument(
        "--threshold",
        type=number(),
        help="ask where the variance is at least this (default: the threshold the service "
        "calibrates for --target-calls)",
    )
    how.add_argument(
        "--target-calls",
        type=number(),
        metavar="N",
        help="expected calls per episode (default: the budget)",
    )
    p.add_argument(
        "--api-key",
        default=os.environ.get("HULA_API_KEY"),
        help="the API key to send (default: $HULA_API_KEY; none for a service without keys)",
    )
    p.add_argument(
        "--expert",
        type=expert,
        default="builtin",
        help="who answers an ask: builtin (the world's shortest safe move; with --env the "
        "shipped expert of the env), human (you, at the terminal), or service (people at the "
        "service's console, who see the env's render where it has one; needs an API key of the "
        "robot role where the service has keys); "
        "with --env also MODULE:CALLABLE, a function of the env that returns the expert's "
        "action",
    )
    p.add_argument("--human", action="store_true", help="the same as --expert human")
    p.add_argument(
        "--expert-timeout",
        type=number(low=1.0),
        default=60.0,
        metavar="S",
        help="with --expert service: seconds a help request waits for an answer (then the "
        "call is refunded and the robot makes its own move)",
    )
    p.add_argument(
        "--stream",
        action="store_true",
        help="send the steps over one WebSocket per episode instead of a request each",
    )
    env = p.add_argument_group(
        "a Gymnasium environment instead of --world",
        "Built as hula train --env builds it, from the same options; the served policy must "
        "have been trained on exactly that environment. Without these and without --world, "
        "the robot drives the environment --policy was trained on.",
    )
    try:
        from hula_envs.envargs import add_env_arguments
    except ImportError:  # the client alone: say what brings them
        env.description = f"(not installed: {INSTALL_ENVS})"
    else:
        add_env_arguments(
            p,
            env.add_mutually_exclusive_group(),
            slip_help="probability that the robot's own move is replaced by a random one "
            "(default: 0)",
        )
    p.add_argument(
        "--seed",
        type=whole(0),
        default=0,
        help="seed of the first episode (a world's later episodes are unseeded; an env's "
        "episode i has seed + i)",
    )
    p.add_argument(
        "--timeout", type=number(positive=True), default=10.0, help="seconds per request"
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _no_such_policy(client: HulaClient, server: str, policy: str, *, map_file: bool) -> str:
    """The error for a policy the server lacks: what it looked for and what the server has."""
    try:
        served = ", ".join(sorted(p.name for p in client.list_policies())) or "none"
    except HulaError:
        served = "(could not list them)"
    message = f"the server at {server} has no policy named {policy!r} (it serves: {served})"
    if map_file:
        message += (
            "; a map file is not a policy name: say which served policy to ask with "
            "--policy NAME (e.g. the directory name of the policy trained on that map)"
        )
    return message


def _fetch_policy(client: HulaClient, server: str, policy: str, *, map_file: bool) -> Any:
    """The served policy's details, or the exit status once it has said why there are none."""
    try:
        return client.get_policy(name=policy)
    except NotFound:
        message = _no_such_policy(client, server, policy, map_file=map_file)
        print(f"{PROG}: error: {message}", file=sys.stderr)
        return EXIT_USAGE if map_file else EXIT_FAILED


def _client(args: argparse.Namespace) -> HulaClient:
    """A client of the service the options name."""
    return HulaClient(base_url=args.server, api_key=args.api_key, timeout=args.timeout)


def _failed(exc: HulaError, args: argparse.Namespace) -> int:
    """Say what went wrong with the service; the exit status."""
    message = _unreachable(exc, args) if isinstance(exc, ServiceUnreachable) else str(exc)
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return EXIT_FAILED


def _terms(
    args: argparse.Namespace, info: Any, policy: str, *, calibrated: bool = False
) -> SessionTerms | int:
    """The terms of the policy's episodes' sessions, from the options: its threshold or target
    calls (none for the penalty baseline, else ``--budget`` calls by default); with
    ``calibrated``, the exit status once it has said that a target needs a calibration the
    policy has not."""
    threshold, target = args.threshold, args.target_calls
    if info.algorithm == "penalty":
        threshold, target = None, None
    elif calibrated and threshold is None and not info.calibration:
        print(
            f"{PROG}: error: policy {policy!r} has no calibration: give --threshold "
            "(or make its table with `hula calibrate DIR` where it is served from, "
            "then restart the service)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    elif threshold is None and target is None:
        target = float(args.budget)
    return SessionTerms(
        policy=policy,
        budget=args.budget,
        threshold=threshold,
        target_calls=target,
        expert_timeout_s=args.expert_timeout,
        stream=args.stream,
    )


def _episodes(
    args: argparse.Namespace, policy: str, run: Callable[[int], Episode], *, quiet: bool
) -> list[Episode]:
    """``run(i)`` for each episode ``i``, behind a progress bar of the running means."""
    episodes: list[Episode] = []
    bar = _bar(args, policy, quiet=quiet)
    for i in bar:
        episodes.append(run(i))
        n = len(episodes)
        bar.set_postfix(
            ret=f"{sum(e.episode_return for e in episodes) / n:.1f}",
            calls=f"{sum(e.calls for e in episodes) / n:.2f}",
        )
    return episodes


def _bar(args: argparse.Namespace, policy: str, *, quiet: bool) -> Any:
    """The episodes' progress bar on stderr (none when ``quiet`` or stderr is no terminal)."""
    from tqdm import tqdm

    return tqdm(
        range(args.episodes),
        desc=f"{policy} episodes",
        unit="ep",
        file=sys.stderr,
        disable=quiet or not sys.stderr.isatty(),
    )


def _unreachable(exc: ServiceUnreachable, args: argparse.Namespace) -> str:
    """The error for a service that did not answer, with what to do."""
    if isinstance(exc, RequestTimedOut):
        return (
            f"the service at {args.server} did not answer within {args.timeout:g} s ({exc}): "
            "it may be busy; try again, or allow more with --timeout S"
        )
    return (
        f"no answer from the service at {args.server} ({exc}): is it running? Start it with "
        "`hula serve` (it listens on http://127.0.0.1:8000 unless given --host/--port), or "
        "point --server at the one that runs"
    )


def _main_env(args: argparse.Namespace, spec: Any, *, given_as: str | None = None) -> int:
    """Episodes of the Gymnasium environment of ``spec`` (an ``EnvSpec``), from the options or
    (``given_as``) from the served policy."""
    from hula_envs.envargs import expert_for, import_targets

    policy = args.policy
    if policy is None:
        print(f"{PROG}: error: --env needs --policy NAME (the served policy)", file=sys.stderr)
        return EXIT_USAGE
    try:  # a module not found: the option, and what to check
        import_targets(spec, given_as=given_as or (args.env_spec and f"--env-spec {args.env_spec}"))
    except ValueError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    mode = "human" if args.human else args.expert
    try:
        env = spec.make_env()
        if mode == "service" and "rgb_array" in (env.metadata.get("render_modes") or ()):
            env.close()  # built again with its render: the person sees what the robot sees
            env = spec.make_env(render_mode="rgb_array")
    except Exception as exc:  # whatever the named code raises
        print(f"{PROG}: error: cannot build the environment: {exc}", file=sys.stderr)
        return EXIT_USAGE
    expert: Callable[[Any], Any] | None = None
    if mode == "human":
        print(f"{PROG}: error: --expert human needs --world", file=sys.stderr)
        env.close()
        return EXIT_USAGE
    if mode != "service":
        how = (
            "pass --expert MODULE:CALLABLE, your function of the env that returns the expert's "
            "action (MODULE may be a file MODULE.py in the current directory), or --expert "
            "service for people at the service's console"
        )
        try:
            expert = expert_for(None if mode == "builtin" else mode, spec.make_env, how=how)
        except ValueError as exc:
            print(f"{PROG}: error: {exc}", file=sys.stderr)
            env.close()
            return EXIT_USAGE
    try:
        with _client(args) as client:
            info = _fetch_policy(client, args.server, policy, map_file=False)
            if isinstance(info, int):
                return info
            trained_on = _served_spec(info)
            if trained_on != spec:
                print(
                    f"{PROG}: error: policy {policy!r} was trained on "
                    f"{json.dumps(info.env) if info.env else info.world}, not on "
                    f"{spec.dumps()}: give its env options, or leave out the env options to "
                    "drive the env it was trained on",
                    file=sys.stderr,
                )
                return EXIT_USAGE
            terms = _terms(args, info, policy, calibrated=True)
            if isinstance(terms, int):
                return terms
            continuous = info.action_space is not None and info.action_space.continuous
            refused = _box_mismatch(env, info) if continuous else None
            if refused is not None:
                print(f"{PROG}: error: {refused}", file=sys.stderr)
                return EXIT_USAGE
            run = run_box_episode if continuous else run_env_episode
            episodes = _episodes(
                args,
                policy,
                lambda i: run(env, client, terms, expert=expert, seed=args.seed + i),
                quiet=args.quiet,
            )
    except HulaError as exc:
        return _failed(exc, args)
    finally:
        env.close()
    return _summary(
        args,
        episodes,
        policy=policy,
        where=spec.name,
        mode=mode,
    )


def _box_mismatch(env: Any, info: Any) -> str | None:
    """Why the env's actions are not the served policy's ``Box`` (``None``: they are)."""
    space, box = env.action_space, info.action_space
    shape = tuple(getattr(space, "shape", None) or ())
    if type(space).__name__ != "Box" or shape != tuple(box.shape or ()):
        return (
            f"policy {info.name!r} answers commands of shape {list(box.shape or ())}, but the "
            f"env's actions are {space}"
        )
    for name in ("low", "high"):  # a command within the env's bounds must be within the policy's
        env_bounds = [float(x) for x in getattr(space, name).ravel().tolist()]
        if box.low is not None and box.high is not None:
            served = list(getattr(box, name))
            if len(served) == len(env_bounds) and served != env_bounds:
                return (
                    f"policy {info.name!r} answers commands with {name} bounds {served}, but the "
                    f"env's are {env_bounds}"
                )
    return None


def main(argv: Sequence[str] | None = None) -> int:
    with cwd_importable():  # --expert mymod:fn finds mymod.py here, as with python -m
        return _main(argv)


def _served_spec(info: Any) -> Any:
    """The ``EnvSpec`` of a served policy trained on an environment; ``None`` for a world's."""
    from hula_envs.envspec import EnvSpec

    return None if info.env is None else EnvSpec.from_json(info.env)


def _policy_target(args: argparse.Namespace) -> Any:
    """What ``--policy`` alone was trained on: an ``EnvSpec``, a world's name, or the exit
    status once it has said why there is none."""
    from hula_envs.envspec import EnvSpecError
    from hula_envs.maps import BUILTIN_WORLDS

    try:
        with _client(args) as client:
            info = _fetch_policy(client, args.server, args.policy, map_file=False)
    except HulaError as exc:
        return _failed(exc, args)
    if isinstance(info, int):
        return info
    try:
        spec = _served_spec(info)
    except EnvSpecError as exc:
        print(f"{PROG}: error: policy {args.policy!r}'s env spec: {exc}", file=sys.stderr)
        return EXIT_FAILED
    if spec is not None:
        return spec
    if info.world in BUILTIN_WORLDS:
        return str(info.world)
    print(
        f"{PROG}: error: policy {args.policy!r} was trained on the map {info.world!r}: give its "
        "map file with --world FILE",
        file=sys.stderr,
    )
    return EXIT_USAGE


def _main(argv: Sequence[str] | None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        from hula_envs import envargs
    except ImportError as exc:
        print(
            f"{PROG}: error: the robot drives environments from the hula-envs distribution, "
            f"which is not installed here ({exc.name or exc}): {INSTALL_ENVS}",
            file=sys.stderr,
        )
        return EXIT_USAGE
    if envargs.env_given(args):
        if args.world is not None:
            print(f"{PROG}: error: give --world or an env, not both", file=sys.stderr)
            return EXIT_USAGE
        try:
            spec = envargs.env_spec(args)
        except ValueError as exc:
            print(f"{PROG}: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        return _main_env(args, spec)
    if args.env_options_given:
        print(f"{PROG}: error: {args.env_options_given[0]} applies to --env", file=sys.stderr)
        return EXIT_USAGE
    if args.world is None and args.policy is not None:  # what the policy was trained on
        target = _policy_target(args)
        if isinstance(target, int):
            return target
        if not isinstance(target, str):
            if args.slip is not None:
                print(
                    f"{PROG}: error: --slip with the policy's own env: give the env options "
                    "(or --env-spec) in full",
                    file=sys.stderr,
                )
                return EXIT_USAGE
            return _main_env(args, target, given_as=f"policy {args.policy!r}'s env")
        args.world = target
    args.world = args.world or "trap"
    if args.slip is not None:
        print(
            f"{PROG}: error: --slip applies to --env (a world slips as its map says)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    if ":" in args.expert:
        print(f"{PROG}: error: --expert MODULE:CALLABLE needs --env", file=sys.stderr)
        return EXIT_USAGE
    from hula_envs.gridworld import GridWorldEnv
    from hula_envs.maps import BUILTIN_WORLDS

    try:
        base = GridWorldEnv(args.world)
    except ValueError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    world = base.world
    builtin = args.world in BUILTIN_WORLDS
    env = base
    # A map file's world is named after the file (its stem): the one guess there is.
    policy = args.policy or (args.world if builtin else world.name)
    guessed_for_map = args.policy is None and not builtin

    def builtin_expert(state: int, robot_move: int) -> int:
        move = int(world.expert_action[state])
        return move if move >= 0 else robot_move  # no safe path: nothing better to do

    def person(state: int, robot_move: int) -> int:
        return ask_person(world, state, int(world.expert_action[state]))

    mode = "human" if args.human else args.expert
    experts = {"builtin": builtin_expert, "human": person, "service": None}
    try:
        with _client(args) as client:
            info = _fetch_policy(client, args.server, policy, map_file=guessed_for_map)
            if isinstance(info, int):
                return info
            if info.world_info is None:
                print(
                    f"{PROG}: error: policy {policy!r} is for the {info.world} environment, "
                    "not a world: run it with --env",
                    file=sys.stderr,
                )
                return EXIT_USAGE
            if (info.world_info.rows, info.world_info.cols) != (world.rows, world.cols):
                print(
                    f"{PROG}: error: policy {policy!r} is for the {info.world} world "
                    f"({info.world_info.rows}x{info.world_info.cols}), not {args.world!r}",
                    file=sys.stderr,
                )
                return EXIT_USAGE
            terms = _terms(args, info, policy)
            if isinstance(terms, int):
                return terms
            episodes = _episodes(
                args,
                policy,
                lambda i: run_episode(
                    env,
                    client,
                    terms,
                    expert=experts[mode],
                    seed=args.seed if i == 0 else None,
                    max_steps=world.max_episode_steps,
                ),
                quiet=args.quiet or mode == "human",
            )
    except HulaError as exc:
        return _failed(exc, args)
    except (EOFError, KeyboardInterrupt) as exc:
        print(f"{PROG}: stopped: {exc or 'interrupted'}", file=sys.stderr)
        return EXIT_FAILED
    return _summary(args, episodes, policy=policy, where=args.world, mode=mode)


def _summary(
    args: argparse.Namespace, episodes: list[Episode], *, policy: str, where: str, mode: str
) -> int:
    """Print the run's summary (JSON with ``--json``)."""
    n = len(episodes)
    summary = {
        "policy": policy,
        "world": where,
        "episodes": n,
        "budget": args.budget,
        "mean_return": sum(e.episode_return for e in episodes) / n,
        "mean_calls": sum(e.calls for e in episodes) / n,
        "success_rate": sum(e.success for e in episodes) / n,
        "mean_steps": sum(e.steps for e in episodes) / n,
        "expert": mode,
        "expert_moves": sum(
            e.calls if e.expert_steps is None else e.expert_steps for e in episodes
        ),
        "expired_requests": sum(e.expired for e in episodes),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{n} episodes of {where} with policy {policy}, budget {args.budget}:")
        print(f"  mean return        {summary['mean_return']:.2f}")
        print(f"  calls per episode  {summary['mean_calls']:.2f}")
        print(f"  success rate       {summary['success_rate']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
