"""The learned variance against the exact one on Gymnasium's toy-text environments.

Usage::

    .venv/bin/python bench/variance.py                      # 3 envs x 3 seeds, ~20 min on 2 cores
    .venv/bin/python bench/variance.py --envs taxi --seeds 5 --steps 300000

Each job trains DQN HULA with its defaults and nothing else, what ``hula train --env ID --slip
P`` does (``--steps`` overrides the default budget), and compares the learned variance at the
greedy action with the exact variance of the greedy policy's discounted return, solved from the
env's transition table with its slip (``hula evaluate``'s figure:
:func:`hula_service.evaluate.toytext.toytext_agreement`), over the states that policy reaches.
It prints, per environment, the Spearman and Pearson correlations of each seed and the lowest,
and the mean return of the last 100 training episodes. Each job's
result is a JSON file under ``--out`` (``build/bench-variance``) that a rerun reuses, and
``results.json`` holds them all.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time
from pathlib import Path
from typing import Any

from hula_envs.envspec import EnvSpec

ENVS: dict[str, tuple[str, EnvSpec]] = {
    "frozenlake": ("FrozenLake-v1 4x4 slippery", EnvSpec(id="FrozenLake-v1")),
    "cliffwalking": (
        "CliffWalking-v1 slip 0.2, 200 steps",
        EnvSpec(id="CliffWalking-v1", slip=0.2, max_episode_steps=200),
    ),
    "taxi": ("Taxi-v4 slip 0.2", EnvSpec(id="Taxi-v4", slip=0.2)),
}
"""The toy-text environments (a slip where the env's own moves are deterministic: without one
the greedy policy's return has no variance to rank)."""
FORMAT = 1
"""Bump when what a job stores changes: every cached job then runs again."""


def run_job(job: dict[str, Any]) -> dict[str, Any]:
    """Train one seed on one environment and compare its variance with the exact one."""
    import torch

    from hula_service.evaluate.toytext import toytext_agreement
    from hula_service.learn.dqn import DQNConfig, train_env

    torch.set_num_threads(1)
    spec = ENVS[job["env"]][1]
    start = time.perf_counter()
    steps = {} if job["steps"] is None else {"steps": job["steps"]}
    policy = train_env(DQNConfig(env=spec, seed=job["seed"], **steps), progress=False)
    env = policy.make_env()
    try:
        out = toytext_agreement(policy, env=env)
    finally:
        env.close()
    return {
        "format": FORMAT,
        "job": job,
        "spearman": out["spearman"],
        "pearson": out["pearson"],
        "reachable_states": out["reachable_states"],
        "horizon": out["horizon"],
        "mean_return_last_100": policy.stats.get("mean_return_last_100"),
        "env_steps": policy.stats["env_steps"],
        "wall_s": round(time.perf_counter() - start, 1),
    }


def _run(args: tuple[dict[str, Any], str]) -> dict[str, Any]:
    job, path = args
    result = run_job(job)
    Path(path).write_text(json.dumps(result, indent=2) + "\n")
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--envs", default=",".join(ENVS), help=f"of {', '.join(ENVS)} (all)")
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 (3)")
    parser.add_argument(
        "--steps", type=int, default=None, help="env steps per run (the learner's default)"
    )
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (2)")
    parser.add_argument("--out", type=Path, default=Path("build/bench-variance"))
    args = parser.parse_args()
    keys = [k.strip() for k in args.envs.split(",") if k.strip()]
    unknown = [k for k in keys if k not in ENVS]
    if unknown or args.seeds < 1 or args.jobs < 1:
        parser.error(f"--envs takes {', '.join(ENVS)}; --seeds and --jobs at least 1")
    (args.out / "jobs").mkdir(parents=True, exist_ok=True)
    from hula_service.learn.dqn import ENV_DEFAULTS

    # in the job, so that a cached result is reused only under the same defaults
    defaults = json.loads(json.dumps(ENV_DEFAULTS))
    results: list[dict[str, Any]] = []
    todo: list[tuple[dict[str, Any], str]] = []
    for key in keys:
        for seed in range(args.seeds):
            job = {"env": key, "seed": seed, "steps": args.steps, "defaults": defaults}
            path = args.out / "jobs" / f"{key}-s{seed}-{args.steps or 'default'}.json"
            if path.exists():
                cached = json.loads(path.read_text())
                if cached.get("format") == FORMAT and cached.get("job") == job:
                    results.append(cached)
                    continue
            todo.append((job, str(path)))
    print(f"{len(results) + len(todo)} jobs: {len(results)} cached, {len(todo)} to run")
    start = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
        for result in pool.imap_unordered(_run, todo):
            j = result["job"]
            print(
                f"  {j['env']:<13} seed {j['seed']}: spearman {result['spearman']}, "
                f"{result['wall_s']:.0f} s",
                flush=True,
            )
            results.append(result)
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    print(f"\n{len(todo)} jobs ran in {(time.perf_counter() - start) / 60:.1f} min of wall time")
    print("| env | seeds | Spearman, each seed | lowest | Pearson, lowest | states |")
    print("|---|---|---|---|---|---|")
    for key in keys:
        rs = sorted((r for r in results if r["job"]["env"] == key), key=lambda r: r["job"]["seed"])
        rho = [r["spearman"] for r in rs]
        pearson = [r["pearson"] for r in rs]
        each = ", ".join("undefined" if v is None else f"{v:.3f}" for v in rho)
        print(
            f"| {ENVS[key][0]} | {len(rs)} | {each} | {_lowest(rho)} | {_lowest(pearson)} | "
            f"{rs[0]['reachable_states'] if rs else ''} |"
        )


def _lowest(values: list[float | None]) -> str:
    """The lowest correlation, undefined where any is (a constant learned variance)."""
    if not values or any(v is None for v in values):
        return "undefined"
    return f"{min(v for v in values if v is not None):.3f}"


if __name__ == "__main__":
    main()
