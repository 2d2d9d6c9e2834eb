"""Learner benchmark: DQN HULA, with its one set of defaults, against Stable-Baselines3's DQN.

Usage::

    .venv/bin/pip install -e '.[bench]' torch==2.13.0   # SB3: a benchmark-only dependency
    .venv/bin/python bench/learner.py                   # the full run (see below for its time)
    .venv/bin/python bench/learner.py --quick --envs cartpole,frozenlake --seeds 1  # smoke check
    .venv/bin/python bench/learner.py --envs taxi,lavagap --budget taxi=400000 --jobs 2
    .venv/bin/python bench/learner.py --docs            # also fills docs/benchmarks/learner.md

Both learners train on the same environments at equal environment steps (the budget of each
environment in :data:`ENVS`, or ``--budget KEY=STEPS``), seeds 0-2 (``--seeds N``):

* **ours**: ``train_env(DQNConfig(env=spec, steps=budget, seed=seed))``, nothing else set: the
  defaults of :data:`hula_service.learn.dqn.ENV_DEFAULTS`, the same on every environment;
* **SB3**: ``stable_baselines3.DQN("MlpPolicy", ...)`` with the RL Zoo's tuned settings where the
  Zoo has them (:data:`ZOO`: CartPole, Acrobot, MountainCar) and SB3's defaults elsewhere, on
  ``spec.make_env(flatten=True)`` in a ``Monitor`` and a ``DummyVecEnv`` of one copy: the
  environment ours builds (the flattened observations, the same wrappers, slip and limit); its
  replay buffer capped at the budget (a larger one never fills: the same run, less memory).

Equal steps: ours rounds the budget up to a multiple of its 8 copies, SB3 to one of its
``train_freq`` (256 for the Zoo's CartPole); the table shows the budget asked for and
``results.json`` the steps taken.

After training each agent is evaluated greedily on ``--eval-episodes`` episodes (100; reset
seeds 1,000,000 + i, the same for both learners, slip included): mean return and success rate
(success per environment: :data:`SUCCESS`). The table gives the mean over the seeds with a 95%
t-interval of the per-seed means, training environment steps per second (steps over training
wall time, evaluation excluded) and a verdict: ``ours >= SB3`` unless the 95% Welch interval of
the difference of mean returns (ours less SB3's) lies below 0. The figure draws the learning
curves: the mean return of the last 100 training episodes against environment steps, the mean
over seeds and the seeds' range as a band.

A "same settings" row times both learners on CartPole with SB3's DQN defaults (batch 32, one
gradient update per 4 environment steps, target sync every 10,000 steps = 2,500 updates,
learning starts 100, lr 1e-4, [64, 64]) and SB3's algorithm (one-step targets, no double Q, no
weight averaging); ours steps 8 copies with 2 updates per vector step and learns M beside Q.

Jobs (environment x seed x learner) run in ``--jobs`` worker processes (2), one torch thread
each, the speed row's two first and side by side, then the longest budgets first with ours and
SB3 of one seed next to each other. Each job's result is a JSON file in ``--out``
(``bench/results/learner``, committed, so a new checkout resumes a run that did not finish;
``--quick``: ``build/bench-learner-quick``) that a rerun reuses; the
run writes ``results.json``, ``results.md`` and ``learning_curves.png`` there.

Seven environments x 2 seeds x 2 learners (LavaCrossing aside) took 86 min of wall time with
2 jobs on this 2-core machine, shared with other work (the jobs' own times: ours 85 min, SB3
86); the full 3 seeds with LavaCrossing would take about 2.5 to 3 hours. ``--quick`` on two
environments and one seed takes about a minute.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from hula_envs.envspec import EnvSpec, WrapperSpec

FORMAT = 2
"""Bump when what a job stores changes: every cached job then runs again."""
RESULTS = Path(__file__).resolve().parent / "results" / "learner"
"""The default ``--out``: its job files are committed (the trained policies are not)."""
EVAL_SEED = 1_000_000
"""Evaluation episode i resets with seed EVAL_SEED + i (training seeds are small)."""
EVAL_EPISODES = 100
CURVE_POINTS = 100
CURVE_WINDOW = 100
"""The learning curve: the mean return of the last CURVE_WINDOW training episodes."""
MAX_EVAL_STEPS = 100_000
"""A guard: every environment here has an episode limit far below this."""
QUICK_BUDGET = 3_000
QUICK_EVAL_EPISODES = 10
SPEED_ENV = "cartpole"
SPEED_STEPS = 20_000
QUICK_SPEED_STEPS = 2_000

Success = Literal["return>0", "terminated", "return>=475"]
SUCCESS: dict[Success, str] = {
    "return>0": "the return is above 0 (the goal was reached)",
    "terminated": "the episode terminated (reached its goal) before its limit",
    "return>=475": "the return is at least 475 (CartPole-v1's solved threshold)",
}

# RL Zoo's tuned DQN settings, copied from hyperparams/dqn.yml of DLR-RM/rl-baselines3-zoo
# (commit 22e3ff2 of 2026-04-23; the file last changed in eec15dc, 2026-04-01). The Zoo has
# DQN settings for no other environment benchmarked here (its MiniGrid entries are PPO's).
# ``n_timesteps`` is the budget; ``policy: MlpPolicy`` for all three;
# ``policy_kwargs: "dict(net_arch=[256, 256])"`` as a dict.
ZOO: dict[str, dict[str, Any]] = {
    "CartPole-v1": {  # "Almost Tuned"
        "n_timesteps": 50_000,
        "learning_rate": 2.3e-3,
        "batch_size": 64,
        "buffer_size": 100_000,
        "learning_starts": 1000,
        "gamma": 0.99,
        "target_update_interval": 10,
        "train_freq": 256,
        "gradient_steps": 128,
        "exploration_fraction": 0.16,
        "exploration_final_eps": 0.04,
        "policy_kwargs": {"net_arch": [256, 256]},
    },
    "MountainCar-v0": {  # "Tuned"
        "n_timesteps": 120_000,
        "learning_rate": 4e-3,
        "batch_size": 128,
        "buffer_size": 10_000,
        "learning_starts": 1000,
        "gamma": 0.98,
        "target_update_interval": 600,
        "train_freq": 16,
        "gradient_steps": 8,
        "exploration_fraction": 0.2,
        "exploration_final_eps": 0.07,
        "policy_kwargs": {"net_arch": [256, 256]},
    },
    "Acrobot-v1": {  # "Tuned"
        "n_timesteps": 100_000,
        "learning_rate": 6.3e-4,
        "batch_size": 128,
        "buffer_size": 50_000,
        "learning_starts": 0,
        "gamma": 0.99,
        "target_update_interval": 250,
        "train_freq": 4,
        "gradient_steps": -1,
        "exploration_fraction": 0.12,
        "exploration_final_eps": 0.1,
        "policy_kwargs": {"net_arch": [256, 256]},
    },
}

SB3_DEFAULTS: dict[str, Any] = {
    "learning_rate": 1e-4,
    "buffer_size": 1_000_000,
    "learning_starts": 100,
    "batch_size": 32,
    "gamma": 0.99,
    "train_freq": 4,
    "gradient_steps": 1,
    "target_update_interval": 10_000,
    "exploration_fraction": 0.1,
    "exploration_final_eps": 0.05,
}
"""SB3's DQN defaults (stable-baselines3 2.9.2; net [64, 64]): for the record and the speed row.
Elsewhere SB3 gets no arguments but its buffer (see :func:`sb3_kwargs`)."""

MINIGRID_WRAPPERS = (WrapperSpec("minigrid.wrappers:ImgObsWrapper"),)
MINIGRID_ACTIONS = (0, 1, 2)
"""The repo's MiniGrid setting (hula_service/reproduce/minigrid_suite.py, docs/reproduction.md): the
agent's 7x7x3 image, left/right/forward, slip 0.2."""
SLIP = 0.2


