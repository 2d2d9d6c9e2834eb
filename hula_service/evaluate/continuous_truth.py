"""Ground truth for a continuous policy's learned variance: the Monte Carlo variance of the
discounted return from states sampled along the policy's own episodes.

A state is copied and set back through the environment's public attributes: MuJoCo's
``data.qpos``/``data.qvel`` and ``set_state(qpos, qvel)``, or a classic-control env's
``state`` (Pendulum, MountainCarContinuous, CartPole). From each sampled state, ``rollouts``
copies follow the policy (with the env's noise, reseeded per rollout) past the episode's time
limit, until ``gamma^H < 1e-3``: the learned M bootstraps at truncation, so its return is the
infinite-horizon one. The Spearman correlation of the learned variance with the rollouts'
variance ranks the states as the robot would when it asks.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from hula_service.evaluate.env_deployment import flat_batch
from hula_service.policies.continuous import ContinuousPolicy
from hula_service.progress import progress_bar

TAIL = 1e-3
"""Rollouts stop once the discount has fallen below this."""


class NoSettableState(ValueError):
    """The environment's state cannot be set through its public attributes."""


def get_state(env: Any) -> Any:
    """A copy of the true state of ``env.unwrapped``."""
    base = env.unwrapped
    data = getattr(base, "data", None)
    if data is not None and hasattr(base, "set_state"):
        return (np.array(data.qpos), np.array(data.qvel))
    if getattr(base, "state", None) is not None:
        return np.array(base.state, dtype=np.float64)
    raise NoSettableState(
        f"{type(base).__name__} has neither MuJoCo's set_state nor a 'state' attribute: "
        "its state cannot be set for Monte Carlo rollouts"
    )


def set_state(env: Any, state: Any) -> None:
    base = env.unwrapped
    if isinstance(state, tuple):
        base.set_state(*state)
    else:
        base.state = np.array(state)


def horizon(gamma: float) -> int:
    """Steps until ``gamma^H < TAIL``."""
    return 1 if gamma <= 0 else math.ceil(math.log(TAIL) / math.log(gamma))


def sample_states(
    policy: ContinuousPolicy, *, states: int, seed: int, max_episodes: int = 1_000
) -> list[tuple[Any, Any]]:
    """``states`` (observation, state) pairs along the policy's own episodes: each step kept
    with a probability that spreads them over about ``states / 20`` episodes."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x57A]))
    env = policy.make_env()
    out: list[tuple[Any, Any]] = []
    try:
        limit = env.spec.max_episode_steps if env.spec is not None else None
        keep = min(1.0, 20.0 / float(limit or 200))
        for episode in range(max_episodes):
            obs, _ = env.reset(seed=seed + episode)
            done = False
            while not done and len(out) < states:
                if rng.random() < keep:
                    out.append((copy.deepcopy(obs), get_state(env)))
                obs, _, terminated, truncated, _ = env.step(policy.act(obs))
                done = bool(terminated or truncated)
            if len(out) >= states:
                break
    finally:
        env.close()
    return out


def rollout_returns(
    policy: ContinuousPolicy,
    obs: Any,
    state: Any,
    *,
    rollouts: int,
    seed: int,
    envs: list[Any],
) -> NDArray[np.float64]:
    """The discounted returns from ``state`` of ``rollouts`` rollouts of the policy
    (``envs``: that many copies without a binding time limit)."""
    gamma = float(policy.settings.get("gamma", 0.99))
    steps = horizon(gamma)
    for i, env in enumerate(envs[:rollouts]):
        env.reset(seed=seed + i)
        set_state(env, state)
    current = [obs for _ in range(rollouts)]
    ret = np.zeros(rollouts)
    alive = np.ones(rollouts, dtype=bool)
    discount = 1.0
    for _ in range(steps):
        idx = np.flatnonzero(alive)
        if not len(idx):
            break
        batch = flat_batch(policy, [current[i] for i in idx])
        commands = policy.act_checked(batch)
        for k, i in enumerate(idx.tolist()):
            o, r, terminated, truncated, _ = envs[i].step(commands[k])
            ret[i] += discount * float(r)
            current[i] = o
            if terminated or truncated:
                alive[i] = False
        discount *= gamma
    return ret


def variance_truth(
    policy: ContinuousPolicy,
    *,
    states: int = 200,
    rollouts: int = 32,
    seed: int = 0,
    progress: bool = False,
) -> dict[str, Any]:
    """The learned variance against the Monte Carlo variance at ``states`` sampled states: the
    Spearman correlation, and each state's numbers."""
    if states < 3 or rollouts < 4:
        raise ValueError("needs at least 3 states and 4 rollouts each")
    from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

    with threadpool_limits(limits=1, user_api="blas"):  # batches of a few dozen: one thread
        return _variance_truth(policy, states, rollouts, seed, progress)


def _variance_truth(
    policy: ContinuousPolicy, states: int, rollouts: int, seed: int, progress: bool
) -> dict[str, Any]:
    gamma = float(policy.settings.get("gamma", 0.99))
    sampled = sample_states(policy, states=states, seed=seed)
    spec = dataclasses.replace(policy.env_spec, max_episode_steps=horizon(gamma) + 1)
    envs = [spec.make_env() for _ in range(rollouts)]
    mc_mean, mc_var, halves = [], [], []
    try:
        with progress_bar(
            total=len(sampled), desc="rollouts", enabled=progress, unit="state"
        ) as bar:
            for k, (obs, state) in enumerate(sampled):
                ret = rollout_returns(
                    policy, obs, state, rollouts=rollouts, seed=seed + 7919 * (k + 1), envs=envs
                )
                mc_mean.append(float(ret.mean()))
                mc_var.append(float(ret.var(ddof=1)))
                half = rollouts // 2
                halves.append((float(ret[:half].var(ddof=1)), float(ret[half:].var(ddof=1))))
                bar.update(1)
    finally:
        for env in envs:
            env.close()
    decided = policy.decide_checked(flat_batch(policy, [o for o, _ in sampled]))
    learned_var, learned_q = decided.variance, decided.q
    rho, rho_q = _spearman(learned_var, mc_var), _spearman(learned_q, mc_mean)
    first, second = zip(*halves, strict=True)
    return {
        "states": len(sampled),
        "rollouts": rollouts,
        "horizon": horizon(gamma),
        "spearman_variance": rho,
        "spearman_q": rho_q,
        # the ground truth's own reliability, a ceiling for any estimate: the Spearman of
        # the variances of two halves of the rollouts with each other
        "spearman_mc_halves": _spearman(first, second),
        "learned_variance": learned_var.tolist(),
        "mc_variance": mc_var,
        "learned_q": learned_q.tolist(),
        "mc_mean": mc_mean,
    }


def _spearman(a: Any, b: Any) -> float | None:
    """Spearman's correlation; ``None`` where either side is constant (no ranking)."""
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    return float(stats.spearmanr(a, b).statistic)
