"""The replay of DQN HULA on an environment: transitions kept as they came, n-step targets of Q
and of the second moment M built when a minibatch is drawn (with the current target networks).

For a transition at ``s_t`` the n-step return is ``G = R + d G'``, with
``R = sum_{k<L} gamma^k r_{t+k}`` over the ``L <= n`` steps before the episode ends or ``n``
is reached, ``d = gamma^L`` (0 after a terminal step; also 0 after a truncation when truncations
are not bootstrapped) and ``G'`` the return from the bootstrap state ``s'``. Its moments are then

    E[G]   = R + d Q'(s', a*)
    E[G^2] = R^2 + 2 d R Q'(s', a*) + d^2 M'(s', a*)

(``n = 1`` is the paper's corrected one-step M update). Both read the same ``a*``, the greedy
action of the online network (double Q) or of the target one, so that ``M - Q^2`` is the
variance of one policy's return.

The variance itself follows from the law of total variance, conditioning on the ``L`` steps
(their rewards and ``s'``) while the policy acts on (Sherstan et al., 2018, "Comparing direct
and indirect temporal-difference methods for estimating the variance of the return"):

    Var[G] = E[(R + d Q(s', a*) - Q(s_t, a_t))^2] + E[d^2 Var(s', a*)]

so a head can learn ``V(s, a)`` with the target ``(R + d Q'(s', a*) - Q(s_t, a_t))^2 +
d^2 V'(s', a*)``: no difference of two large numbers, which ``M - Q^2`` is wherever the
return's mean is large against its spread.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray


def nstep_targets(
    reward_sum: NDArray[np.float32],
    discount: NDArray[np.float32],
    q_next: NDArray[np.float32],
    m_next: NDArray[np.float32],
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Q and M targets of n-step transitions from their bootstrap values (see the module)."""
    q_t = reward_sum + discount * q_next
    m_t = reward_sum * reward_sum + 2.0 * discount * reward_sum * q_next
    m_t += discount * discount * m_next
    return q_t, m_t


