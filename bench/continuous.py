"""Continuous-actions benchmark: HULA's actor-critic (TD3 with an M critic), with its defaults,
against Stable-Baselines3's TD3 on Pendulum-v1 with actuator noise.

Usage::

    .venv/bin/pip install -e '.[bench]' torch==2.13.0   # SB3: a benchmark-only dependency
    .venv/bin/python bench/continuous.py                # 3 seeds x 2 learners, in one run
    .venv/bin/python bench/continuous.py --quick --seeds 1   # a smoke check
    .venv/bin/python bench/continuous.py --docs         # also fills docs/benchmarks/continuous.md

Both learners train on ``EnvSpec(id="Pendulum-v1", slip=0.1)``: with probability 0.1 a step's
command is replaced by a uniformly random one (``hula_envs.wrappers.ActuatorNoise``), at equal
environment steps (ours' default budget, ``CONTINUOUS_STEPS``, unless ``--budget``):

* **ours**: ``train_continuous(ContinuousConfig(env=spec, steps=budget, seed=seed))``, nothing
  else set: what ``hula train --env Pendulum-v1 --slip 0.1`` trains. Its wall time is the
  issue's "at most 10 minutes on 2 cores".
* **SB3**: ``stable_baselines3.TD3("MlpPolicy", ...)`` with the RL Zoo's tuned Pendulum-v1
  settings (``hyperparams/td3.yml``: gamma 0.98, 200,000 transitions, 10,000 random steps,
  Gaussian noise 0.1, one gradient step per env step after each episode, lr 1e-3, [400, 300]),
  its ``n_timesteps`` replaced by the budget.

Each trained agent is evaluated greedily on ``--eval-episodes`` episodes (reset seeds
1,000,000 + i, the same for both, the noise on). For ours, the learned variance is compared with
the Monte Carlo variance of the discounted return at 200 states sampled along its own episodes
(``hula_service.evaluate.continuous_truth``; 32 rollouts each, past the time limit until
gamma^H < 1e-3): the Spearman correlation, beside that of the Monte Carlo's two halves of
rollouts with each other (the ground truth's reliability: no estimate can rank the states much
better than its own halves agree). Jobs run one at a time, each with the machine's cores (as a
user's ``hula train``; ours takes at most 2 torch threads), or in ``--jobs`` processes
sharing them; each job's result is cached under ``--out`` (``bench/results/continuous``, committed:
a new checkout resumes a run that did not finish).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from learner import (  # the learner benchmark's report helpers
    _ci,
    _on_grid,
    _quiet,
    learning_curve,
    verdict,
    write_json,
)

from hula_envs.envspec import EnvSpec

FORMAT = 2
EVAL_SEED = 1_000_000
EVAL_EPISODES = 50
ROLLOUTS = 32
"""Monte Carlo rollouts from each state of the variance's ground truth."""
SPEC = EnvSpec(id="Pendulum-v1", slip=0.1)
ZOO_TD3 = {
    "gamma": 0.98,
    "buffer_size": 200_000,
    "learning_starts": 10_000,
    "gradient_steps": -1,
    "train_freq": (1, "episode"),
    "learning_rate": 1e-3,
    "policy_kwargs": {"net_arch": [400, 300]},
}
"""The RL Zoo's TD3 settings for Pendulum-v1 (its action noise: normal, 0.1)."""
DOCS = Path(__file__).resolve().parent.parent / "docs" / "benchmarks"
BEGIN, END = "<!-- continuous-results -->", "<!-- /continuous-results -->"


def evaluate(act: Any, episodes: int) -> list[float]:
    env = SPEC.make_env()
    out = []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=EVAL_SEED + i)
            total, done = 0.0, False
            while not done:
                obs, r, terminated, truncated, _ = env.step(act(obs))
                total += float(r)
                done = bool(terminated or truncated)
            out.append(total)
    finally:
        env.close()
    return out


def run_ours(job: dict[str, Any]) -> dict[str, Any]:
    from hula_service.evaluate.continuous_truth import variance_truth
    from hula_service.learn.actor_critic import ContinuousConfig, train_continuous

    config = ContinuousConfig(env=SPEC, steps=job["budget"], seed=job["seed"])
    policy = train_continuous(config, progress=False)
    s = policy.stats
    returns = evaluate(policy.act, job["eval_episodes"])
    truth = variance_truth(policy, states=job["states"], rollouts=ROLLOUTS, seed=job["seed"])
    curve = s["curve"]
    return {
        "train": {k: s[k] for k in ("env_steps", "wall_time_s")},
        "curve": {"env_steps": curve["env_steps"], "mean_return": curve["mean_return"]},
        "returns": returns,
        "spearman": truth["spearman_variance"],
        "spearman_mc_halves": truth["spearman_mc_halves"],
        "states": truth["states"],
    }


