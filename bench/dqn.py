"""DQN throughput on the CPU: training (environment steps and gradient updates per second) and
decisions per second of a loaded policy for a batch of 1 and of 256.

    python bench/dqn.py [--episodes 600] [--seconds 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from hula_service.learn.dqn import DQNConfig, train
from hula_service.policies.artifact import load_policy


def decisions_per_second(policy, batch, seconds: float) -> float:
    n = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(50):
            policy.decide(batch)
        n += 50 * len(batch)
    return n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description="DQN throughput on the CPU")
    parser.add_argument("--episodes", type=int, default=600, help="training episodes to time")
    parser.add_argument("--seconds", type=float, default=2.0, help="time per decision benchmark")
    args = parser.parse_args()
    policy = train(DQNConfig(episodes=args.episodes), progress=False)
    s = policy.stats
    print(f"training ({args.episodes} episodes, partial world, default settings)")
    print(f"  environment steps  {s['env_steps'] / s['wall_time_s']:>12,.0f} /s")
    print(f"  gradient updates   {s['gradient_updates'] / s['wall_time_s']:>12,.0f} /s")
    with tempfile.TemporaryDirectory() as tmp:
        loaded = load_policy(policy.save(tmp))
    rng = np.random.default_rng(0)
    table = loaded.world.observation_table[loaded.world.free_states]
    for size in (1, 256):
        batch = table[rng.integers(0, len(table), size=size)]
        rate = decisions_per_second(loaded, batch, args.seconds)
        print(f"decisions, batch {size:<4}   {rate:>12,.0f} /s")


if __name__ == "__main__":
    main()