@dataclass(frozen=True)
class BenchEnv:
    """One environment of the benchmark."""

    key: str
    label: str
    """As the table and the figure name it."""
    spec: EnvSpec
    budget: int
    success: Success
    budget_note: str
    sb3: dict[str, Any] = field(default_factory=dict)
    """SB3's DQN arguments: the Zoo's where it has the environment, else none (SB3's defaults)."""


def _zoo(env_id: str) -> dict[str, Any]:
    return {k: v for k, v in ZOO[env_id].items() if k != "n_timesteps"}


def _minigrid(env_id: str) -> EnvSpec:
    return EnvSpec(id=env_id, wrappers=MINIGRID_WRAPPERS, actions=MINIGRID_ACTIONS, slip=SLIP)


ENVS: dict[str, BenchEnv] = {
    e.key: e
    for e in (
        BenchEnv(
            "cartpole",
            "CartPole-v1",
            EnvSpec(id="CartPole-v1"),
            ZOO["CartPole-v1"]["n_timesteps"],
            "return>=475",
            "the Zoo's",
            _zoo("CartPole-v1"),
        ),
        BenchEnv(
            "acrobot",
            "Acrobot-v1",
            EnvSpec(id="Acrobot-v1"),
            ZOO["Acrobot-v1"]["n_timesteps"],
            "terminated",
            "the Zoo's",
            _zoo("Acrobot-v1"),
        ),
        BenchEnv(
            "mountaincar",
            "MountainCar-v0",
            EnvSpec(id="MountainCar-v0"),
            ZOO["MountainCar-v0"]["n_timesteps"],
            "terminated",
            "the Zoo's",
            _zoo("MountainCar-v0"),
        ),
        BenchEnv(
            "frozenlake",
            "FrozenLake-v1 4x4 slippery",
            EnvSpec(id="FrozenLake-v1", kwargs={"map_name": "4x4", "is_slippery": True}),
            100_000,
            "return>0",
            "16 states, at most 100 steps an episode: thousands of episodes",
        ),
        BenchEnv(
            "cliffwalking",
            "CliffWalking-v1 slip 0.2",
            # No registered episode limit: 200 steps, as Taxi's; slip 0.2 as the MiniGrid worlds.
            EnvSpec(id="CliffWalking-v1", max_episode_steps=200, slip=SLIP),
            100_000,
            "terminated",
            "48 states, at most 200 steps an episode (the limit set here)",
        ),
        BenchEnv(
            # Taxi-v3 is gone from gymnasium 1.4 (DeprecatedEnv): v4 is the same task.
            "taxi",
            "Taxi-v4",
            EnvSpec(id="Taxi-v4"),
            200_000,
            "terminated",
            "500 states, at most 200 steps an episode",
        ),
        BenchEnv(
            "lavagap",
            "LavaGapS7 slip 0.2",
            _minigrid("MiniGrid-LavaGapS7-v0"),
            200_000,
            "return>0",
            "tens of steps an episode: about 10,000 episodes",
        ),
        BenchEnv(
            "lavacrossing",
            "LavaCrossingS9N1 slip 0.2",
            _minigrid("MiniGrid-LavaCrossingS9N1-v0"),
            250_000,
            "return>0",
            "longer episodes than LavaGap's; 250k keeps the full run to hours (1M: --budget)",
        ),
    )
}