def run_sb3(job: dict[str, Any]) -> dict[str, Any]:
    from stable_baselines3 import TD3
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import DummyVecEnv

    monitors: list[Any] = []

    def make() -> Any:
        monitors.append(Monitor(SPEC.make_env()))
        return monitors[-1]

    noise = NormalActionNoise(mean=np.zeros(1), sigma=0.1 * np.ones(1))
    kwargs = {**ZOO_TD3, "buffer_size": min(ZOO_TD3["buffer_size"], job["budget"])}
    model = TD3(
        "MlpPolicy",
        DummyVecEnv([make]),
        action_noise=noise,
        seed=job["seed"],
        device="cpu",
        verbose=0,
        **kwargs,
    )
    start = time.perf_counter()
    model.learn(total_timesteps=job["budget"], progress_bar=False)
    wall = time.perf_counter() - start
    (monitor,) = monitors
    rets = [float(r) for r in monitor.get_episode_rewards()]
    ends = np.cumsum(monitor.get_episode_lengths()).tolist()
    curve = learning_curve(ends, rets, int(model.num_timesteps))
    returns = evaluate(lambda o: model.predict(o, deterministic=True)[0], job["eval_episodes"])
    return {
        "train": {
            "env_steps": int(model.num_timesteps),
            "wall_time_s": round(wall, 3),
        },
        "curve": {"env_steps": curve["env_steps"], "mean_return": curve["mean_return"]},
        "returns": returns,
    }


def run_job(job: dict[str, Any], path: str, threads: int) -> dict[str, Any]:
    import torch

    torch.set_num_threads(threads)  # ours takes at most 2 of them, as ``hula train`` does
    start = time.perf_counter()
    result = run_ours(job) if job["learner"] == "ours" else run_sb3(job)
    result.update(format=FORMAT, job=job, job_wall_s=round(time.perf_counter() - start, 1))
    write_json(Path(path), result)
    return result


def name(job: dict[str, Any]) -> str:
    return f"pendulum-{job['learner']}-seed{job['seed']}-{job['budget']}-e{job['eval_episodes']}"


