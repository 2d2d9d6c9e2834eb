"""Q and M converge to the exact moments on a small chain; the paper's printed M update does not."""

from __future__ import annotations

import numpy as np
import pytest

from hula_envs.world import World
from hula_service.evaluate import exact, montecarlo
from hula_service.learn.tabular import TabularConfig, train

CHAIN = "S...G\n"
GAMMA = 0.9


@pytest.fixture(scope="module")
def chain_policy():
    config = TabularConfig(world=CHAIN, slip=0.4, episodes=40_000, num_envs=64, seed=3)
    return train(config, progress=False)


def _greedy_moments(policy):
    _, move, _ = policy.per_state()
    world = policy.world
    return move, exact.return_moments(world, exact.move_probs(world, move), GAMMA)


def test_q_and_m_converge_to_exact_moments(chain_policy) -> None:
    move, truth = _greedy_moments(chain_policy)
    free = chain_policy.world.free_states
    assert (move[free] == 3).all(), "the greedy policy on a chain goes right"
    q = chain_policy.q[free, move[free]]
    m = chain_policy.m[free, move[free]]
    np.testing.assert_allclose(q, truth.mean[free], rtol=0.03)
    np.testing.assert_allclose(m, truth.second[free], rtol=0.05)
    var = chain_policy.variance(chain_policy.world.observation_table[free])
    np.testing.assert_allclose(var, truth.variance[free], rtol=0.15, atol=20.0)


def test_exact_variance_matches_long_monte_carlo(chain_policy) -> None:
    move, truth = _greedy_moments(chain_policy)
    world = chain_policy.world
    free = world.free_states
    mc = montecarlo.return_moments(world, move, GAMMA, states=free, episodes=40_000, seed=0)
    np.testing.assert_allclose(mc.mean, truth.mean[free], atol=4 * mc.variance.max() ** 0.5 / 200)
    z = np.abs(mc.variance - truth.variance[free]) / mc.variance_se
    assert (z < 4).all(), z


def _paper_second_moment(world: World, probs: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """Fixed point of the paper's printed update M' = r^2 + 2 g Q(s', a') + g^2 M(s', a')."""
    free = world.free_states
    index = np.full(world.n_states, -1)
    index[free] = np.arange(len(free))
    p = probs[free]
    live = ~world.move_terminated[free]
    nxt = world.move_next[free]
    r = world.move_reward[free]
    trans = np.zeros((len(free), len(free)))
    for i in range(len(free)):
        for k in range(4):
            if live[i, k]:
                trans[i, index[nxt[i, k]]] += p[i, k]
    rhs = (p * r**2).sum(1) + 2 * GAMMA * (p * live * mean[nxt]).sum(1)
    out = np.zeros(world.n_states)
    out[free] = np.linalg.solve(np.eye(len(free)) - GAMMA**2 * trans, rhs)
    return out


def test_paper_uncorrected_formula_is_measurably_wrong(chain_policy) -> None:
    move, truth = _greedy_moments(chain_policy)
    world = chain_policy.world
    free = world.free_states
    probs = exact.move_probs(world, move)
    mc = montecarlo.return_moments(world, move, GAMMA, states=free, episodes=40_000, seed=1)
    mc_second = mc.variance + mc.mean**2
    paper = _paper_second_moment(world, probs, truth.mean)
    # The corrected second moment agrees with sampled returns; the printed one is far off.
    np.testing.assert_allclose(truth.second[free], mc_second, rtol=0.02)
    # Read as a variance, the printed update is off by far more than the sampling error,
    # most of all far from the goal, where the missing factor r matters most.
    paper_var = paper[free] - truth.mean[free] ** 2
    z = np.abs(paper_var - mc.variance) / mc.variance_se
    assert z[0] > 50 and np.abs(paper_var[0] - mc.variance[0]) > 0.2 * mc.variance[0], z
    assert (z[:-1] > 10).all(), z
