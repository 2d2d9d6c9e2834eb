"""``hula-robot``: run episodes of a local grid world, asking the service what to do each step.

When the service says ``ask``, the expert moves instead: the world's built-in expert (its
shortest safe move from the true state), or a person at the terminal with ``--human``. The
expert's move is reported to the service and made without slip; each episode's session ends
with its outcome. A summary (mean return, calls and success) is printed at the end.

The environments come from the ``hula`` distribution's ``hula_envs`` package, imported when
the program runs; the client modules themselves import nothing from it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from hula_client.client import HulaClient
from hula_client.errors import HulaError

EXIT_FAILED, EXIT_USAGE = 1, 2
KEYS = {"w": 0, "up": 0, "s": 1, "down": 1, "a": 2, "left": 2, "d": 3, "right": 3}


@dataclass(frozen=True)
class Episode:
    episode_return: float
    calls: int
    success: bool
    steps: int


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hula-robot", description=__doc__.splitlines()[0])
    p.add_argument("--server", default="http://127.0.0.1:8000", help="the service's URL")
    p.add_argument("--world", default="trap", help="trap, shortcut, partial, or a map file")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--budget", type=int, default=3, help="expert calls per episode")
    p.add_argument("--policy", help="the served policy to ask (default: the world's name)")
    how = p.add_mutually_exclusive_group()
    how.add_argument("--threshold", type=float, help="ask where the variance is at least this")
    how.add_argument(
        "--target-calls", type=float, help="expected calls per episode (default: the budget)"
    )
    p.add_argument("--api-key", default=os.environ.get("HULA_API_KEY"), help="or HULA_API_KEY")
    p.add_argument("--human", action="store_true", help="you are the expert, at the terminal")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timeout", type=float, default=10.0, help="seconds per request")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _ask_person(world: Any, state: int, suggested: int) -> int:
    marks = {state: "R"}
    print(world.draw(marks), file=sys.stderr)
    while True:
        print(
            "the robot asks for help: move [w/a/s/d, up/down/left/right]? ",
            end="",
            file=sys.stderr,
            flush=True,
        )
        line = sys.stdin.readline()
        if not line:
            raise EOFError("no answer from the terminal")
        answer = line.strip().lower()
        if answer in KEYS:
            return KEYS[answer]
        if not answer and suggested >= 0:
            return suggested


def run_episode(
    env: Any,
    client: HulaClient,
    *,
    policy: str,
    budget: int,
    threshold: float | None,
    target_calls: float | None,
    expert: Callable[[int, int], int],
    seed: int | None,
) -> Episode:
    """One episode in its own session; ``expert(state, robot_move)`` gives the expert's move."""
    from hula_envs.cells import GOAL

    world = env.unwrapped.world
    obs, info = env.reset(seed=seed)
    session = client.create_session(
        policy=policy, budget=budget, threshold=threshold, target_calls=target_calls
    )
    total, calls, steps, success = 0.0, 0, 0, False
    while True:
        result = session.step(obs)
        move = result.action
        if result.ask:
            move = expert(int(info["state"]), result.action)
            session.report_expert(move)
            calls += 1
            env.unwrapped.exact_next_step()  # the expert's move does not slip
        obs, reward, terminated, truncated, info = env.step(move)
        total += float(reward)
        steps += 1
        if terminated or truncated:
            success = bool(terminated and world.grid.reshape(-1)[int(info["state"])] == GOAL)
            break
    session.end(episode_return=total, success=success, steps=steps)
    return Episode(episode_return=total, calls=calls, success=success, steps=steps)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.episodes < 1 or args.budget < 0:
        print("hula-robot: error: --episodes must be >= 1 and --budget >= 0", file=sys.stderr)
        return EXIT_USAGE
    try:
        import gymnasium
        from tqdm import tqdm

        from hula_envs.gridworld import GridWorldEnv
        from hula_envs.maps import BUILTIN_WORLDS
    except ImportError as exc:
        print(
            f"hula-robot: error: the robot needs the hula distribution's envs: {exc}",
            file=sys.stderr,
        )
        return EXIT_USAGE
    try:
        base = GridWorldEnv(args.world)
    except ValueError as exc:
        print(f"hula-robot: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    world = base.world
    limit = BUILTIN_WORLDS[args.world].max_episode_steps if args.world in BUILTIN_WORLDS else 200
    env = gymnasium.wrappers.TimeLimit(base, max_episode_steps=limit)
    policy = args.policy or args.world

    def builtin_expert(state: int, robot_move: int) -> int:
        move = int(world.expert_action[state])
        return move if move >= 0 else robot_move  # no safe path: nothing better to do

    def person(state: int, robot_move: int) -> int:
        return _ask_person(world, state, int(world.expert_action[state]))

    episodes: list[Episode] = []
    try:
        with HulaClient(base_url=args.server, api_key=args.api_key, timeout=args.timeout) as client:
            info = client.get_policy(name=policy)
            if (info.world_info.rows, info.world_info.cols) != (world.rows, world.cols):
                print(
                    f"hula-robot: error: policy {policy!r} is for the {info.world} world "
                    f"({info.world_info.rows}x{info.world_info.cols}), not {args.world!r}",
                    file=sys.stderr,
                )
                return EXIT_USAGE
            threshold, target = args.threshold, args.target_calls
            if info.algorithm == "penalty":
                threshold = target = None
            elif threshold is None and target is None:
                target = float(args.budget)
            bar = tqdm(
                range(args.episodes),
                desc=f"{policy} episodes",
                unit="ep",
                file=sys.stderr,
                disable=args.quiet or args.human or not sys.stderr.isatty(),
            )
            for i in bar:
                episodes.append(
                    run_episode(
                        env,
                        client,
                        policy=policy,
                        budget=args.budget,
                        threshold=threshold,
                        target_calls=target,
                        expert=person if args.human else builtin_expert,
                        seed=args.seed if i == 0 else None,
                    )
                )
                n = len(episodes)
                bar.set_postfix(
                    ret=f"{sum(e.episode_return for e in episodes) / n:.1f}",
                    calls=f"{sum(e.calls for e in episodes) / n:.2f}",
                )
    except HulaError as exc:
        print(f"hula-robot: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except (EOFError, KeyboardInterrupt) as exc:
        print(f"hula-robot: stopped: {exc or 'interrupted'}", file=sys.stderr)
        return EXIT_FAILED
    n = len(episodes)
    summary = {
        "policy": policy,
        "world": args.world,
        "episodes": n,
        "budget": args.budget,
        "mean_return": sum(e.episode_return for e in episodes) / n,
        "mean_calls": sum(e.calls for e in episodes) / n,
        "success_rate": sum(e.success for e in episodes) / n,
        "mean_steps": sum(e.steps for e in episodes) / n,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{n} episodes of {args.world} with policy {policy}, budget {args.budget}:")
        print(f"  mean return        {summary['mean_return']:.2f}")
        print(f"  calls per episode  {summary['mean_calls']:.2f}")
        print(f"  success rate       {summary['success_rate']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
