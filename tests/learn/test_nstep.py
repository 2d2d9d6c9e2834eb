"""The n-step targets of Q, M and the variance against exact answers, the transition buffer's
n-step sums, and the observation scaling folded into the saved weights."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hula_service.learn.network import Network, fold_input_scaling
from hula_service.learn.nstep import TransitionBuffer, nstep_targets, nstep_variance_targets


def _random_chain(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 5-state Markov reward process: P[s, s'], reward outcomes R[s, s'] (a reward that
    depends on where the step lands, so rewards and next states are correlated) and the chance
    ``end[s, s']`` that the step is terminal."""
    rng = np.random.default_rng(seed)
    p = rng.random((5, 5)) ** 3
    p /= p.sum(axis=1, keepdims=True)
    return p, rng.normal(0, 2, (5, 5)), rng.random((5, 5)) * 0.3


def _exact(p: np.ndarray, r: np.ndarray, end: np.ndarray, g: float) -> tuple[np.ndarray, ...]:
    """Exact first and second moments of the discounted return: two linear solves."""
    go = p * (1 - end)  # the chance of stepping to s' and going on from there
    q = np.linalg.solve(np.eye(5) - g * go, (p * r).sum(axis=1))
    m = np.linalg.solve(np.eye(5) - g * g * go, (p * r * r).sum(axis=1) + 2 * g * (go * r) @ q)
    return q, m


@pytest.mark.parametrize("n", [1, 2, 3])
def test_the_expected_nstep_targets_are_the_exact_moments(n: int) -> None:
    """With the exact moments at the bootstrap state, the n-step targets' expectation over all
    paths of up to n steps (ending early at a terminal step) is the exact moment: the exact
    answer is their fixed point, for Q and for M."""
    g = 0.9
    p, r, end = _random_chain(n)
    q, m = _exact(p, r, end, g)
    for s in range(5):
        eq, em = _expected_targets(s, n, g, p, r, end, q, m)
        assert eq == pytest.approx(q[s], rel=1e-4, abs=1e-4)
        assert em == pytest.approx(m[s], rel=1e-4, abs=1e-4)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_the_expected_nstep_variance_targets_are_the_exact_variance(n: int) -> None:
    """The law of total variance's targets, with the exact Q and variance at the bootstrap state
    and the exact Q at the transition's own: their expectation is the exact variance."""
    g = 0.9
    p, r, end = _random_chain(10 + n)
    q, m = _exact(p, r, end, g)
    var = m - q * q
    assert (var > 0.1).all()  # a chain whose returns do spread
    for s in range(5):

        def target(total: float, d: float, nxt: int, s: int = s) -> tuple[np.ndarray, ...]:
            return nstep_variance_targets(
                *(np.float32([x]) for x in (total, d, q[nxt], var[nxt], q[s]))
            )

        expected = _expectation(s, n, g, p, r, end, target)
        assert expected == pytest.approx(var[s], rel=1e-4, abs=1e-4)


def _expectation(
    s: int, n: int, g: float, p: np.ndarray, r: np.ndarray, end: np.ndarray, target
) -> float:
    """The expectation over the paths of up to ``n`` steps from ``s`` of the second target of
    ``target(reward_sum, discount, bootstrap_state)``."""

    def walk(here: int, k: int, prob: float, reward_sum: float) -> float:
        out = 0.0
        for nxt in range(5):
            w = prob * p[here, nxt]
            total = reward_sum + g**k * r[here, nxt]
            out += w * end[here, nxt] * float(target(total, 0.0, nxt)[1][0])
            go = w * (1 - end[here, nxt])
            if k == n - 1:
                out += go * float(target(total, g ** (k + 1), nxt)[1][0])
            else:
                out += walk(nxt, k + 1, go, total)
        return out

    return walk(s, 0, 1.0, 0.0)


