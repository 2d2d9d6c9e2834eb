"""Exact return moments from toy-text ``P`` tables: by hand, against Monte Carlo through the real
env and its wrappers, the agreement of a learned variance with them, and ``hula evaluate``."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from gymnasium import spaces
from numpy.typing import NDArray

from hula_envs.envspec import EnvSpec, WrapperSpec
from hula_service.cli import main
from hula_service.evaluate.toytext import (
    TransitionTable,
    compare_variance,
    reachable_states,
    return_moments,
    toytext_agreement,
    transition_table,
    truncated_moments,
)
from hula_service.policies.policy import PolicyBase
from hula_service.policies.spaces import ObservationSpace
from tests.evaluate.toytext_env import P_STAY
from tests.support.env_policies import env_policy

TWO = EnvSpec(entry_point="tests.evaluate.toytext_env:TwoStateEnv")
LAKE = EnvSpec(id="FrozenLake-v1")  # 4x4, slippery
CLIFF = EnvSpec(id="CliffWalking-v1", slip=0.2)
# Taxi with its actions reordered, and slips only among the moves (agent indices 0..3).
TAXI = EnvSpec(id="Taxi-v4", actions=(3, 2, 1, 0, 5, 4), slip=0.3, slip_actions=(0, 1, 2, 3))
GAMMA = 0.9
Z = 4.5
"""Monte Carlo tolerance, in standard errors."""


def optimal(table: TransitionTable, gamma: float, sweeps: int = 300) -> NDArray[np.int64]:
    """A greedy policy of value iteration: a policy whose episodes end."""
    step, r = table.next_matrix(), table.mean_reward().reshape(-1)
    v = np.zeros(table.n_states)
    for _ in range(sweeps):
        q = (r + gamma * (step @ v)).reshape(table.n_states, table.n_actions)
        v = q.max(axis=1)
    return np.asarray(q.argmax(axis=1), dtype=np.int64)


def mc_returns(
    spec: EnvSpec,
    start: int,
    first: int,
    actions: NDArray[np.int64],
    *,
    episodes: int,
    steps: int = 150,
    seed: int = 0,
) -> NDArray[np.float64]:
    """Discounted returns from ``(start, first)`` then ``actions``, through the env's wrappers
    (slip, subset); cut after ``steps`` steps, where ``GAMMA^steps`` is negligible."""
    env = spec.make_env(max_episode_steps=10 * steps)
    out = np.empty(episodes)
    for i in range(episodes):
        env.reset(seed=seed + i)
        env.unwrapped.s = start  # toy-text envs step from .s
        a, g, discount = first, 0.0, 1.0
        for _ in range(steps):
            obs, reward, terminated, truncated, _ = env.step(a)
            g += discount * float(reward)
            discount *= GAMMA
            assert not truncated
            if terminated:
                break
            a = int(actions[obs])
        out[i] = g
    env.close()
    return out


def assert_close(returns: NDArray[np.float64], q: float, m: float) -> None:
    n = len(returns)
    for sample, exact in ((returns, q), (returns**2, m)):
        se = float(sample.std(ddof=1)) / math.sqrt(n)
        assert abs(float(sample.mean()) - exact) <= Z * se + 1e-3 * (1 + abs(exact)), (
            float(sample.mean()),
            exact,
            se,
        )


# --- by hand -----------------------------------------------------------------------------------


def two_state(slip: float, gamma: float) -> tuple[float, float, float, float]:
    """Q and M of actions 0 and 1 in state 0, taking action 0 there (hand solved)."""
    half = slip / 2  # a slip draws either action
    stay = (1 - half) * P_STAY
    q0 = (stay + 2 * half) / (1 - gamma * stay)
    m0 = (stay * (1 + 2 * gamma * q0) + 4 * half) / (1 - gamma**2 * stay)
    q1 = (1 - half) * 2 + half * P_STAY * (1 + gamma * q0)
    m1 = (1 - half) * 4 + half * P_STAY * (1 + 2 * gamma * q0 + gamma**2 * m0)
    return q0, m0, q1, m1


@pytest.mark.parametrize("slip", [0.0, 0.3])
def test_two_states_by_hand(slip: float) -> None:
    table = transition_table(EnvSpec(entry_point=TWO.entry_point, slip=slip))
    sums = np.bincount(table.pair, weights=table.prob, minlength=4)
    np.testing.assert_allclose(sums, 1.0)
    pi = np.array([0, 0])
    moments = return_moments(table, pi, 0.8)
    q0, m0, q1, m1 = two_state(slip, 0.8)
    np.testing.assert_allclose(moments.q[0], [q0, q1], rtol=1e-12)
    np.testing.assert_allclose(moments.second[0], [m0, m1], rtol=1e-12)
    np.testing.assert_allclose(moments.q[1], 0.0)  # terminal: nothing after
    assert moments.variance[0, 0] == pytest.approx(m0 - q0**2)
    assert reachable_states(table, pi).tolist() == [0]  # state 1 is entered only by ending


def test_truncated_two_states_by_hand() -> None:
    table = transition_table(TWO)
    g, pi = 0.8, np.array([0, 0])
    one = truncated_moments(table, pi, g, 1)
    assert one.q[0] == pytest.approx(P_STAY) and one.second[0] == pytest.approx(P_STAY)
    assert np.isnan(one.q[1]) and one.visits.tolist() == [1.0, 0.0]
    # Two steps: visited at t=0 with 2 steps left, at t=1 (probability p) with 1 left.
    two = truncated_moments(table, pi, g, 2)
    p = P_STAY
    v2 = p * (1 + g * p)
    w2 = p * (1 + 2 * g * p + g * g * p)
    assert two.visits[0] == pytest.approx(1 + p)
    assert two.q[0] == pytest.approx((v2 + p * p) / (1 + p))
    assert two.second[0] == pytest.approx((w2 + p * p) / (1 + p))


def test_inputs_are_validated() -> None:
    table = transition_table(TWO)
    with pytest.raises(ValueError, match="one integer action per state"):
        return_moments(table, np.array([0]), 0.9)
    with pytest.raises(ValueError, match=r"in 0\.\.1"):
        return_moments(table, np.array([0, 2]), 0.9)
    with pytest.raises(ValueError, match="gamma"):
        return_moments(table, np.array([0, 0]), 1.0)
    with pytest.raises(ValueError, match="max_steps"):
        truncated_moments(table, np.array([0, 0]), 0.9, 0)
    with pytest.raises(ValueError, match="has no transition table"):
        transition_table(EnvSpec(entry_point="tests.evaluate.toy_env:ChainEnv"))
    clip = WrapperSpec("gymnasium.wrappers:ClipReward", {"min_reward": 0, "max_reward": 0.5})
    with pytest.raises(ValueError, match="ClipReward may change what P describes"):
        transition_table(EnvSpec(id="FrozenLake-v1", wrappers=(clip,)))
    with pytest.raises(ValueError, match="fickle passenger"):
        transition_table(EnvSpec(id="Taxi-v4", kwargs={"fickle_passenger": True}))


# --- against Monte Carlo through the real env ---------------------------------------------------


@pytest.mark.parametrize(
    ("spec", "start", "other", "middle"),
    [(LAKE, 0, 2, 9), (CLIFF, 36, 1, 25), (TAXI, None, 4, None)],
    ids=["frozenlake", "cliffwalking", "taxi"],
)
def test_moments_match_monte_carlo(
    spec: EnvSpec, start: int | None, other: int, middle: int | None
) -> None:
    table = transition_table(spec)
    pi = optimal(table, GAMMA)
    moments = return_moments(table, pi, GAMMA)
    assert table.initial is not None
    begin = int(np.flatnonzero(table.initial)[7]) if start is None else start
    reach = reachable_states(table, pi)
    mid = int(reach[len(reach) // 2]) if middle is None else middle
    pairs = [(begin, int(pi[begin])), (begin, other), (mid, int(pi[mid]))]
    assert other != pi[begin]  # one first action off the policy
    assert moments.variance[begin, pi[begin]] > 0
    for i, (s, a) in enumerate(pairs):
        returns = mc_returns(spec, s, a, pi, episodes=400, seed=1000 * i)
        assert_close(returns, float(moments.q[s, a]), float(moments.second[s, a]))


def test_truncated_moments_match_monte_carlo() -> None:
    """Every-visit returns-to-go cut at the limit, pooled by state (ratio estimates, their
    errors clustered by episode), through the env's own TimeLimit."""
    limit, gamma, episodes = 20, 0.95, 1500
    spec = EnvSpec(id="FrozenLake-v1", max_episode_steps=limit)
    table = transition_table(spec)
    assert table.max_episode_steps == limit
    pi = optimal(table, gamma)
    pooled = truncated_moments(table, pi, gamma, limit)
    unbounded = return_moments(table, pi, gamma)
    env = spec.make_env()
    sums = np.zeros((episodes, table.n_states, 3))  # visits, sum of G, sum of G^2
    for e in range(episodes):
        obs, _ = env.reset(seed=e)
        visited, rewards = [], []
        while True:
            visited.append(int(obs))
            obs, reward, terminated, truncated, _ = env.step(int(pi[obs]))
            rewards.append(float(reward))
            if terminated or truncated:
                break
        g = 0.0
        for s, r in zip(reversed(visited), reversed(rewards), strict=True):
            g = r + gamma * g
            sums[e, s] += (1.0, g, g * g)
    env.close()
    count = sums[..., 0].sum(axis=0)
    np.testing.assert_allclose(count / episodes, pooled.visits, rtol=0.1, atol=0.02)
    checked = 0
    for s in np.flatnonzero(count >= 300):
        for k, exact in ((1, pooled.q[s]), (2, pooled.second[s])):
            ratio = sums[:, s, k].sum() / count[s]
            se = math.sqrt(((sums[:, s, k] - ratio * sums[:, s, 0]) ** 2).sum()) / count[s]
            assert abs(ratio - exact) <= Z * se + 1e-9, (s, k, ratio, exact, se)
        checked += 1
    assert checked >= 5
    # The limit bites: the cut return's mean is not the unbounded one.
    start = int(pi[0])
    assert pooled.q[0] < unbounded.q[0, start] - 0.05


