"""Single seeded episodes of a deployment rule, step by step, for the rollout figure."""

from __future__ import annotations

from typing import Any

import numpy as np

from hula_envs.cells import GOAL, TRAP
from hula_envs.world import World
from hula_service.evaluate.deployment import Rule


def rollout(
    world: World, rule: Rule, *, budget: int | None, horizon: int, seed: int, start: int
) -> dict[str, Any]:
    """One episode from ``start``: the cells visited, where the expert was called, the return."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 23]))
    left = horizon if budget is None else budget
    state, ret = int(start), 0.0
    path = [list(world.cell_of(state))]
    calls: list[list[int]] = []
    outcome = "time limit"
    for _ in range(horizon):
        u_ask, u_move = rng.random(), rng.random()
        if left > 0 and world.expert_action[state] >= 0 and u_ask < rule.ask[state]:
            move = int(world.expert_action[state])
            calls.append(list(world.cell_of(state)))
            left -= 1
        else:
            move = world.sample_move(int(rule.moves[state]), u_move)
        nxt = int(world.move_next[state, move])
        ret += float(world.move_reward[state, move])
        terminated = bool(world.move_terminated[state, move])
        state = nxt
        path.append(list(world.cell_of(state)))
        if terminated:
            kind = int(world.grid.reshape(-1)[nxt])
            outcome = "goal" if kind == GOAL else "trap" if kind == TRAP else "ended"
            break
    return {
        "rule": rule.name,
        "budget": budget,
        "seed": seed,
        "start": list(world.cell_of(int(start))),
        "path": path,
        "calls": calls,
        "return": ret,
        "steps": len(path) - 1,
        "outcome": outcome,
    }


def start_cell(world: World, seed: int) -> int:
    """The start both agents of a rollout share, drawn from the world's start set."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 29]))
    return int(world.start_states[rng.integers(0, len(world.start_states))])