# --- our learner ---------------------------------------------------------------------------


def _fields(cls: Any) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def train_ours(
    spec: EnvSpec, steps: int, seed: int, settings: dict[str, Any] | None = None
) -> tuple[Any, dict[str, Any], dict[str, list[float]]]:
    """Train DQN HULA on ``spec`` for ``steps`` environment steps: (policy, stats, curve)."""
    from hula_service.learn.dqn import DQNConfig, train_env

    if "steps" not in _fields(DQNConfig):
        raise RuntimeError("bench/learner.py needs DQNConfig(steps=...): a newer hula_service")
    config = DQNConfig(env=spec, steps=steps, seed=seed, **(settings or {}))
    policy = train_env(config, progress=False)
    stats = dict(policy.stats)
    if "curve" not in stats:
        raise RuntimeError("bench/learner.py needs policy.stats['curve']: a newer hula_service")
    return policy, stats, dict(stats["curve"])


def ours_speed_settings(steps: int) -> dict[str, Any]:
    """SB3's DQN defaults in our learner's terms: 8 copies x 2 updates a vector step = SB3's
    one update per 4 steps; the target sync of 10,000 steps = 2,500 updates; SB3's DQN
    algorithm (one-step targets, no double Q, no weight averaging). Ours still learns M."""
    return {
        "n_step": 1,
        "double_q": False,
        "average": 0.0,
        "batch_size": SB3_DEFAULTS["batch_size"],
        "buffer_size": min(SB3_DEFAULTS["buffer_size"], steps),
        "learning_starts": SB3_DEFAULTS["learning_starts"],
        "gamma": SB3_DEFAULTS["gamma"],
        "lr": SB3_DEFAULTS["learning_rate"],
        "hidden": (64, 64),
        "num_envs": 8,
        "updates_per_step": 2,
        "target_sync": SB3_DEFAULTS["target_update_interval"] // SB3_DEFAULTS["train_freq"],
    }


# --- SB3 -----------------------------------------------------------------------------------


def sb3_kwargs(env: BenchEnv, steps: int) -> dict[str, Any]:
    """SB3's arguments on ``env``: the Zoo's or none, the buffer capped at the budget (a larger
    one never fills; Taxi's one-hot int64 observations would take 8 GB at SB3's 1M)."""
    kwargs = dict(env.sb3)
    kwargs["buffer_size"] = min(int(kwargs.get("buffer_size", SB3_DEFAULTS["buffer_size"])), steps)
    return kwargs