# --- agreement with a learned variance ----------------------------------------------------------


class TablePolicy(PolicyBase):
    """A stand-in policy that answers from tables: Q (its greedy actions) and the variance."""

    kind = "table"

    def __init__(
        self,
        spec: EnvSpec,
        greedy: NDArray[np.int64],
        variance: NDArray[np.float64],
        settings: dict[str, Any],
        algo: str = "hula",
    ) -> None:
        super().__init__(algo=algo, settings=settings, stats={})
        self.env_spec = spec
        self.q = np.zeros(variance.shape)
        self.q[np.arange(len(greedy)), greedy] = 1.0
        self.var = variance

    @property
    def n_actions(self) -> int:
        return int(self.q.shape[1])

    def observation_spec(self) -> dict[str, Any]:
        return {}

    def observations(
        self, obs: Any, *, batch: bool | None = None
    ) -> tuple[NDArray[np.float64], bool]:
        arr = np.asarray(obs, dtype=np.float64)
        return arr.reshape(-1), arr.ndim == 0

    def _q_and_var(self, batch: NDArray[Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        s = batch.astype(np.int64)
        return self.q[s], self.var[s]

    def tensors(self) -> dict[str, NDArray[Any]]:
        return {}


def test_the_exact_variance_agrees_perfectly() -> None:
    table = transition_table(CLIFF)
    pi = optimal(table, GAMMA)
    exact = return_moments(table, pi, GAMMA).variance
    policy = TablePolicy(CLIFF, pi, exact, {"gamma": GAMMA})
    out = toytext_agreement(policy)
    assert out["horizon"] == "infinite" and out["alternative"] is None  # no episode limit
    assert out["reachable_states"] == len(reachable_states(table, pi)) > 10
    assert out["spearman"] == pytest.approx(1.0) and out["pearson"] == pytest.approx(1.0)
    assert out["mean_abs_error"] < 1e-9 and out["undefined"] is None
    assert out["top5"]["overlap_tie_aware"] == 1.0
    assert out["values"]["exact_variance"] == pytest.approx(out["values"]["learned_variance"])
    json.dumps(out)  # plain JSON data


def test_the_horizon_follows_the_learner() -> None:
    spec = EnvSpec(id="FrozenLake-v1", max_episode_steps=20)
    table = transition_table(spec)
    pi = optimal(table, 0.95)
    cut = truncated_moments(table, pi, 0.95, 20).variance
    var = np.repeat(np.nan_to_num(cut)[:, None], table.n_actions, axis=1)
    settings: dict[str, Any] = {"gamma": 0.95, "bootstrap_truncated": False}
    out = toytext_agreement(TablePolicy(spec, pi, var, settings))
    assert out["horizon"] == "truncated" and out["spearman"] == pytest.approx(1.0)
    assert out["alternative"]["horizon"] == "infinite"
    assert out["alternative"]["spearman"] < 0.99  # the unbounded variance ranks otherwise
    settings["bootstrap_truncated"] = True
    again = toytext_agreement(TablePolicy(spec, pi, var, settings))
    assert again["horizon"] == "infinite"
    assert again["spearman"] == pytest.approx(out["alternative"]["spearman"])
    forced = toytext_agreement(TablePolicy(spec, pi, var, settings), horizon="truncated")
    assert forced["spearman"] == pytest.approx(1.0)


def test_undefined_correlations_say_why() -> None:
    table = transition_table(CLIFF)
    pi = optimal(table, GAMMA)
    flat = np.full((table.n_states, table.n_actions), 0.5)
    out = toytext_agreement(TablePolicy(CLIFF, pi, flat, {"gamma": GAMMA}))
    assert out["spearman"] is None and out["pearson"] is None
    assert out["undefined"] == "the learned variance is constant over the reachable states"
    one = compare_variance(np.array([1.0]), np.array([2.0]))
    assert one["spearman"] is None and "needs 2" in one["undefined"]
    assert one["mean_abs_error"] == 1.0


def test_agreement_refusals() -> None:
    table = transition_table(TWO)
    var = np.zeros((2, 2))
    pi = np.zeros(2, dtype=np.int64)
    with pytest.raises(ValueError, match="penalty"):
        toytext_agreement(TablePolicy(TWO, pi, var, {"gamma": 0.9}, algo="penalty"))
    with pytest.raises(ValueError, match="the policy has 3 actions"):
        toytext_agreement(TablePolicy(TWO, pi, np.zeros((2, 3)), {"gamma": 0.9}))
    with pytest.raises(ValueError, match="gamma"):
        toytext_agreement(TablePolicy(TWO, pi, var, {}))
    with pytest.raises(ValueError, match="horizon 'truncated' needs an episode limit"):
        toytext_agreement(TablePolicy(TWO, pi, var, {"gamma": 0.9}), horizon="truncated")
    chain = EnvSpec(entry_point="tests.evaluate.toy_env:ChainEnv")
    with pytest.raises(ValueError, match="ChainEnv has no transition table"):
        toytext_agreement(TablePolicy(chain, pi, var, {"gamma": 0.9}))
    assert table.n_states == 2


# --- hula evaluate -------------------------------------------------------------------------------


def test_evaluate_prints_the_exact_agreement(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    space = ObservationSpace.from_gym(spaces.Discrete(16)).to_json()
    policy = env_policy(space, actions=["left", "down", "right", "up"], spec=LAKE, seed=3)
    out = policy.save(tmp_path / "lake")
    argv = ["evaluate", str(out), "--episodes", "4", "--expert", "tests.evaluate.toy_env:first"]
    assert main([*argv, "--out", str(tmp_path / "r.json")]) == 0
    text = capsys.readouterr().out
    assert "exact variance (toy-text P table): spearman " in text
    assert "as the variance of the unbounded return (gamma 0.9): pearson" in text
    result = json.loads((tmp_path / "r.json").read_text())
    exact = result["exact"]
    assert exact["env"] == "FrozenLake-v1" and exact["horizon"] == "infinite"
    assert exact["reachable_states"] == len(exact["values"]["state"]) > 1
    assert exact["alternative"]["horizon"] == "truncated"  # FrozenLake's limit of 100


def test_evaluate_without_a_table_says_nothing_exact(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    space = ObservationSpace.from_gym(spaces.Discrete(6)).to_json()
    spec = EnvSpec(entry_point="tests.evaluate.toy_env:ChainEnv")
    out = env_policy(space, actions=["a", "b"], spec=spec, seed=2).save(tmp_path / "chain")
    argv = ["evaluate", str(out), "--episodes", "4", "--expert", "tests.evaluate.toy_env:first"]
    assert main([*argv, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["exact"] is None