def _expected_targets(
    s: int,
    n: int,
    g: float,
    p: np.ndarray,
    r: np.ndarray,
    end: np.ndarray,
    q: np.ndarray,
    m: np.ndarray,
) -> tuple[float, float]:
    """The expectation of the n-step targets from ``s``, by recursion over the steps."""

    def walk(here: int, k: int, prob: float, reward_sum: float) -> tuple[float, float]:
        eq = em = 0.0
        for nxt in range(5):
            w = prob * p[here, nxt]
            total = reward_sum + g**k * r[here, nxt]
            tq, tm = nstep_targets(*(np.float32([x]) for x in (total, 0.0, 0.0, 0.0)))
            eq += w * end[here, nxt] * float(tq[0])
            em += w * end[here, nxt] * float(tm[0])
            go = w * (1 - end[here, nxt])
            if k == n - 1:
                bq, bm = nstep_targets(
                    *(np.float32([x]) for x in (total, g ** (k + 1), q[nxt], m[nxt]))
                )
                eq += go * float(bq[0])
                em += go * float(bm[0])
            else:
                a, b = walk(nxt, k + 1, go, total)
                eq, em = eq + a, em + b
        return eq, em

    return walk(s, 0, 1.0, 0.0)


def _buffer_with_episodes() -> TransitionBuffer:
    """Two copies, 6 steps: copy 0 terminates at step 2, copy 1 is truncated at step 3."""
    buf = TransitionBuffer(capacity=12, num_envs=2, obs_size=1)
    for t in range(6):
        obs = np.float32([[t], [10 + t]])
        nxt = obs + 0.5
        term = np.array([t == 2, False])
        ended = np.array([t == 2, t == 3])
        buf.add(obs, np.array([0, 1]), np.float32([t + 1, -(t + 1)]), nxt, term, ended)
    return buf


def _reference(buf: TransitionBuffer, t: int, e: int, n: int, g: float, trunc: bool) -> tuple:
    total, k = 0.0, 0
    while True:
        total += g**k * float(buf.reward[t + k, e])
        last = t + k
        k += 1
        if buf.ended[last, e] or k == n or last + 1 >= buf.filled:
            break
    cut = bool(buf.terminated[last, e]) or (bool(buf.ended[last, e]) and not trunc)
    return total, 0.0 if cut else g**k, float(buf.next_obs[last, e, 0])


@pytest.mark.parametrize("trunc", [True, False])
def test_the_buffer_sums_n_steps_and_stops_at_an_episodes_end(trunc: bool) -> None:
    buf = _buffer_with_episodes()
    rng = np.random.default_rng(0)
    obs, _, r_sum, disc, boot = buf.sample(400, 3, 0.9, rng, bootstrap_truncated=trunc)
    seen = set()
    for i in range(400):
        value = float(obs[i, 0])
        e = 0 if value < 10 else 1
        t = int(value - 10 * e)
        seen.add((t, e))
        total, d, b = _reference(buf, t, e, 3, 0.9, trunc)
        assert r_sum[i] == pytest.approx(total) and disc[i] == pytest.approx(d)
        assert boot[i, 0] == pytest.approx(b)
    assert len(seen) == 12  # every transition drawn
    # copy 0 at step 1: rewards 2 then 3, terminal: no bootstrap
    assert _reference(buf, 1, 0, 3, 0.9, trunc)[:2] == (pytest.approx(2 + 0.9 * 3), 0.0)


def test_the_buffer_wraps_and_never_reads_past_the_newest_row() -> None:
    buf = TransitionBuffer(capacity=4, num_envs=1, obs_size=1)
    for t in range(6):  # rows now hold steps 4, 5, 2, 3 (pos 2)
        one = np.float32([[t]])
        buf.add(
            one, np.array([0]), np.float32([1.0]), one + 1, np.array([False]), np.array([False])
        )
    rng = np.random.default_rng(1)
    obs, _, r_sum, disc, boot = buf.sample(200, 3, 0.5, rng, bootstrap_truncated=True)
    for o, r, d, b in zip(obs[:, 0], r_sum, disc, boot[:, 0], strict=True):
        k = min(3, 6 - int(o))  # steps after o that are held
        assert r == pytest.approx(sum(0.5**j for j in range(k)))
        assert d == pytest.approx(0.5**k) and b == pytest.approx(o + k)
    with pytest.raises(ValueError, match="empty"):
        TransitionBuffer(4, 1, 1).sample(1, 1, 0.9, rng, bootstrap_truncated=True)


