"""Exact return moments of environment policies on Gymnasium's toy-text environments.

FrozenLake, CliffWalking and Taxi publish their dynamics as ``env.unwrapped.P[s][a] = [(prob,
next_state, reward, terminated), ...]``. With the spec's action subset and slip folded in, that
table gives the exact first and second moments of a policy's discounted return, and so the
ground truth that a learned variance (``M - Q^2`` at the greedy action) can be ranked against:

- :func:`transition_table`: the agent's table (:class:`TransitionTable`), outcomes as arrays.
- :func:`return_moments`: Q and M over (state, action) of a deterministic policy over an
  unbounded episode, by two sparse linear solves.
- :func:`truncated_moments`: the moments of the return-to-go cut at the episode limit, pooled
  over a greedy episode's visits of each state (what targets that do not bootstrap at the limit
  average to).
- :func:`reachable_states`: the states a policy decides in, from the initial distribution.
- :func:`toytext_agreement`: Spearman, Pearson and the mean absolute error of a policy's learned
  variance against the exact one over its reachable states.

The episode limit (``TimeLimit``) is a truncation, not a terminal: a learner that bootstraps
there (``settings["bootstrap_truncated"]``) learns the unbounded discounted moments; one that
does not learns the truncated ones, pooled over the times it reaches a state.

Only ``PassiveEnvChecker``, ``OrderEnforcing``, ``TimeLimit``, ``ActionSubset`` and
``SlipWrapper`` may wrap the table's env: any other wrapper could change what ``P`` describes.
``P`` must describe every step (Taxi's ``fickle_passenger`` changes the destination outside
it and is refused); nothing can check that of another environment.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray
from scipy import stats

from hula_envs.envspec import EnvSpec
from hula_service.evaluate.agreement import top_n_agreement
from hula_service.policies.policy import Algo, Decisions

Horizon = Literal["auto", "infinite", "truncated"]
HORIZONS = ("auto", "infinite", "truncated")
MAX_OUTCOMES = 1 << 24
"""Most (state, action, outcome) rows of an agent's table."""
MAX_TRUNCATED_CELLS = 1 << 26
"""Most numbers of :func:`truncated_moments`' per-step values (episode limit x states)."""
PROB_TOLERANCE = 1e-6
"""How far an entry of ``P`` may sum from 1 (FrozenLake's thirds sum to 1 up to rounding)."""
TRANSPARENT = ("PassiveEnvChecker", "OrderEnforcing")