def run_all(jobs: list[dict[str, Any]], out: Path, workers: int) -> list[dict[str, Any]]:
    results: dict[str, dict[str, Any]] = {}
    todo = []
    for job in jobs:
        path = out / "jobs" / f"{name(job)}.json"
        try:
            hit = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            hit = None
        if isinstance(hit, dict) and hit.get("format") == FORMAT and hit.get("job") == job:
            results[name(job)] = hit
        else:
            todo.append((job, str(path)))
    print(f"{len(jobs)} jobs: {len(jobs) - len(todo)} cached, {len(todo)} to run", flush=True)
    ctx = multiprocessing.get_context("spawn")
    threads = max(1, len(os.sched_getaffinity(0)) // max(1, workers))  # the cores, shared
    with ProcessPoolExecutor(max(1, workers), mp_context=ctx, max_tasks_per_child=1) as pool:
        futures = {pool.submit(run_job, job, path, threads): job for job, path in todo}
        for future in as_completed(futures):
            job = futures[future]
            r = future.result()
            results[name(job)] = r
            print(
                f"  {name(job):<40} {r['train']['wall_time_s']:>7.1f} s training, "
                f"return {np.mean(r['returns']):.1f}",
                flush=True,
            )
    return [results[name(job)] for job in jobs]


def table(results: list[dict[str, Any]]) -> str:
    by = {k: [r for r in results if r["job"]["learner"] == k] for k in ("ours", "sb3")}
    ours, sb3 = by["ours"], by["sb3"]
    budget = ours[0]["job"]["budget"] if ours else sb3[0]["job"]["budget"]

    def rate(rs: list[dict[str, Any]]) -> list[float]:
        return [r["train"]["env_steps"] / r["train"]["wall_time_s"] for r in rs]

    def walls(rs: list[dict[str, Any]]) -> str:
        return ", ".join(f"{r['train']['wall_time_s']:.0f}" for r in rs)

    mean_o = [float(np.mean(r["returns"])) for r in ours]
    mean_s = [float(np.mean(r["returns"])) for r in sb3]

    def rho(value: float | None) -> str:
        return "n/a" if value is None else f"{value:.3f}"

    spearmans = ", ".join(rho(r["spearman"]) for r in ours)
    halves = ", ".join(rho(r.get("spearman_mc_halves")) for r in ours)
    lines = [
        f"Pendulum-v1, actuator noise p = 0.1, {budget:,} env steps, {len(ours)} seeds; greedy "
        f"evaluation on {ours[0]['job']['eval_episodes'] if ours else '-'} episodes a seed "
        "(mean [95% t-interval of the per-seed means]).",
        "",
        "| learner | return | per seed | training wall time (s) | env steps/s | "
        "variance Spearman (MC, per seed) | MC halves' Spearman (reliability) |",
        "|---|---|---|---|---|---|---|",
        f"| HULA TD3 (ours, defaults) | {_ci(mean_o, '.1f')} | "
        f"{', '.join(f'{m:.1f}' for m in mean_o)} | "
        f"{walls(ours)} | "
        f"{_ci(rate(ours), '.0f')} | {spearmans} | {halves} |",
        f"| SB3 TD3 (RL Zoo's settings) | {_ci(mean_s, '.1f')} | "
        f"{', '.join(f'{m:.1f}' for m in mean_s)} | "
        f"{walls(sb3)} | "
        f"{_ci(rate(sb3), '.0f')} | - | - |",
        "",
        f"Verdict (return): {verdict(mean_o, mean_s)}; "
        f"ours' longest training {max(r['train']['wall_time_s'] for r in ours) / 60:.1f} min.",
    ]
    return "\n".join(lines)


def figure(results: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.8))
    for learner, label, color in (
        ("ours", "HULA TD3 (ours)", "tab:blue"),
        ("sb3", "SB3 TD3 (Zoo)", "tab:orange"),
    ):
        runs = [r for r in results if r["job"]["learner"] == learner]
        if not runs:
            continue
        budget = max(r["train"]["env_steps"] for r in runs)
        grid = np.linspace(budget / 100, budget, 100)
        arr = np.vstack([_on_grid(r["curve"], grid) for r in runs])
        with _quiet():
            mean, lo, hi = np.nanmean(arr, 0), np.nanmin(arr, 0), np.nanmax(arr, 0)
        ax.plot(grid, mean, color=color, label=f"{label}, {len(runs)} seeds")
        ax.fill_between(grid, lo, hi, color=color, alpha=0.2, linewidth=0)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("training return (recent episodes)")
    ax.set_title("Pendulum-v1, actuator noise 0.1")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> None:
    from hula_service.learn.actor_critic import CONTINUOUS_STEPS

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 (3)")
    p.add_argument("--budget", type=int, help=f"env steps (ours' default, {CONTINUOUS_STEPS:,})")
    p.add_argument("--eval-episodes", type=int, default=EVAL_EPISODES, help="per agent (50)")
    p.add_argument("--states", type=int, default=200, help="Monte Carlo states for ours (200)")
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="worker processes, sharing the cores out (1: each job has the machine, as a user's "
        "hula train does; its time is the one the issue bounds)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path(__file__).resolve().parent / "results" / "continuous",
        help="results and cache (bench/results/continuous: its job files are committed)",
    )
    p.add_argument("--quick", action="store_true", help="a smoke check: 3,000 steps")
    p.add_argument("--docs", action="store_true", help="fill docs/benchmarks/continuous.md")
    args = p.parse_args(argv)
    budget = args.budget or (3_000 if args.quick else CONTINUOUS_STEPS)
    episodes = 5 if args.quick else args.eval_episodes
    states = 20 if args.quick else args.states
    jobs = [
        {
            "learner": learner,
            "seed": seed,
            "budget": budget,
            "eval_episodes": episodes,
            "states": states,
            "spec": SPEC.dumps(),
        }
        for seed in range(args.seeds)
        for learner in ("ours", "sb3")
    ]
    start = time.perf_counter()
    results = run_all(jobs, args.out, args.jobs)
    text = table(results)
    text += f"\n\nThis run: {(time.perf_counter() - start) / 60:.1f} min of wall time."
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "results.json", results)
    fig = args.out / "continuous_curves.png"
    figure(results, fig)
    if args.docs:
        doc = DOCS / "continuous.md"
        page = doc.read_text(encoding="utf-8")
        b, e = page.find(BEGIN), page.find(END)
        if b == -1 or e < b:
            raise SystemExit(f"{doc} has no {BEGIN} ... {END} section")
        doc.write_text(page[: b + len(BEGIN)] + "\n" + text + "\n" + page[e:], encoding="utf-8")
        (DOCS / "continuous_curves.png").write_bytes(fig.read_bytes())
        print(f"wrote {doc}")


if __name__ == "__main__":
    main()
