"""What a trained policy is measured by: its exact variance, agreement, and deployment."""

from __future__ import annotations

from typing import Any

import numpy as np

from hula_envs.world import World
from hula_service.evaluate import exact, montecarlo, partial_truth
from hula_service.evaluate.agreement import agreement_of
from hula_service.evaluate.deployment import Rule
from hula_service.policies.policy import Policy


def gamma_of(policy: Policy) -> float:
    return float(policy.settings.get("gamma", 0.9))


def true_moments(policy: Policy) -> exact.Moments:
    """Exact return moments of the policy's greedy moves, acting alone, at its own gamma."""
    _, move, _ = policy.per_state()
    return exact.return_moments(
        policy.world, exact.move_probs(policy.world, move), gamma_of(policy)
    )


def true_variance(policy: Policy) -> np.ndarray:
    """The ground-truth variance of each cell under the policy's greedy moves, acting alone.

    Fully observable worlds: the exact variance of the discounted return. Window worlds: the
    variance of the return-to-go pooled over the cells that share each window, over greedy
    rollouts of the evaluation horizon (:mod:`hula_service.evaluate.partial_truth`).
    """
    if policy.world.observation == "position":
        return true_moments(policy).variance
    _, move, _ = policy.per_state()
    pooled = partial_truth.pooled_variance(
        policy.world, move, horizon=policy.world.max_episode_steps, gamma=gamma_of(policy)
    )
    return pooled.cell_variance()


def agreement(policy: Policy, ns: tuple[int, ...] = (5, 10)) -> dict[str, Any]:
    """Top-N agreement and Spearman of the learned against the true variance (free states)."""
    _, _, est = policy.per_state()
    return agreement_of(est, true_variance(policy), policy.world.free_states, ns)


def evaluate_rule(
    world: World,
    rule: Rule,
    *,
    budget: int | None,
    horizon: int,
    episodes: int | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Exact deployment numbers, or Monte Carlo with intervals when ``episodes`` is given."""
    if episodes is None:
        res = exact.deployment(
            world, exact.move_probs(world, rule.moves), rule.ask, budget=budget, horizon=horizon
        )
        return {"method": "exact", **res.as_dict()}
    mc = montecarlo.deployment(
        world, rule, budget=budget, horizon=horizon, episodes=episodes, seed=seed
    )
    return {"method": "monte_carlo", **mc.as_dict()}


def variance_map(world: World, values: np.ndarray) -> str:
    """A text map: each free cell shows its value's decile of the maximum (0-9)."""
    top = float(values[world.free_states].max()) if len(world.free_states) else 0.0
    marks = {}
    for s in world.free_states:
        level = 0 if top <= 0 else min(9, int(10 * values[s] / top))
        marks[int(s)] = str(level)
    return world.draw(marks)