@dataclass(frozen=True)
class TransitionTable:
    """The agent's dynamics: one row per outcome of each (state, agent action).

    Slip and the action subset are folded in: the outcomes of agent action ``a`` are those of
    every base action it may turn into, their probabilities multiplied.
    """

    name: str
    n_states: int
    n_actions: int
    """The agent's actions (after the action subset)."""
    pair: NDArray[np.int64]
    """``state * n_actions + action`` of each outcome."""
    prob: NDArray[np.float64]
    next_state: NDArray[np.int64]
    reward: NDArray[np.float64]
    terminated: NDArray[np.bool_]
    initial: NDArray[np.float64] | None
    """The reset distribution (``initial_state_distrib``), if the env has one."""
    max_episode_steps: int | None
    """The ``TimeLimit`` (a truncation), if any."""

    def expectation(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(states, actions)``: the expectation of a value per outcome."""
        sums = np.bincount(self.pair, weights=self.prob * values, minlength=self._pairs)
        return sums.astype(np.float64).reshape(self.n_states, self.n_actions)

    def mean_reward(self) -> NDArray[np.float64]:
        """``(states, actions)``: the expected reward of one step."""
        return self.expectation(self.reward)

    def mean_square_reward(self) -> NDArray[np.float64]:
        """``(states, actions)``: the expected squared reward of one step."""
        return self.expectation(self.reward**2)

    def next_matrix(self, *, reward_weighted: bool = False) -> sp.csr_matrix:
        """``(states * actions, states)``: the probability of going on (not terminated) to each
        next state; with ``reward_weighted``, times the reward of the step."""
        weights = self.prob * ~self.terminated
        if reward_weighted:
            weights = weights * self.reward
        return sp.csr_matrix(
            (weights, (self.pair, self.next_state)), shape=(self._pairs, self.n_states)
        )

    @property
    def _pairs(self) -> int:
        return self.n_states * self.n_actions


@dataclass(frozen=True)
class ActionMoments:
    """``(states, actions)``: Q and M of a policy over an unbounded episode (zero after a
    terminal step): the first action given, the policy's after it."""

    q: NDArray[np.float64]
    second: NDArray[np.float64]

    @property
    def variance(self) -> NDArray[np.float64]:
        """``M - Q^2``, clipped at 0 (the solves round)."""
        return np.maximum(self.second - self.q**2, 0.0)


@dataclass(frozen=True)
class PooledMoments:
    """``(states,)``: moments of the return-to-go at the policy's action, cut at the episode
    limit, pooled over the visits of each state (``nan`` where never visited)."""

    q: NDArray[np.float64]
    second: NDArray[np.float64]
    visits: NDArray[np.float64]
    """Expected visits per episode."""

    @property
    def variance(self) -> NDArray[np.float64]:
        """The variance over visits, ``M - Q^2`` pooled, clipped at 0."""
        return np.maximum(self.second - self.q**2, 0.0)


# --- the table ---------------------------------------------------------------------------------


def has_transition_table(env: Any) -> bool:
    """Whether a built env's unwrapped env publishes a ``P`` table."""
    return isinstance(getattr(getattr(env, "unwrapped", None), "P", None), Mapping)


def transition_table(env: EnvSpec | Any) -> TransitionTable:
    """The agent's table of an env (built, or an :class:`EnvSpec`, built here and closed).

    ``ValueError`` naming the env when it has no ``P`` table, when its observations or actions
    are not ``Discrete`` from 0, when a wrapper other than those of the module's docstring
    wraps it, or when ``P`` is malformed. Building a spec imports the modules it names.
    """
    if isinstance(env, EnvSpec):
        built = env.make_env()
        try:
            return _table(built, env.name)
        finally:
            built.close()
    spec = getattr(env, "spec", None)
    return _table(env, str(getattr(spec, "id", None) or type(_unwrapped(env)).__name__))


def _unwrapped(env: Any) -> Any:
    return getattr(env, "unwrapped", env)


def _discrete(space: Any, what: str, name: str) -> int:
    if type(space).__name__ != "Discrete" or int(getattr(space, "start", 0)) != 0:
        raise ValueError(f"{name}: exact moments need Discrete {what} from 0, got {space}")
    return int(space.n)


def _table(env: Any, name: str) -> TransitionTable:
    base = _unwrapped(env)
    table = getattr(base, "P", None)
    if not isinstance(table, Mapping):
        raise ValueError(
            f"{name} has no transition table (env.unwrapped.P): exact moments need a toy-text "
            "env such as FrozenLake, CliffWalking or Taxi"
        )
    if getattr(base, "fickle_passenger", False):
        raise ValueError(f"{name}: a fickle passenger changes the destination outside P")
    n_states = _discrete(env.observation_space, "observations", name)
    if len(table) != n_states:
        raise ValueError(f"{name}: P has {len(table)} states, the observations {n_states}")
    n_base = _discrete(base.action_space, "actions", name)
    to_base, limit = _agent_actions(env, n_base, name)
    s, b, prob, nxt, reward, term = _base_outcomes(table, n_states, n_base, name)
    n_actions = to_base.shape[0]
    parts: list[tuple[NDArray[Any], ...]] = []
    for a, k in zip(*np.nonzero(to_base), strict=True):
        rows = np.flatnonzero(b == k)
        pair = s[rows] * n_actions + a
        parts.append((pair, prob[rows] * to_base[a, k], nxt[rows], reward[rows], term[rows]))
    pair_, prob_, next_, reward_, term_ = (np.concatenate(c) for c in zip(*parts, strict=True))
    order = np.argsort(pair_, kind="stable")
    return TransitionTable(
        name=name,
        n_states=n_states,
        n_actions=n_actions,
        pair=pair_[order].astype(np.int64),
        prob=prob_[order].astype(np.float64),
        next_state=next_[order].astype(np.int64),
        reward=reward_[order].astype(np.float64),
        terminated=term_[order].astype(np.bool_),
        initial=_initial(base, n_states, name),
        max_episode_steps=limit,
    )


def _agent_actions(env: Any, n_base: int, name: str) -> tuple[NDArray[np.float64], int | None]:
    """``(agent actions, base actions)``: the probability that each agent action reaches the
    base env as each of its actions (slip and subset folded in), and the episode limit."""
    import gymnasium
    from gymnasium.wrappers import TimeLimit

    from hula_envs.wrappers import ActionSubset, SlipWrapper

    layer = env
    to_layer = np.eye(_discrete(env.action_space, "actions", name))
    limit: int | None = None
    while isinstance(layer, gymnasium.Wrapper):
        if isinstance(layer, SlipWrapper):
            # Agent index i stays i with probability 1 - p, else becomes one of slip_actions.
            n = to_layer.shape[1]
            slip = (1.0 - layer.p) * np.eye(n)
            slip[:, list(layer.slip_actions)] += layer.p / len(layer.slip_actions)
            to_layer = to_layer @ slip
        elif isinstance(layer, ActionSubset):
            inner = np.zeros(
                (to_layer.shape[1], _discrete(layer.env.action_space, "actions", name))
            )
            inner[np.arange(len(layer.base_actions)), list(layer.base_actions)] = 1.0
            to_layer = to_layer @ inner
        elif isinstance(layer, TimeLimit):
            steps = int(layer._max_episode_steps)
            limit = steps if limit is None else min(limit, steps)
        elif type(layer).__name__ not in TRANSPARENT:
            raise ValueError(
                f"{name}: the wrapper {type(layer).__name__} may change what P describes; exact "
                "moments take only the spec's action subset, slip and episode limit"
            )
        layer = layer.env
    if to_layer.shape[1] != n_base:
        raise ValueError(f"{name}: the wrappers' actions do not reach the env's {n_base}")
    return to_layer, limit


def _base_outcomes(
    table: Mapping[Any, Any], n_states: int, n_base: int, name: str
) -> tuple[NDArray[Any], ...]:
    """The rows of ``P``: state, base action, probability, next state, reward, terminated."""
    rows: list[tuple[int, int, float, int, float, bool]] = []
    for s in range(n_states):
        entry = table.get(s)
        if not isinstance(entry, Mapping) or len(entry) != n_base:
            raise ValueError(f"{name}: P[{s}] must map each of the {n_base} actions to outcomes")
        for b in range(n_base):
            outcomes = entry.get(b)
            if isinstance(outcomes, str | bytes) or not isinstance(outcomes, Sequence):
                raise ValueError(f"{name}: P[{s}][{b}] must be a list of outcomes")
            total = 0.0
            for o in outcomes:
                if not isinstance(o, Sequence) or len(o) != 4:
                    raise ValueError(
                        f"{name}: P[{s}][{b}] must hold (prob, next_state, reward, terminated)"
                    )
                p, nxt, r = float(o[0]), int(o[1]), float(o[2])
                if not (0.0 <= p <= 1.0 and 0 <= nxt < n_states and math.isfinite(r)):
                    raise ValueError(f"{name}: P[{s}][{b}] holds an invalid outcome {tuple(o)}")
                total += p
                rows.append((s, b, p, nxt, r, bool(o[3])))
            if abs(total - 1.0) > PROB_TOLERANCE:
                raise ValueError(f"{name}: the probabilities of P[{s}][{b}] sum to {total}, not 1")
            if len(rows) > MAX_OUTCOMES:
                raise ValueError(f"{name}: P holds more than {MAX_OUTCOMES} outcomes")
    cols = list(zip(*rows, strict=True))
    return (
        np.array(cols[0], dtype=np.int64),
        np.array(cols[1], dtype=np.int64),
        np.array(cols[2], dtype=np.float64),
        np.array(cols[3], dtype=np.int64),
        np.array(cols[4], dtype=np.float64),
        np.array(cols[5], dtype=np.bool_),
    )


def _initial(base: Any, n_states: int, name: str) -> NDArray[np.float64] | None:
    raw = getattr(base, "initial_state_distrib", None)
    if raw is None:
        return None
    dist = np.asarray(raw, dtype=np.float64).reshape(-1)
    if dist.shape != (n_states,) or (dist < 0).any() or abs(dist.sum() - 1.0) > PROB_TOLERANCE:
        raise ValueError(f"{name}: initial_state_distrib is not a distribution over its states")
    return dist


# --- moments -----------------------------------------------------------------------------------


def _policy(table: TransitionTable, actions: Any) -> NDArray[np.int64]:
    a = np.asarray(actions)
    if a.shape != (table.n_states,) or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(
            f"the policy must give one integer action per state ({table.n_states}), "
            f"got shape {list(a.shape)} of {a.dtype}"
        )
    if ((a < 0) | (a >= table.n_actions)).any():
        raise ValueError(f"the policy's actions must be in 0..{table.n_actions - 1}")
    return a.astype(np.int64)


def _gamma(gamma: Any, *, below_one: bool) -> float:
    top = "1)" if below_one else "1]"
    if isinstance(gamma, bool) or not isinstance(gamma, int | float) or not math.isfinite(gamma):
        raise ValueError(f"gamma must be a number in [0, {top}, got {gamma!r}")
    g = float(gamma)
    if not (0.0 <= g < 1.0 if below_one else 0.0 <= g <= 1.0):
        raise ValueError(f"gamma must be in [0, {top}, got {gamma!r}")
    return g


def _solve(matrix: sp.csr_matrix, rhs: NDArray[np.float64]) -> NDArray[np.float64]:
    out = spla.spsolve(matrix.tocsc(), rhs)
    return np.atleast_1d(np.asarray(out, dtype=np.float64))


def return_moments(table: TransitionTable, actions: Any, gamma: float) -> ActionMoments:
    """Q and M over (state, action) of the deterministic policy ``actions[s]`` over an unbounded
    episode: ``V = r + gamma P V`` and ``W = r^2 + 2 gamma E[r V(s')] + gamma^2 P W`` along the
    policy, then ``Q(s,a) = E[r + gamma V(s')]``, ``M(s,a) = E[r^2 + 2 gamma r V(s') +
    gamma^2 W(s')]``, nothing after a terminal step.

    The episode limit is ignored: the moments are those a learner that bootstraps at
    truncation learns. ``gamma`` in ``[0, 1)``.
    """
    pi, g = _policy(table, actions), _gamma(gamma, below_one=True)
    rows = np.arange(table.n_states) * table.n_actions + pi
    step, cross = table.next_matrix(), table.next_matrix(reward_weighted=True)
    r1, r2 = table.mean_reward().reshape(-1), table.mean_square_reward().reshape(-1)
    eye = sp.identity(table.n_states, format="csr")
    step_pi = step[rows]
    v = _solve(eye - g * step_pi, r1[rows])
    cross_v = cross @ v
    w = _solve(eye - g * g * step_pi, r2[rows] + 2.0 * g * cross_v[rows])
    q = r1 + g * (step @ v)
    m = r2 + 2.0 * g * cross_v + g * g * (step @ w)
    shape = (table.n_states, table.n_actions)
    return ActionMoments(q=q.reshape(shape), second=m.reshape(shape))


def truncated_moments(
    table: TransitionTable,
    actions: Any,
    gamma: float,
    max_steps: int,
    initial: NDArray[np.float64] | None = None,
) -> PooledMoments:
    """The moments of the return-to-go over the ``max_steps - t`` steps left at step ``t``,
    pooled over the visits of each state by episodes of the policy from ``initial`` (the
    table's by default): the truth of targets that stop at the episode limit.

    With ``Q_k``/``M_k`` the moments with ``k`` steps left and ``d_t`` the chance of being in a
    state at step ``t``: ``Q = sum_t d_t Q_(H-t) / sum_t d_t``, and ``M`` alike; the variance
    ``M - Q^2`` includes the spread between the times of the visits. ``gamma`` in ``[0, 1]``.
    """
    pi, g = _policy(table, actions), _gamma(gamma, below_one=False)
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
    if max_steps * table.n_states > MAX_TRUNCATED_CELLS:
        raise ValueError(
            f"{max_steps} steps x {table.n_states} states is more than the "
            f"{MAX_TRUNCATED_CELLS} values supported"
        )
    d = _initial_of(table, initial)
    rows = np.arange(table.n_states) * table.n_actions + pi
    step = table.next_matrix()[rows]
    cross = table.next_matrix(reward_weighted=True)[rows]
    r1, r2 = table.mean_reward().reshape(-1)[rows], table.mean_square_reward().reshape(-1)[rows]
    v = np.zeros((max_steps + 1, table.n_states))
    w = np.zeros((max_steps + 1, table.n_states))
    for k in range(1, max_steps + 1):  # k steps left
        v[k] = r1 + g * (step @ v[k - 1])
        w[k] = r2 + 2.0 * g * (cross @ v[k - 1]) + g * g * (step @ w[k - 1])
    visits, q_sum, m_sum = np.zeros((3, table.n_states))
    step_t = step.T.tocsr()
    for t in range(max_steps):
        visits += d
        q_sum += d * v[max_steps - t]
        m_sum += d * w[max_steps - t]
        d = step_t @ d
    seen = visits > 0
    q = np.full(table.n_states, np.nan)
    m = np.full(table.n_states, np.nan)
    q[seen], m[seen] = q_sum[seen] / visits[seen], m_sum[seen] / visits[seen]
    return PooledMoments(q=q, second=m, visits=visits)


def _initial_of(table: TransitionTable, initial: NDArray[np.float64] | None) -> NDArray[Any]:
    dist = table.initial if initial is None else np.asarray(initial, dtype=np.float64)
    if dist is None:
        raise ValueError(
            f"{table.name} has no initial_state_distrib: give the initial distribution"
        )
    if dist.shape != (table.n_states,) or (dist < 0).any() or abs(dist.sum() - 1) > 1e-6:
        raise ValueError(f"initial must be a distribution over the {table.n_states} states")
    return dist


def reachable_states(
    table: TransitionTable,
    actions: Any,
    initial: NDArray[np.float64] | None = None,
    max_steps: int | None = None,
) -> NDArray[np.int64]:
    """The states the policy ``actions`` (with the table's slip) decides in, sorted: those of
    ``initial`` (the table's by default) and those reached by a step that does not terminate,
    in fewer than ``max_steps`` steps when given. A state entered only by terminating steps
    has no decision and is left out."""
    pi = _policy(table, actions)
    reached = _initial_of(table, initial) > 0
    if max_steps is not None and (
        isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1
    ):
        raise ValueError(f"max_steps must be a positive integer or None, got {max_steps!r}")
    rows = np.arange(table.n_states) * table.n_actions + pi
    step_t = (table.next_matrix()[rows] > 0).T.astype(np.float64).tocsr()
    frontier = reached.copy()
    depth = 1
    while frontier.any() and (max_steps is None or depth < max_steps):
        frontier = ((step_t @ frontier.astype(np.float64)) > 0) & ~reached
        reached |= frontier
        depth += 1
    return np.flatnonzero(reached).astype(np.int64)


# --- agreement with a learned variance ----------------------------------------------------------


class TablePolicy(Protocol):
    """What :func:`toytext_agreement` reads of a policy (``EnvDQNPolicy`` has it)."""

    algo: Algo
    settings: dict[str, Any]
    env_spec: EnvSpec

    @property
    def n_actions(self) -> int: ...

    def decide(self, obs: Any) -> Decisions: ...


def _constant(x: NDArray[np.float64]) -> bool:
    return bool(np.ptp(x) <= 1e-12 * max(1.0, float(np.abs(x).max())))


def compare_variance(
    learned: NDArray[np.float64], exact: NDArray[np.float64], ns: tuple[int, ...] = (5, 10)
) -> dict[str, Any]:
    """Spearman and Pearson correlations (``None`` with ``undefined`` saying why, when either
    side is constant or there are fewer than 2 states), mean and largest absolute error, and
    the top-N overlaps (:func:`~hula_service.evaluate.agreement.top_n_agreement`)."""
    est, true = np.asarray(learned, dtype=np.float64), np.asarray(exact, dtype=np.float64)
    if est.shape != true.shape or est.ndim != 1:
        raise ValueError(
            f"learned and exact must be two equal vectors, got {est.shape}, {true.shape}"
        )
    reason = None
    if len(est) < 2:
        reason = f"{len(est)} reachable state(s): a correlation needs 2"
    elif _constant(est):
        reason = "the learned variance is constant over the reachable states"
    elif _constant(true):
        reason = "the exact variance is constant over the reachable states"
    out: dict[str, Any] = {
        "spearman": None if reason else float(stats.spearmanr(est, true).statistic),
        "pearson": None if reason else float(stats.pearsonr(est, true).statistic),
        "undefined": reason,
        "mean_abs_error": float(np.abs(est - true).mean()) if len(est) else None,
        "max_abs_error": float(np.abs(est - true).max()) if len(est) else None,
    }
    every = np.arange(len(est), dtype=np.int64)
    for n in ns:
        if n <= len(est):
            out[f"top{n}"] = top_n_agreement(est, true, every, n).as_dict()
    return out


def toytext_agreement(
    policy: TablePolicy, *, env: Any | None = None, horizon: Horizon = "auto"
) -> dict[str, Any]:
    """The learned variance at the greedy action against the exact one, over the states the
    greedy policy (with its slip) decides in from the reset distribution, within the episode
    limit (:func:`reachable_states`).

    ``env``: the built env or spec (default: the policy's spec, built here; that imports the
    modules it names). ``horizon``: ``"infinite"`` compares with :func:`return_moments`,
    ``"truncated"`` with :func:`truncated_moments`; ``"auto"`` takes ``"truncated"`` when the
    env has an episode limit and the policy was trained with ``bootstrap_truncated`` false,
    else ``"infinite"`` (what a learner that bootstraps at the limit learns). ``alternative``
    holds the other horizon's numbers where both exist. ``gamma`` is ``settings["gamma"]``.

    Only for HULA: a penalty policy's moments include its expert calls.
    """
    if horizon not in HORIZONS:
        raise ValueError(f"horizon must be one of {list(HORIZONS)}, got {horizon!r}")
    if policy.algo == Algo.PENALTY:
        raise ValueError("exact moments apply to HULA: a penalty policy's include its calls")
    table = transition_table(policy.env_spec if env is None else env)
    if policy.n_actions != table.n_actions:
        raise ValueError(
            f"the policy has {policy.n_actions} actions, {table.name} {table.n_actions}"
        )
    gamma = _gamma(policy.settings.get("gamma"), below_one=False)
    limit, bootstrap = table.max_episode_steps, policy.settings.get("bootstrap_truncated")
    chosen = _horizon(horizon, limit=limit, bootstrap=bootstrap, gamma=gamma)
    decided = policy.decide(np.arange(table.n_states))
    greedy = np.asarray(decided.greedy, dtype=np.int64)
    states = reachable_states(table, greedy, max_steps=limit)
    exact: dict[str, NDArray[np.float64]] = {}
    means: dict[str, NDArray[np.float64]] = {}
    if gamma < 1.0:
        moments = return_moments(table, greedy, gamma)
        exact["infinite"] = moments.variance[states, greedy[states]]
        means["infinite"] = moments.q[states, greedy[states]]
    if limit is not None:
        pooled = truncated_moments(table, greedy, gamma, limit)
        exact["truncated"], means["truncated"] = pooled.variance[states], pooled.q[states]
    learned = np.asarray(decided.variance, dtype=np.float64)[states]
    learned_q = np.asarray(decided.q, dtype=np.float64)[states, greedy[states]]
    other = next((h for h in exact if h != chosen), None)
    return {
        "env": table.name,
        "gamma": gamma,
        "max_episode_steps": limit,
        "bootstrap_truncated": bootstrap,
        "horizon": chosen,
        "states": table.n_states,
        "reachable_states": len(states),
        **compare_variance(learned, exact[chosen]),
        "alternative": (
            None if other is None else {"horizon": other, **compare_variance(learned, exact[other])}
        ),
        "values": {
            "state": states.tolist(),
            "action": greedy[states].tolist(),
            "learned_variance": learned.tolist(),
            "exact_variance": exact[chosen].tolist(),
            "learned_q": learned_q.tolist(),
            "exact_q": means[chosen].tolist(),
        },
    }


def _horizon(horizon: Horizon, *, limit: int | None, bootstrap: Any, gamma: float) -> str:
    if horizon == "auto":
        horizon = "truncated" if limit is not None and bootstrap is False else "infinite"
        if horizon == "infinite" and gamma >= 1.0 and limit is not None:
            horizon = "truncated"  # undiscounted: only the cut return is finite
    if horizon == "truncated" and limit is None:
        raise ValueError("horizon 'truncated' needs an episode limit (max_episode_steps)")
    if horizon == "infinite" and gamma >= 1.0:
        raise ValueError("horizon 'infinite' needs gamma below 1")
    return horizon