def nstep_variance_targets(
    reward_sum: NDArray[np.float32],
    discount: NDArray[np.float32],
    q_next: NDArray[np.float32],
    var_next: NDArray[np.float32],
    q_now: NDArray[np.float32],
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Q and variance targets of n-step transitions (see the module): ``q_now`` is the current
    estimate of Q at the transitions' own state and action, the mean the spread is about."""
    q_t = reward_sum + discount * q_next
    var_t = (q_t - q_now) ** 2 + discount * discount * var_next
    return q_t, var_t


def info_values(
    infos: dict[str, Any], ended: NDArray[np.bool_], key: str, default: Any
) -> NDArray[np.float64]:
    """Each copy's ``info[key]`` of a vector step (an ended copy's from its ``final_info``,
    same-step autoreset), ``default`` (a number or one per copy) where a copy has none."""
    out = np.array(np.broadcast_to(np.asarray(default, dtype=np.float64), ended.shape))
    for where, source in ((~ended, infos), (ended, infos.get("final_info") or {})):
        if key in source:
            given = np.asarray(source.get(f"_{key}", np.ones(len(ended), bool)), bool)
            pick = where & given
            out[pick] = np.asarray(source[key], dtype=np.float64)[pick]
    return out


def env_steps_of(infos: dict[str, Any], ended: NDArray[np.bool_]) -> NDArray[np.float32]:
    """Env steps each copy's vector step took: ``info["env_steps"]`` where a wrapper gives it
    (:class:`~hula_service.learn.continuous_call.ContinuousExpertCall`), else 1."""
    return info_values(infos, ended, "env_steps", 1.0).astype(np.float32)


class TransitionBuffer:
    """A ring of vector steps: row ``t`` holds step ``t`` of every copy of the vector env.

    Each row keeps, per copy, the observation, the action, the reward, the next observation
    (the ended episode's last one where it ended) and whether the episode terminated or ended
    (terminated or truncated) there. A copy's steps follow one another down the rows, so the
    ``n`` steps after a transition are the rows below it. Actions are indices, or vectors of
    ``action_size`` numbers where that is given (continuous actions).
    """

    def __init__(
        self, capacity: int, num_envs: int, obs_size: int, *, action_size: int | None = None
    ) -> None:
        if capacity < 1 or num_envs < 1 or obs_size < 1:
            raise ValueError("capacity, num_envs and obs_size must be positive")
        rows = max(1, math.ceil(capacity / num_envs))
        self.obs = np.zeros((rows, num_envs, obs_size), dtype=np.float32)
        self.next_obs = np.zeros((rows, num_envs, obs_size), dtype=np.float32)
        self.action: NDArray[Any] = (
            np.zeros((rows, num_envs), dtype=np.int64)
            if action_size is None
            else np.zeros((rows, num_envs, action_size), dtype=np.float32)
        )
        self.reward = np.zeros((rows, num_envs), dtype=np.float32)
        self.terminated = np.zeros((rows, num_envs), dtype=np.bool_)
        self.ended = np.zeros((rows, num_envs), dtype=np.bool_)
        self.duration = np.ones((rows, num_envs), dtype=np.float32)
        """Env steps each transition took (above 1 for a penalty agent's calls)."""
        self.rows, self.num_envs = rows, num_envs
        self.pos = 0  # the next row to write
        self.filled = 0  # rows written, at most ``rows``

    @property
    def size(self) -> int:
        """Transitions held."""
        return self.filled * self.num_envs

    def add(
        self,
        obs: NDArray[np.float32],
        action: NDArray[Any],
        reward: NDArray[np.float32],
        next_obs: NDArray[np.float32],
        terminated: NDArray[np.bool_],
        ended: NDArray[np.bool_],
    ) -> None:
        """One vector step: arrays with the copies along their first axis."""
        p = self.pos
        self.obs[p], self.action[p], self.reward[p] = obs, action, reward
        self.next_obs[p], self.terminated[p], self.ended[p] = next_obs, terminated, ended
        self.pos = (p + 1) % self.rows
        self.filled = min(self.rows, self.filled + 1)

    def step_into(
        self, env: Any, flat: NDArray[np.float32], actions: Any, stored: NDArray[Any]
    ) -> tuple[Any, Any, NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        """Steps the vector ``env`` (same-step autoreset) with ``actions`` from the flattened
        observations ``flat``, adds the transitions (``stored``: the actions as the learner
        reads them; the ended copies' own last observations as next ones) and returns what
        ``env.step`` did."""
        nxt, reward, terminated, truncated, infos = env.step(actions)
        ended = terminated | truncated
        final = nxt
        if "final_obs" in infos and ended.any():  # the ended copies' last observations
            final = nxt.copy()
            final[ended] = np.stack(infos["final_obs"][ended])
        self.duration[self.pos] = env_steps_of(infos, ended)
        self.add(
            flat,
            stored,
            np.asarray(reward, dtype=np.float32),
            final.reshape(len(flat), -1).astype(np.float32),
            terminated,
            ended,
        )
        return nxt, reward, terminated, truncated, infos

    def sample_one_step(self, batch: int, rng: np.random.Generator) -> tuple[NDArray[Any], ...]:
        """``batch`` one-step transitions drawn uniformly: observations, actions, rewards, next
        observations, whether the episode terminated there (a truncation bootstraps) and the
        env steps each took (the next state's discount is ``gamma`` to that power)."""
        t = rng.integers(0, self.filled, size=batch)
        e = rng.integers(0, self.num_envs, size=batch)
        return (
            self.obs[t, e],
            self.action[t, e],
            self.reward[t, e],
            self.next_obs[t, e],
            self.terminated[t, e],
            self.duration[t, e],
        )

    def returns_to_go(self, gamma: float, rows: int | None = None) -> NDArray[np.float64]:
        """Discounted returns from each of the newest ``rows`` rows' transitions (all held by
        default) to its episode's end or the newest row."""
        rows = self.filled if rows is None else min(rows, self.filled)
        g = np.zeros((rows, self.num_envs))
        after = np.zeros(self.num_envs)
        for j in range(rows - 1, -1, -1):
            t = (self.pos - rows + j) % self.rows
            after = self.reward[t] + gamma * after * ~self.ended[t]
            g[j] = after
        return g

    def sample(
        self,
        batch: int,
        n: int,
        gamma: float,
        rng: np.random.Generator,
        *,
        bootstrap_truncated: bool,
        greedy: Callable[[NDArray[np.float32]], NDArray[Any]] | None = None,
    ) -> tuple[
        NDArray[np.float32], NDArray[np.int64], NDArray[np.float32], NDArray[np.float32], Any
    ]:
        """``batch`` n-step transitions drawn uniformly: observations, actions, the discounted
        reward sums ``R``, the bootstrap discounts ``d`` and the bootstrap observations.

        ``greedy`` (observations to the current greedy actions) cuts a transition's steps at the
        first later action that is not greedy, bootstrapping in the state where it was taken
        (Watkins's cut): the targets are then the greedy policy's moments, not those of the
        exploring one that gathered the data."""
        if self.filled == 0:
            raise ValueError("the buffer is empty")
        t = rng.integers(0, self.filled, size=batch)
        e = rng.integers(0, self.num_envs, size=batch)
        # Rows after t that are newer than t (the ring's newest is pos - 1).
        ahead = (self.pos - t) % self.rows
        ahead[ahead == 0] = self.rows
        ks = np.arange(n)
        idx = (t[:, None] + ks) % self.rows
        ended = self.ended[idx, e[:, None]]
        # Step k counts while no earlier step ended the episode, row t + k is held and (with
        # ``greedy``) no later step so far took an action other than the greedy one.
        stop = np.concatenate([np.zeros((batch, 1), bool), ended[:, :-1]], axis=1)
        if greedy is not None and n > 1:
            later = idx[:, 1:]
            obs = self.obs[later, e[:, None]]
            picked = np.asarray(greedy(obs.reshape(-1, obs.shape[-1]))).reshape(later.shape)
            stop[:, 1:] |= self.action[later, e[:, None]] != picked
        alive = (np.cumsum(stop, axis=1) == 0) & (ks[None, :] < ahead[:, None])
        powers = (gamma**ks).astype(np.float32)
        reward_sum = (self.reward[idx, e[:, None]] * powers * alive).sum(axis=1)
        steps = alive.sum(axis=1)  # L >= 1
        last = idx[np.arange(batch), steps - 1]
        cut = self.terminated[last, e] | (self.ended[last, e] & (not bootstrap_truncated))
        discount = np.where(cut, 0.0, gamma**steps).astype(np.float32)
        return (
            self.obs[t, e],
            self.action[t, e],
            reward_sum.astype(np.float32),
            discount,
            self.next_obs[last, e],
        )
