"""hula_envs.table_planner: the optimal move by value iteration on a published transition table
(Gymnasium's toy text), checked against answers known exactly."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from hula_envs.experts import (
    NO_ACTION,
    NoShippedExpert,
    TransitionTablePlanner,
    default_expert,
    load_expert,
)
from hula_envs.table_planner import optimal_q
from hula_envs.wrappers import ActionSubset


def _episodes(env: gym.Env, expert: TransitionTablePlanner, n: int) -> tuple[float, float]:
    returns, wins = [], 0
    for i in range(n):
        env.reset(seed=i)
        total = 0.0
        while True:
            _, r, term, trunc, _ = env.step(expert(env))
            total += float(r)
            if term or trunc:
                break
        returns.append(total)
        wins += bool(term and r > 0)
    return float(np.mean(returns)), wins / n


def test_a_two_state_table_solved_exactly() -> None:
    # State 0: action 0 stays (reward 1), action 1 ends (reward 5). Staying is worth
    # 1 / (1 - 0.9) = 10 > 5; in state 1 (absorbing) nothing is earned.
    table = {
        0: {0: [(1.0, 0, 1.0, False)], 1: [(1.0, 1, 5.0, True)]},
        1: {0: [(1.0, 1, 0.0, True)], 1: [(1.0, 1, 0.0, True)]},
    }
    q = optimal_q(table, 0.9)
    assert q[0] == pytest.approx([10.0, 5.0]) and q[1] == pytest.approx([0.0, 0.0])
    with pytest.raises(ValueError, match=r"0 \.\. n-1"):
        optimal_q({1: table[0]}, 0.9)


def test_the_shipped_expert_of_toy_text_envs_plays_optimally() -> None:
    lake = gym.make("FrozenLake-v1")
    planner = default_expert(lake)
    assert isinstance(planner, TransitionTablePlanner)
    _, success = _episodes(lake, planner, 300)
    assert success > 0.7  # the 4x4 slippery lake's optimum is about 0.74 within 100 steps
    cliff = gym.make("CliffWalking-v1")
    assert _episodes(cliff, default_expert(cliff), 3) == (-13.0, 0.0)  # the shortest path
    taxi = gym.make("Taxi-v4")
    mean, success = _episodes(taxi, default_expert(taxi), 50)
    assert success == 1.0 and mean > 0


def test_moves_are_those_the_wrappers_offer() -> None:
    # Right (2) and down (1) only, as indices 0 and 1 of the subset: going down first or right
    # first, a safe path of six moves reaches the goal; on the tie the lowest base action wins.
    lake = ActionSubset(gym.make("FrozenLake-v1", is_slippery=False), [2, 1])
    planner = TransitionTablePlanner()
    lake.reset(seed=0)
    assert planner(lake) == 1  # down (base action 1), index 1 of the subset
    assert _episodes(lake, planner, 2) == (1.0, 1.0)
    assert load_expert("hula_envs.experts:TransitionTablePlanner")(lake) in (0, 1)


def test_errors_say_what_is_missing() -> None:
    with pytest.raises(ValueError, match="reset"):
        TransitionTablePlanner()(gym.make("FrozenLake-v1"))
    with pytest.raises(ValueError, match="transition table"):
        pole = gym.make("CartPole-v1")
        pole.reset(seed=0)
        TransitionTablePlanner()(pole)
    with pytest.raises(NoShippedExpert):
        default_expert(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="gamma"):
        TransitionTablePlanner(gamma=1.0)
    assert NO_ACTION == -1
