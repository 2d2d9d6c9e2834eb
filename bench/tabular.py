"""Tabular training throughput: the vectorized HULA trainer against a plain per-step loop.

    python bench/tabular.py [--world trap] [--seconds 5]

Both learn Q and M on the same world in the same run; the plain loop is what one writes first:
one Gymnasium ``step`` and one table update at a time, in Python.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import hula_envs  # noqa: F401  (registers the environments)
from hula_envs.gridworld import GridWorldEnv
from hula_service.learn.tabular import TabularConfig, train

TARGET_SPEEDUP = 30.0


def plain_loop_steps_per_second(world: str, seconds: float, seed: int = 0) -> float:
    env = GridWorldEnv(world)
    w = env.world
    q = np.zeros((w.n_states, 4))
    m = np.zeros((w.n_states, 4))
    rng = np.random.default_rng(seed)
    gamma, alpha, eps = 0.9, 0.1, 0.2
    obs, _ = env.reset(seed=seed)
    s = int(obs[0]) * w.cols + int(obs[1])
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(1000):
            a = int(rng.integers(4)) if rng.random() < eps else int(np.argmax(q[s]))
            obs, r, terminated, truncated, _ = env.step(a)
            s2 = int(obs[0]) * w.cols + int(obs[1])
            if terminated:
                q_t, m_t = r, r * r
            else:
                a2 = int(np.argmax(q[s2]))
                q_t = r + gamma * q[s2, a2]
                m_t = r * r + 2 * gamma * r * q[s2, a2] + gamma**2 * m[s2, a2]
            q[s, a] += alpha * (q_t - q[s, a])
            m[s, a] += alpha * (m_t - m[s, a])
            s = s2
            if terminated or truncated:
                obs, _ = env.reset()
                s = int(obs[0]) * w.cols + int(obs[1])
            steps += 1
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="trap", choices=["trap", "shortcut"])
    parser.add_argument("--seconds", type=float, default=5.0, help="time for the plain loop")
    args = parser.parse_args()
    plain = plain_loop_steps_per_second(args.world, args.seconds)
    train(TabularConfig(world=args.world, episodes=2_000), progress=False)  # warm up
    policy = train(TabularConfig(world=args.world), progress=False)
    stats = policy.stats
    fast = stats["env_steps"] / stats["wall_time_s"]
    print(f"world {args.world}")
    print(f"plain per-step Python loop   {plain:>12,.0f} env steps/s")
    print(
        f"vectorized HULA trainer      {fast:>12,.0f} env steps/s "
        f"({stats['env_steps']:,} steps, {stats['episodes']:,} episodes "
        f"in {stats['wall_time_s']:.2f} s)"
    )
    print(f"speed-up                     {fast / plain:>12.1f}x (target >= {TARGET_SPEEDUP:.0f}x)")


if __name__ == "__main__":
    main()