def train_sb3(
    spec: EnvSpec, steps: int, seed: int, kwargs: dict[str, Any]
) -> tuple[Any, dict[str, Any], dict[str, list[float]]]:
    """Train SB3's DQN on ``spec`` (flattened) for ``steps`` steps: (model, stats, curve)."""
    from stable_baselines3 import DQN
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    monitors: list[Monitor] = []

    def make() -> Monitor:
        monitors.append(Monitor(spec.make_env(flatten=True)))
        return monitors[-1]

    class CountingDQN(DQN):
        """SB3's DQN counting its gradient steps through ``train``, its public hook."""

        gradient_updates = 0

        def train(self, gradient_steps: int, batch_size: int = 100) -> None:
            self.gradient_updates += gradient_steps
            super().train(gradient_steps, batch_size)

    model = CountingDQN(
        "MlpPolicy", DummyVecEnv([make]), seed=seed, device="cpu", verbose=0, **kwargs
    )
    start = time.perf_counter()
    model.learn(total_timesteps=steps, progress_bar=False)
    wall = time.perf_counter() - start
    (monitor,) = monitors
    rets = [float(r) for r in monitor.get_episode_rewards()]
    ends = np.cumsum(monitor.get_episode_lengths()).tolist()
    stats = {
        "env_steps": int(model.num_timesteps),
        "episodes": len(rets),
        "gradient_updates": int(model.gradient_updates),
        "wall_time_s": round(wall, 3),
    }
    return model, stats, learning_curve(ends, rets, int(model.num_timesteps))


# --- jobs ----------------------------------------------------------------------------------


def learning_curve(ends: Sequence[int], returns: Sequence[float], steps: int) -> dict[str, Any]:
    """The mean return of the last :data:`CURVE_WINDOW` episodes ended by each of
    :data:`CURVE_POINTS` points evenly over ``steps`` (``None`` before the first ended)."""
    ends_arr = np.asarray(ends, dtype=np.int64)
    rets = np.asarray(returns, dtype=np.float64)
    points = np.linspace(steps / CURVE_POINTS, steps, CURVE_POINTS).round().astype(np.int64)
    out: dict[str, list[Any]] = {"env_steps": [], "episodes": [], "mean_return": []}
    for x in points:
        n = int(np.searchsorted(ends_arr, x, side="right"))
        out["env_steps"].append(int(x))
        out["episodes"].append(n)
        out["mean_return"].append(float(rets[max(0, n - CURVE_WINDOW) : n].mean()) if n else None)
    return out


def evaluate(
    act: Callable[[Any], int], env: Any, episodes: int, success: Success
) -> dict[str, Any]:
    """Greedy episodes with reset seeds EVAL_SEED + i: returns, successes and lengths."""
    returns, successes, lengths = [], [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED + i)
        total, n, terminated = 0.0, 0, False
        while n < MAX_EVAL_STEPS:
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total += float(reward)
            n += 1
            if terminated or truncated:
                break
        ok = {
            "return>0": total > 0,
            "terminated": bool(terminated),
            "return>=475": total >= 475,
        }[success]
        returns.append(total)
        successes.append(bool(ok))
        lengths.append(n)
    env.close()
    return {
        "mean_return": float(np.mean(returns)),
        "success_rate": float(np.mean(successes)),
        "mean_length": float(np.mean(lengths)),
        "returns": returns,
    }


def run_job(job: dict[str, Any], keep: Path | None = None) -> dict[str, Any]:
    """Train (and, for a comparison job, evaluate) one learner; the job's JSON result. Our
    policy is saved to ``keep`` where given."""
    import torch

    torch.set_num_threads(1)
    env = ENVS[job["env"]]
    steps, seed, start = int(job["budget"]), int(job["seed"]), time.perf_counter()
    speed = job["kind"] == "speed"
    if job["learner"] == "ours":
        policy, stats, curve = train_ours(
            env.spec, steps, seed, ours_speed_settings(steps) if speed else None
        )
        settings = {k: v for k, v in policy.settings.items() if k != "env"}
        if keep is not None:
            policy.save(keep)

        def act(obs: Any) -> int:
            return int(policy.act(obs))

        eval_env = None if speed else env.spec.make_env()
    else:
        kwargs = {"buffer_size": min(SB3_DEFAULTS["buffer_size"], steps)}
        if not speed:
            kwargs = sb3_kwargs(env, steps)
        model, stats, curve = train_sb3(env.spec, steps, seed, kwargs)
        net = kwargs.get("policy_kwargs", {}).get("net_arch", [64, 64])
        settings = {**SB3_DEFAULTS, **kwargs, "net_arch": net}

        def act(obs: Any) -> int:
            return int(model.predict(obs, deterministic=True)[0])

        eval_env = None if speed else env.spec.make_env(flatten=True)
    result: dict[str, Any] = {
        "format": FORMAT,
        "job": job,
        "settings": _jsonable(settings),
        "train": {
            k: stats[k]
            for k in ("env_steps", "episodes", "gradient_updates", "wall_time_s")
            if k in stats
        },
        "steps_per_s": stats["env_steps"] / max(stats["wall_time_s"], 1e-9),
        "curve": curve,
    }
    if eval_env is not None:
        result["eval"] = evaluate(act, eval_env, int(job["eval_episodes"]), env.success)
        if job["learner"] == "ours":
            result["variance_spearman"] = exact_spearman(policy)
    result["job_wall_s"] = round(time.perf_counter() - start, 3)
    return result


