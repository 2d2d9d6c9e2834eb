"""Throughput of HULA's environments, next to the project's targets.

Usage::

    .venv/bin/python bench/envs.py [--seconds 2] [--world trap] [--num-envs 4096]

Measures, each for about ``--seconds`` seconds on one core:

* the Gymnasium env through ``gymnasium.make`` (with the ``OrderEnforcing``,
  ``PassiveEnvChecker`` and ``TimeLimit`` wrappers it adds), random valid actions drawn
  beforehand: steps per second;
* the same with :class:`hula_envs.expert_wrapper.ExpertCallWrapper` inside the ``TimeLimit``
  (``gymnasium.make(id, expert=True)``, 5 actions; no target);
* the native vectorized env (``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``),
  in its default ``NEXT_STEP`` autoreset mode and in ``SAME_STEP`` (the trainers'): steps x
  copies per second;
* the robot/expert AEC env ``hula_envs.hitl_gridworld_v0.env(world=..., budget=5)``: turns
  (``env.step`` calls of either agent) per second;
* building worlds: ``gymnasium.make(id)`` (median of 20 calls in one process, after one to warm
  up) and a 256 x 256 map (``World(map_text=...)``, the largest allowed; median of 3).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np

import hula_envs  # noqa: F401  (registers the ids)
from hula_envs import World

GYM_IDS = {
    "trap": "hula/TrapWorld-v0",
    "shortcut": "hula/ShortcutWorld-v0",
    "partial": "hula/PartialWorld-v0",
}
TARGETS = {"gym": 100_000.0, "vector": 5_000_000.0, "aec": 20_000.0, "make_ms": 3.0, "big_s": 1.0}
CHUNK = 10_000
"""Steps between clock reads."""


def timed(seconds: float, run_chunk: Callable[[], int]) -> float:
    """Rate of ``run_chunk`` (which returns the work it did) over about ``seconds``."""
    run_chunk()  # warm up
    done = 0
    start = time.perf_counter()
    while True:
        done += run_chunk()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return done / elapsed


def bench_gym(env_id: str, seconds: float, seed: int, expert: bool = False) -> float:
    n_actions = 4
    if expert:
        env: gymnasium.Env[Any, Any] = gymnasium.make(env_id, expert=True, call_cost=1.0)
        n_actions = 5
    else:
        env = gymnasium.make(env_id)
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, n_actions, size=CHUNK).tolist()
    step, reset = env.step, env.reset

    def chunk() -> int:
        for a in actions:
            _, _, terminated, truncated, _ = step(a)
            if terminated or truncated:
                reset()
        return CHUNK

    return timed(seconds, chunk)


def bench_vector(
    env_id: str, seconds: float, seed: int, num_envs: int, autoreset_mode: str = "NextStep"
) -> float:
    env = gymnasium.make_vec(
        env_id,
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        autoreset_mode=autoreset_mode,
    )
    env.reset(seed=seed)
    blocks = np.random.default_rng(seed).integers(0, 4, size=(32, num_envs), dtype=np.int64)
    step = env.step

    def chunk() -> int:
        for a in blocks:
            step(a)
        return len(blocks) * num_envs

    return timed(seconds, chunk)


def bench_make(env_id: str, calls: int = 20) -> float:
    """Median milliseconds of ``gymnasium.make(env_id)``."""
    gymnasium.make(env_id)
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        gymnasium.make(env_id)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def big_map(seed: int, side: int = 256) -> str:
    """A side x side map: 90% free, 7% obstacles, 3% traps, the goal in a corner."""
    cells = np.random.default_rng(seed).choice(
        np.array(list(".#T")), size=(side, side), p=[0.9, 0.07, 0.03]
    )
    cells[-1, -1], cells[0, 0] = "G", "S"
    return "\n".join("".join(row) for row in cells) + "\n"


def bench_big_world(seed: int, builds: int = 3) -> float:
    """Median seconds to build a 256 x 256 world."""
    text = big_map(seed)
    times = []
    for _ in range(builds):
        start = time.perf_counter()
        World(map_text=text)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def bench_aec(world: str, seconds: float, seed: int) -> float | None:
    try:
        from hula_envs import hitl_gridworld_v0
    except ImportError:
        return None
    env = hitl_gridworld_v0.env(world=world, budget=5)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    robot_actions = rng.integers(0, 5, size=CHUNK).tolist()
    expert_actions = rng.integers(0, 4, size=CHUNK).tolist()

    def chunk() -> int:
        for i in range(CHUNK):
            if not env.agents:
                env.reset()
            agent = env.agent_selection
            obs, _, terminated, truncated, _ = env.last()
            if terminated or truncated:
                action = None
            elif agent == "robot":
                action = robot_actions[i]
                if action == 4 and not obs["action_mask"][4]:
                    action = i % 4
            else:
                action = expert_actions[i]
            env.step(action)
        return CHUNK

    return timed(seconds, chunk)


def report(label: str, rate: float | None, unit: str, target: float | None) -> None:
    if rate is None:
        print(f"{label:<44} AEC env not available")
        return
    line = f"{label:<44} {rate:>14,.0f} {unit:<20}"
    if target is not None:
        verdict = "ok" if rate >= target else "BELOW TARGET"
        line += f" target >= {target:>12,.0f}  {verdict}"
    print(line, flush=True)


def report_time(label: str, value: float, unit: str, target: float) -> None:
    """A duration, where lower is better: ``value`` against ``target`` (both in ``unit``)."""
    verdict = "ok" if value < target else "ABOVE TARGET"
    line = f"{label:<44} {value:>14.3f} {unit:<20} target <  {target:>12,.3f}  {verdict}"
    print(line, flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="per measurement (2)")
    parser.add_argument("--world", choices=sorted(GYM_IDS), default="trap")
    parser.add_argument("--num-envs", type=int, default=4096, help="vectorized copies (4096)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.seconds <= 0 or args.num_envs < 1:
        parser.error("--seconds must be > 0 and --num-envs >= 1")
    env_id = GYM_IDS[args.world]
    print(
        f"world {args.world!r}, {args.seconds:g} s per measurement, python {sys.version.split()[0]}"
    )
    report(
        f"gymnasium.make({env_id!r})",
        bench_gym(env_id, args.seconds, args.seed),
        "steps/s",
        TARGETS["gym"],
    )
    report(
        "  with expert=True (5 actions)",
        bench_gym(env_id, args.seconds, args.seed, expert=True),
        "steps/s",
        None,
    )
    for mode in ("NextStep", "SameStep"):
        report(
            f"make_vec(num_envs={args.num_envs}, {mode})",
            bench_vector(env_id, args.seconds, args.seed, args.num_envs, mode),
            "steps x copies/s",
            TARGETS["vector"],
        )
    report(
        f"hitl_gridworld_v0.env(world={args.world!r}, budget=5)",
        bench_aec(args.world, args.seconds, args.seed),
        "turns/s",
        TARGETS["aec"],
    )
    report_time(f"gymnasium.make({env_id!r}), median", bench_make(env_id), "ms", TARGETS["make_ms"])
    report_time("World(256 x 256 map), median", bench_big_world(args.seed), "s", TARGETS["big_s"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