@pytest.mark.parametrize("shared", [True, False])
def test_the_scaling_folds_into_the_first_layers(shared: bool) -> None:
    net = Network(3, (8, 8), 2, shared_trunk=shared, generator=torch.Generator().manual_seed(0))
    center, width = np.float32([1.0, -2.0, 0.5]), np.float32([2.0, 0.25, 1.0])
    x = torch.randn(16, 3, generator=torch.Generator().manual_seed(1)) * 3
    with torch.no_grad():
        q0, m0 = net((x - torch.from_numpy(center)) / torch.from_numpy(width))
        fold_input_scaling(net, center, width)
        q1, m1 = net(x)
    torch.testing.assert_close(q1, q0, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(m1, m0, rtol=1e-5, atol=1e-5)


def test_a_later_action_other_than_the_greedy_one_cuts_the_steps() -> None:
    """Watkins's cut: a transition's steps stop at the first later action the greedy policy
    would not take, bootstrapping in the state where it was taken."""
    buf = TransitionBuffer(capacity=6, num_envs=1, obs_size=1)
    no = np.array([False])
    for t, action in enumerate([0, 0, 1, 0, 0, 0]):  # step 2 explored (the greedy action is 0)
        one = np.float32([[t]])
        buf.add(one, np.array([action]), np.float32([1.0]), one + 1, no, no)
    rng = np.random.default_rng(2)
    obs, _, r_sum, disc, boot = buf.sample(
        300, 3, 0.5, rng, bootstrap_truncated=True, greedy=lambda x: np.zeros(len(x), int)
    )
    for o, r, d, b in zip(obs[:, 0], r_sum, disc, boot[:, 0], strict=True):
        first = int(o)
        k = min(3, 6 - first) if first >= 2 else 2 - first  # from 0 and 1: cut at step 2
        assert r == pytest.approx(sum(0.5**j for j in range(k)))
        assert d == pytest.approx(0.5**k) and b == pytest.approx(first + k)


def test_returns_to_go_read_the_newest_rows_in_order() -> None:
    buf = TransitionBuffer(capacity=3, num_envs=1, obs_size=1)
    no, yes = np.array([False]), np.array([True])
    for t in range(5):  # rows hold steps 2, 3, 4; step 3 ends an episode
        one = np.float32([[t]])
        buf.add(one, np.array([0]), np.float32([t]), one, no, yes if t == 3 else no)
    g = buf.returns_to_go(0.5)[:, 0]
    assert g.tolist() == [2 + 0.5 * 3, 3.0, 4.0]
    assert buf.returns_to_go(0.5, rows=1)[:, 0].tolist() == [4.0]


def test_rescaled_outputs_are_the_same_values_in_other_units() -> None:
    from hula_service.learn.network import rescale_outputs

    net = Network(3, (8,), 2, shared_trunk=False, generator=torch.Generator().manual_seed(0))
    x = torch.randn(5, 3, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        q0, m0 = net(x)
        rescale_outputs(net, 4.0)
        q1, m1 = net(x)
    torch.testing.assert_close(q1, 4 * q0)
    torch.testing.assert_close(m1, 16 * m0)


def test_the_observation_scaling_keeps_zero_where_the_range_holds_it() -> None:
    """A one-hot stays as it is (centred at 0.5 the states would read almost alike), a range
    holding 0 is divided by its largest magnitude, one away from 0 is centred, a constant with
    finite bounds is scaled over them and one without is left alone."""
    from hula_service.learn.dqn_env import _scaling

    rows = np.array(
        [
            [1, 0, -2.0, 100.0, 3.0, 7.0],
            [0, 1, 1.0, 200.0, 3.0, 7.0],
            [0, 0, 0.5, 150.0, 3.0, 7.0],
        ],
        dtype=np.float32,
    )
    buffer = TransitionBuffer(3, 1, 6)
    for row in rows:
        buffer.add(
            row[None],
            np.zeros(1, np.int64),
            np.zeros(1, np.float32),
            row[None],
            np.zeros(1, bool),
            np.zeros(1, bool),
        )
    low = np.array([0, 0, -np.inf, -np.inf, 0.0, -np.inf])
    high = np.array([1, 1, np.inf, np.inf, 4.0, np.inf])
    center, width = _scaling(buffer, low, high)
    np.testing.assert_allclose(center, [0, 0, 0, 150, 0, 0])
    np.testing.assert_allclose(width, [1, 1, 2, 50, 4, 1])
    scaled = (rows - center) / width
    assert np.abs(scaled[:, :5]).max() <= 1.0 and (scaled[:, 5] == 7.0).all()
    np.testing.assert_array_equal(scaled[:, :2], rows[:, :2])