def exact_spearman(policy: Any) -> float | None:
    """The Spearman correlation of the learned variance with the exact variance of the greedy
    policy's return over the states it reaches, where the env publishes its transition table
    (Gymnasium's toy text: ``hula evaluate``'s figure); ``None`` elsewhere or where undefined."""
    from hula_service.evaluate.toytext import has_transition_table, toytext_agreement

    env = policy.make_env()
    try:
        if not has_transition_table(env):
            return None
        value = toytext_agreement(policy, env=env).get("spearman")
        return None if value is None else float(value)
    finally:
        env.close()


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return repr(value)


def job_name(job: dict[str, Any]) -> str:
    if job["kind"] == "speed":
        return f"speed-{job['env']}-{job['learner']}-{job['budget']}"
    return (
        f"{job['env']}-{job['learner']}-seed{job['seed']}-{job['budget']}-e{job['eval_episodes']}"
    )


def write_json(path: Path, data: Any) -> None:
    """Atomically, through a temporary file in the same folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(_jsonable(data), indent=1, sort_keys=True, allow_nan=False) + "\n"
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def cached(path: Path, job: dict[str, Any]) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    ok = isinstance(data, dict) and data.get("format") == FORMAT and data.get("job") == job
    return data if ok else None


def _job_in_worker(job: dict[str, Any], path: str) -> dict[str, Any]:
    # Our trained policies are kept beside the results (policies/<job>), for hula evaluate.
    keep = Path(path).parent.parent / "policies" / Path(path).stem
    result = run_job(job, keep=keep if job["learner"] == "ours" else None)
    write_json(Path(path), result)
    return result


def run_jobs(jobs: list[dict[str, Any]], out: Path, workers: int) -> list[dict[str, Any]]:
    """Each job's result, from the cache or run (``workers`` processes, one job each)."""
    results: dict[str, dict[str, Any]] = {}
    todo = []
    for job in jobs:
        path = out / "jobs" / f"{job_name(job)}.json"
        hit = cached(path, job)
        if hit is not None:
            results[job_name(job)] = hit
        else:
            todo.append((job, path))
    print(f"{len(jobs)} jobs: {len(jobs) - len(todo)} cached, {len(todo)} to run", flush=True)

    def done(job: dict[str, Any], result: dict[str, Any]) -> None:
        results[job_name(job)] = result
        print(
            f"  {job_name(job):<44} {result['train']['env_steps']:>9,} steps "
            f"{result['steps_per_s']:>8,.0f}/s  {result['job_wall_s']:>7.1f} s"
            + (f"  return {result['eval']['mean_return']:.3f}" if "eval" in result else ""),
            flush=True,
        )

    failed: list[str] = []

    def failure(job: dict[str, Any], exc: BaseException) -> None:
        failed.append(job_name(job))
        print(f"  {job_name(job):<44} FAILED: {type(exc).__name__}: {exc}", flush=True)

    if workers <= 1:
        for job, path in todo:
            try:
                done(job, _job_in_worker(job, str(path)))
            except Exception as exc:
                failure(job, exc)
    elif todo:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx, max_tasks_per_child=1) as pool:
            futures = {pool.submit(_job_in_worker, job, str(path)): job for job, path in todo}
            for future in as_completed(futures):
                try:
                    done(futures[future], future.result())
                except Exception as exc:
                    failure(futures[future], exc)
    if failed:
        raise SystemExit(
            f"{len(failed)} jobs failed ({', '.join(failed)}); the others are cached in "
            f"{out / 'jobs'}: rerun to retry the failed ones"
        )
    return [results[job_name(job)] for job in jobs]


# --- the report ----------------------------------------------------------------------------


def t_interval(values: Sequence[float]) -> tuple[float, float, float]:
    """Mean and 95% t-interval of ``values`` (NaN bounds for fewer than 2)."""
    from scipy import stats

    x = np.asarray(values, dtype=np.float64)
    m = float(x.mean())
    if len(x) < 2:
        return m, math.nan, math.nan
    half = float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    return m, m - half, m + half


