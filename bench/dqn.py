"""DQN throughput on the CPU: training (environment steps and gradient updates per second) and
decisions per second of a loaded policy for a batch of 1 and of 256; and training steps per
second on a MiniGrid environment (needs ``pip install minigrid``), one copy and vectorized.

    python bench/dqn.py [--episodes 600] [--seconds 2]
    python bench/dqn.py --minigrid [--env MiniGrid-LavaGapS7-v0] [--env-episodes 40]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from hula_envs.envspec import EnvSpec, WrapperSpec
from hula_service.learn.dqn import DQNConfig, train, train_env
from hula_service.policies.artifact import load_world_policy


def decisions_per_second(policy, batch, seconds: float) -> float:
    n = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(50):
            policy.decide(batch)
        n += 50 * len(batch)
    return n / (time.perf_counter() - start)


def grid(args: argparse.Namespace) -> None:
    policy = train(DQNConfig(episodes=args.episodes), progress=False)
    s = policy.stats
    print(f"training ({args.episodes} episodes, partial world, default settings)")
    print(f"  environment steps  {s['env_steps'] / s['wall_time_s']:>12,.0f} /s")
    print(f"  gradient updates   {s['gradient_updates'] / s['wall_time_s']:>12,.0f} /s")
    with tempfile.TemporaryDirectory() as tmp:
        loaded = load_world_policy(policy.save(tmp))
    rng = np.random.default_rng(0)
    table = loaded.world.observation_table[loaded.world.free_states]
    for size in (1, 256):
        batch = table[rng.integers(0, len(table), size=size)]
        rate = decisions_per_second(loaded, batch, args.seconds)
        print(f"decisions, batch {size:<4}   {rate:>12,.0f} /s")


def minigrid(args: argparse.Namespace) -> None:
    spec = EnvSpec(
        id=args.env,
        wrappers=(WrapperSpec("minigrid.wrappers:ImgObsWrapper"),),
        actions=(0, 1, 2),
        slip=0.2,
    )
    print(f"training ({args.env_episodes} episodes of {args.env}, image observations, slip 0.2)")
    for num_envs in (1, 8):
        s = train_env(
            DQNConfig(env=spec, episodes=args.env_episodes, num_envs=num_envs), progress=False
        ).stats
        print(
            f"  {num_envs} env{'s' if num_envs > 1 else ' '}  environment steps "
            f"{s['env_steps'] / s['wall_time_s']:>10,.0f} /s   gradient updates "
            f"{s['gradient_updates'] / s['wall_time_s']:>8,.0f} /s"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description="DQN throughput on the CPU")
    parser.add_argument("--episodes", type=int, default=600, help="training episodes to time")
    parser.add_argument("--seconds", type=float, default=2.0, help="time per decision benchmark")
    parser.add_argument("--minigrid", action="store_true", help="time a MiniGrid env instead")
    parser.add_argument("--env", default="MiniGrid-LavaGapS7-v0", help="with --minigrid")
    parser.add_argument("--env-episodes", type=int, default=40, help="with --minigrid")
    args = parser.parse_args()
    if args.minigrid:
        minigrid(args)
    else:
        grid(args)


if __name__ == "__main__":
    main()