def welch_difference(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """Mean of ``a`` less mean of ``b`` and its 95% Welch interval (NaN for fewer than 2)."""
    from scipy import stats

    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    d = float(x.mean() - y.mean())
    if len(x) < 2 or len(y) < 2:
        return d, math.nan, math.nan
    vx, vy = x.var(ddof=1) / len(x), y.var(ddof=1) / len(y)
    if vx + vy == 0:
        return d, d, d
    dof = (vx + vy) ** 2 / (vx**2 / (len(x) - 1) + vy**2 / (len(y) - 1))
    half = float(stats.t.ppf(0.975, dof) * math.sqrt(vx + vy))
    return d, d - half, d + half


def verdict(ours: Sequence[float], sb3: Sequence[float]) -> str:
    d, lo, hi = welch_difference(ours, sb3)
    if math.isnan(lo):
        return "ours >= SB3 (1 seed)" if d >= 0 else "ours < SB3 (1 seed)"
    if lo > 0:
        return "ours >= SB3 (better)"
    if hi < 0:
        return "ours < SB3"
    return "ours >= SB3 (within interval)"


def _ci(values: Sequence[float], fmt: str = ".3f", rate: bool = False) -> str:
    """Mean [95% t-interval]; a rate's interval clipped to [0, 1]."""
    m, lo, hi = t_interval(values)
    if rate and not math.isnan(lo):
        lo, hi = max(lo, 0.0), min(hi, 1.0)
    if math.isnan(lo):
        return f"{m:{fmt}}"
    return f"{m:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]"


def summarize(results: list[dict[str, Any]], envs: list[str]) -> dict[str, Any]:
    """Per environment and learner: the per-seed numbers and their means and intervals."""
    out: dict[str, Any] = {}
    for key in envs:
        rows: dict[str, Any] = {}
        for learner in ("ours", "sb3"):
            rs = [
                r
                for r in results
                if r["job"]["kind"] == "compare"
                and r["job"]["env"] == key
                and r["job"]["learner"] == learner
            ]
            rs.sort(key=lambda r: r["job"]["seed"])
            rows[learner] = {
                "seeds": [r["job"]["seed"] for r in rs],
                "return": [r["eval"]["mean_return"] for r in rs],
                "success": [r["eval"]["success_rate"] for r in rs],
                "steps_per_s": [r["steps_per_s"] for r in rs],
                "env_steps": [r["train"]["env_steps"] for r in rs],
                "variance_spearman": [r.get("variance_spearman") for r in rs],
            }
            for metric in ("return", "success", "steps_per_s"):
                m, lo, hi = t_interval(rows[learner][metric])
                rows[learner][f"{metric}_mean"] = m
                rows[learner][f"{metric}_ci"] = [lo, hi]
        d, lo, hi = welch_difference(rows["ours"]["return"], rows["sb3"]["return"])
        rows["return_difference"] = {"mean": d, "ci": [lo, hi]}
        rows["verdict"] = verdict(rows["ours"]["return"], rows["sb3"]["return"])
        rows["faster"] = rows["ours"]["steps_per_s_mean"] >= rows["sb3"]["steps_per_s_mean"]
        out[key] = rows
    return out


def _spearman_text(values: list[float | None]) -> str:
    """The seeds' Spearman correlations, lowest first; ``n/a`` without an exact answer (no
    transition table) or where the learned variance is constant."""
    known = sorted(v for v in values if v is not None)
    missing = len(values) - len(known)
    if not known:
        return "n/a"
    return ", ".join(f"{v:.3f}" for v in known) + (f" ({missing} n/a)" if missing else "")


def table(summary: dict[str, Any], budgets: dict[str, int], speed: dict[str, Any] | None) -> str:
    """The results as a markdown table (aligned, so that it also reads as plain text)."""
    head = [
        "env",
        "budget",
        "ours return",
        "SB3 return",
        "ours success",
        "SB3 success",
        "ours steps/s",
        "SB3 steps/s",
        "ours/SB3 speed",
        "verdict (return)",
        "ours variance: Spearman with exact",
    ]
    rows = [head]
    for key, s in summary.items():
        o, b = s["ours"], s["sb3"]
        rows.append(
            [
                ENVS[key].label,
                f"{budgets[key]:,}",
                _ci(o["return"]),
                _ci(b["return"]),
                _ci(o["success"], ".2f", rate=True),
                _ci(b["success"], ".2f", rate=True),
                f"{o['steps_per_s_mean']:,.0f}",
                f"{b['steps_per_s_mean']:,.0f}",
                f"{o['steps_per_s_mean'] / b['steps_per_s_mean']:.2f}x",
                s["verdict"],
                _spearman_text(o["variance_spearman"]),
            ]
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = [
        "| " + " | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) + " |" for r in rows
    ]
    lines.insert(1, "|" + "|".join("-" * (w + 2) for w in widths) + "|")
    text = "\n".join(lines) + "\n"
    if speed is not None:
        o, b = speed["ours"], speed["sb3"]
        text += (
            f"\nSame settings (SB3's DQN defaults: batch 32, 1 update per 4 steps, target sync "
            f"10,000 steps, net [64, 64], one-step targets without double Q or weight "
            f"averaging; ours learns M beside Q; {ENVS[speed['env']].spec.name}, "
            f"{speed['budget']:,} steps, seed 0): ours {o['steps_per_s']:,.0f} steps/s "
            f"({o['train'].get('gradient_updates', 0):,} updates, 8 copies), SB3 "
            f"{b['steps_per_s']:,.0f} steps/s ({b['train'].get('gradient_updates', 0):,} "
            f"updates, 1 copy): ours/SB3 {o['steps_per_s'] / b['steps_per_s']:.2f}x "
            f"(ours at least SB3's: {'yes' if o['steps_per_s'] >= b['steps_per_s'] else 'no'}).\n"
        )
    return text


def figure(results: list[dict[str, Any]], envs: list[str], path: Path) -> None:
    """The learning curves, one panel an environment: the mean over seeds and their range."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(4, len(envs))
    rows = math.ceil(len(envs) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.3 * rows), squeeze=False)
    styles = {"ours": ("DQN HULA (ours)", "tab:blue"), "sb3": ("SB3 DQN", "tab:orange")}
    legend: dict[str, Any] = {}
    for ax, key in zip(axes.flat, envs, strict=False):
        for learner, (label, color) in styles.items():
            runs = [
                r
                for r in results
                if r["job"]["kind"] == "compare"
                and r["job"]["env"] == key
                and r["job"]["learner"] == learner
            ]
            if not runs:
                continue
            budget = max(int(r["train"]["env_steps"]) for r in runs)
            grid = np.linspace(budget / CURVE_POINTS, budget, CURVE_POINTS)
            arr = np.vstack([_on_grid(r["curve"], grid) for r in runs])
            with _quiet():  # all-NaN columns: before any run's first ended episode
                mean = np.nanmean(arr, axis=0)
                low, high = np.nanmin(arr, axis=0), np.nanmax(arr, axis=0)
            n = len(runs)
            (line,) = ax.plot(grid, mean, color=color)
            ax.fill_between(grid, low, high, color=color, alpha=0.2, linewidth=0)
            legend.setdefault(f"{label} ({n} seed{'s' * (n > 1)})", line)
        ax.set_title(ENVS[key].label, fontsize=10)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(f"return (last {CURVE_WINDOW} episodes)")
        ax.grid(alpha=0.3)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 3))
    for ax in list(axes.flat)[len(envs) :]:
        ax.set_visible(False)
    fig.legend(list(legend.values()), list(legend), loc="lower center", ncol=2, frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _on_grid(curve: dict[str, Any], grid: np.ndarray) -> np.ndarray:
    """A run's curve interpolated onto ``grid``: NaN outside its first and last points."""
    pairs = [
        (x, y)
        for x, y in zip(curve["env_steps"], curve["mean_return"], strict=True)
        if y is not None
    ]
    if not pairs:
        return np.full_like(grid, math.nan)
    x, y = np.asarray(pairs, dtype=np.float64).T
    inside = (grid >= x[0]) & (grid <= x[-1])
    return np.where(inside, np.interp(grid, x, y), math.nan)


class _quiet:
    """Silences numpy's all-NaN slice warnings (a point before any episode ended)."""

    def __enter__(self) -> None:
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc: object) -> None:
        self._w.__exit__(*exc)


DOCS = Path(__file__).resolve().parent.parent / "docs" / "benchmarks"
DOCS_BEGIN, DOCS_END = "<!-- learner-results -->", "<!-- /learner-results -->"


def fill_docs(text: str, figure_path: Path) -> None:
    """Put ``text`` between the markers of docs/benchmarks/learner.md and the figure beside it."""
    doc = DOCS / "learner.md"
    page = doc.read_text(encoding="utf-8")
    begin, end = page.find(DOCS_BEGIN), page.find(DOCS_END)
    if begin == -1 or end < begin:
        raise SystemExit(f"{doc} has no {DOCS_BEGIN} ... {DOCS_END} section to fill")
    page = page[: begin + len(DOCS_BEGIN)] + "\n" + text + page[end:]
    doc.write_text(page, encoding="utf-8")
    (DOCS / "learner_curves.png").write_bytes(figure_path.read_bytes())
    print(f"wrote {doc} and {DOCS / 'learner_curves.png'}")


# --- main ----------------------------------------------------------------------------------


def parse_budgets(items: Sequence[str], envs: Sequence[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for item in items:
        for part in item.split(","):
            key, sep, value = part.partition("=")
            if not sep or key not in ENVS:
                raise SystemExit(f"--budget: KEY=STEPS with KEY one of {', '.join(ENVS)}")
            out[key] = int(float(value))
            if out[key] < 1:
                raise SystemExit("--budget: steps must be positive")
    return out


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description="DQN HULA (our defaults) against Stable-Baselines3's DQN at equal steps"
    )
    parser.add_argument("--envs", default=",".join(ENVS), help=f"of {', '.join(ENVS)} (all)")
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 (3)")
    parser.add_argument(
        "--budget", action="append", default=[], help="KEY=STEPS, repeatable or comma-separated"
    )
    parser.add_argument(
        "--eval-episodes",
        type=int,
        help=f"per agent ({EVAL_EPISODES}; --quick {QUICK_EVAL_EPISODES})",
    )
    parser.add_argument(
        "--speed-steps",
        type=int,
        help=f"of the same-settings row ({SPEED_STEPS:,}; --quick {QUICK_SPEED_STEPS:,})",
    )
    parser.add_argument("--no-speed", action="store_true", help="leave out the same-settings row")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (2)")
    parser.add_argument(
        "--out",
        type=Path,
        help="results and cache (bench/results/learner; --quick: build/bench-learner-quick)",
    )
    parser.add_argument(
        "--quick", action="store_true", help=f"a smoke check: {QUICK_BUDGET:,} steps an env"
    )
    parser.add_argument(
        "--docs", action="store_true", help="also fill docs/benchmarks/learner.md and its figure"
    )
    args = parser.parse_args(argv)
    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    unknown = [e for e in envs if e not in ENVS]
    if unknown or not envs:
        raise SystemExit(f"--envs: choose from {', '.join(ENVS)}")
    if args.seeds < 1 or args.jobs < 1:
        raise SystemExit("--seeds and --jobs must be positive")
    budgets = {e: QUICK_BUDGET if args.quick else ENVS[e].budget for e in envs}
    budgets.update(parse_budgets(args.budget, envs))
    eval_episodes = args.eval_episodes or (QUICK_EVAL_EPISODES if args.quick else EVAL_EPISODES)
    speed_steps = args.speed_steps or (QUICK_SPEED_STEPS if args.quick else SPEED_STEPS)
    out = args.out or (RESULTS if not args.quick else Path("build/bench-learner-quick"))
    start = time.perf_counter()

    jobs: list[dict[str, Any]] = []
    if not args.no_speed:
        for learner in ("ours", "sb3"):
            jobs.append(
                {
                    "kind": "speed",
                    "env": SPEED_ENV,
                    "learner": learner,
                    "seed": 0,
                    "budget": speed_steps,
                    "eval_episodes": 0,
                }
            )
    for key in sorted(envs, key=lambda e: -budgets[e]):  # the longest first: better packing
        for seed in range(args.seeds):
            for learner in ("ours", "sb3"):  # one seed's two side by side
                jobs.append(
                    {
                        "kind": "compare",
                        "env": key,
                        "learner": learner,
                        "seed": seed,
                        "budget": budgets[key],
                        "eval_episodes": eval_episodes,
                    }
                )
    results = run_jobs(jobs, out, args.jobs)
    summary = summarize(results, envs)
    speed = None
    if not args.no_speed:
        speed = {
            "env": SPEED_ENV,
            "budget": speed_steps,
            **{r["job"]["learner"]: r for r in results if r["job"]["kind"] == "speed"},
        }
    text = table(summary, budgets, speed)
    wall = time.perf_counter() - start
    job_s = sum(r["job_wall_s"] for r in results)
    timing = (
        f"Took {wall / 60:.1f} min of wall time here ({args.jobs} jobs at once; the {len(jobs)} "
        f"jobs' own times add up to {job_s / 60:.1f} min, cached ones included: ours "
        f"{sum(r['job_wall_s'] for r in results if r['job']['learner'] == 'ours') / 60:.1f}, "
        f"SB3 {sum(r['job_wall_s'] for r in results if r['job']['learner'] == 'sb3') / 60:.1f})."
    )
    header = (
        f"Greedy evaluation on {eval_episodes} episodes a seed ({args.seeds} seed"
        f"{'s' * (args.seeds > 1)}; mean [95% t-interval of the per-seed means]); success: "
        + "; ".join(f"{ENVS[e].label}: {SUCCESS[ENVS[e].success]}" for e in envs)
        + ".\n\n"
    )
    print()
    print(text)
    print(timing)
    out.mkdir(parents=True, exist_ok=True)
    figure(results, envs, out / "learning_curves.png")
    (out / "results.md").write_text(header + text + "\n" + timing + "\n", encoding="utf-8")
    write_json(
        out / "results.json",
        {
            "format": FORMAT,
            "envs": {
                e: {
                    "spec": ENVS[e].spec.to_json(),
                    "budget": budgets[e],
                    "success": ENVS[e].success,
                    "budget_note": ENVS[e].budget_note,
                    "sb3": sb3_kwargs(ENVS[e], budgets[e]),
                }
                for e in envs
            },
            "seeds": args.seeds,
            "eval_episodes": eval_episodes,
            "summary": summary,
            "speed": speed,
            "jobs": results,
            "wall_time_s": round(wall, 1),
            "jobs_wall_time_s": round(job_s, 1),
            "workers": args.jobs,
            "versions": _versions(),
        },
    )
    print(f"wrote {out / 'results.json'}, {out / 'results.md'}, {out / 'learning_curves.png'}")
    if args.docs:
        fill_docs(header + text + "\n" + timing + "\n", out / "learning_curves.png")


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "cpus": str(os.cpu_count()),
    }
    for name in ("hula", "torch", "gymnasium", "stable-baselines3", "minigrid", "numpy"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


if __name__ == "__main__":
    main()
