"""Monte Carlo deployment of environment policies (:class:`EnvDQNPolicy`) under asking rules.

Episode ``i`` of a run resets its environment with ``seed + i`` (so the slip draws, reseeded by
the slip wrapper's reset, repeat too) and draws any randomness of the rule from a
``np.random.Generator`` of its own, seeded from ``(seed + i, stream)``: a run is reproducible,
whatever the number of environments stepped side by side, and rules see the same episodes.

At every step the robot computes Q and the variance of its observation (batched over the
environments in flight). Where the rule asks and the episode's budget of calls is left, the
expert's action is taken without slip (:func:`hula_envs.wrappers.unslipped_step`); otherwise
the robot's best move, with slip (``env.step``). An expert with no move (``NO_ACTION``) makes no
call: the robot moves.

Rules (:class:`~hula_service.evaluate.asking.AskRule`, a rule of
:data:`~hula_service.evaluate.asking.RULES` by name with its value): ``hula`` (the variance at
or above a threshold; ``-inf`` asks always), ``random`` (probability ``p`` at each step, one
uniform draw per step), ``qgap`` (``max Q - min Q`` over the moves at or above a threshold),
``penalty`` (a penalty policy's call action) and ``never`` (the greedy robot alone). Calls
last one step.

An episode's return is the undiscounted sum of its rewards; it is a success when the
environment reports one (a boolean ``info["is_success"]`` or ``info["success"]`` at the last
step), else when it terminated (not truncated) with a positive last reward (MiniGrid's goal).
Intervals are 95%: normal for means, Wilson for the success rate
(:mod:`hula_service.evaluate.montecarlo`).

:meth:`EnvEvaluator.curve` sweeps HULA's threshold over quantiles of the variance seen on
greedy rollouts, matches random asking's ``p`` to each HULA point's mean calls (a few runs on
the first scored episodes, rescaling ``p``), and sweeps the Q-gap threshold over the same
quantiles of the gaps. :func:`variance_agreement` compares the learned variance with the Monte
Carlo variance of the discounted return-to-go pooled by observation (its bytes), where
observations repeat.

Building the environment imports the modules the artifact names (:meth:`EnvDQNPolicy.make_env`):
evaluate only artifacts you trust.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hula_service.evaluate.asking import RULES, AskContext, AskRule
from hula_service.evaluate.env_agreement import (
    DEFAULT_MIN_VISITS,
    PooledObservations,
    Trace,
    observation_key,
    pool_by_observation,
    positive_int,
    variance_agreement,
)
from hula_service.evaluate.montecarlo import Estimate, mean_interval, wilson_interval
from hula_service.policies.envpolicy import EnvDQNPolicy
from hula_service.policies.policy import Algo
from hula_service.progress import progress_bar

__all__ = [
    "DEFAULT_MIN_VISITS",
    "RULE_KINDS",
    "AskRule",
    "EnvEvaluator",
    "PooledObservations",
    "Run",
    "Trace",
    "observation_key",
    "paired_difference",
    "pool_by_observation",
    "pool_runs",
    "variance_agreement",
]

RULE_KINDS = tuple(RULES)
"""The rules' names: ``never``, ``hula``, ``random``, ``qgap``, ``penalty``."""
DEFAULT_FRACTIONS = (0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.75)
"""Shares of greedy steps above each swept threshold (the ``1 - f`` quantiles)."""
DEFAULT_PARALLEL = 16
NO_ACTION = -1
"""``hula_envs.experts.NO_ACTION``, not imported here: that module needs gymnasium."""
_ASK_STREAM = 0xA5C
MAX_EPISODES = 10_000_000

Expert = Callable[[Any], Any]
"""An expert: the env in, its action out (an index here: the env has Discrete actions)."""


@dataclass(frozen=True)
class Run:
    """Per episode of a run (episode ``i`` at index ``i``) and, when recorded, its steps."""

    rule: AskRule
    budget: int | None
    seed: int
    returns: NDArray[np.float64]
    calls: NDArray[np.int64]
    steps: NDArray[np.int64]
    success: NDArray[np.bool_]
    seconds: float
    trace: Trace | None = None

    @property
    def episodes(self) -> int:
        return len(self.returns)

    def mean_return(self) -> Estimate:
        return mean_interval(self.returns)

    def mean_calls(self) -> Estimate:
        e = mean_interval(self.calls.astype(np.float64))
        top = math.inf if self.budget is None else float(self.budget)
        return Estimate(e.mean, max(e.low, 0.0), min(e.high, top))  # calls lie in [0, budget]

    def success_rate(self) -> Estimate:
        return wilson_interval(int(self.success.sum()), self.episodes)

    def as_dict(self) -> dict[str, Any]:
        return {
            **self.rule.as_dict(),
            "budget": self.budget,
            "episodes": self.episodes,
            "mean_return": self.mean_return().as_dict(),
            "success_rate": self.success_rate().as_dict(),
            "mean_calls": self.mean_calls().as_dict(),
            "mean_steps": float(self.steps.mean()),
            "seconds_per_episode": self.seconds / self.episodes,
        }


def episode_success(terminated: bool, reward: float, info: dict[str, Any]) -> bool:
    """Whether an episode that ended so succeeded (the module's docstring says how)."""
    for key in ("is_success", "success"):
        flag = info.get(key)
        if isinstance(flag, bool | np.bool_):
            return bool(flag)
    return bool(terminated and reward > 0)


def _discounted_to_go(rewards: Sequence[float], gamma: float) -> list[float]:
    out = [0.0] * len(rewards)
    g = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        g = float(rewards[t]) + gamma * g
        out[t] = g
    return out


def _thresholds(values: NDArray[np.float64], fractions: list[float]) -> list[tuple[float, float]]:
    """``(f, threshold)``: the ``1 - f`` quantile of ``values``, each threshold once (the first
    ``f`` that gives it); ``-inf`` (ask always) for ``f = 1`` or no values."""
    out: list[tuple[float, float]] = []
    seen: set[float] = set()
    for f in fractions:
        t = -math.inf if f >= 1.0 or values.size == 0 else float(np.quantile(values, 1.0 - f))
        if t not in seen:
            seen.add(t)
            out.append((f, t))
    return out


def flat_batch(policy: Any, obs: Sequence[Any]) -> NDArray[np.float64]:
    """Raw observations of ``policy``'s environment (``Dict`` ones too) as its checked batch."""
    if policy.space.type == "Dict":
        return np.concatenate([policy.observations(o, batch=False)[0] for o in obs])
    return policy.observations(np.stack([np.asarray(o) for o in obs]), batch=True)[0]  # type: ignore[no-any-return]


@dataclass
class _Slot:
    env: Any
    unslipped: Callable[[Any], Any]
    episode: int = -1
    obs: Any = None
    rng: np.random.Generator | None = None
    ret: float = 0.0
    calls: int = 0
    steps: int = 0
    rewards: list[float] = field(default_factory=list)


class _Outcomes:
    """Each episode's return, calls, steps and success, set as the episodes of a run end."""

    def __init__(self, episodes: int) -> None:
        self.returns = np.zeros(episodes)
        self.calls = np.zeros(episodes, dtype=np.int64)
        self.steps = np.zeros(episodes, dtype=np.int64)
        self.success = np.zeros(episodes, dtype=np.bool_)

    def end(self, slot: _Slot, success: bool) -> None:
        i = slot.episode
        self.returns[i], self.calls[i], self.steps[i] = slot.ret, slot.calls, slot.steps
        self.success[i] = success


class EnvEvaluator:
    """Runs seeded episodes of ``policy``'s environment under asking rules.

    Arguments:
        policy: an environment policy; its environment is rebuilt with ``policy.make_env()``,
            which imports the modules its artifact names (trust it).
        expert: ``expert(env) -> action`` (``hula_envs.experts.Expert``); ``None``: the shipped
            one for the env (``default_expert``: MiniGrid's planner, the grid worlds' BFS).
        parallel: environments stepped side by side (their observations go through the
            networks as one batch).
        max_steps: a step limit of each episode on top of the env's own (``None``: only the
            env's; give one for an env without a time limit).
        make_env: builds one environment in place of ``policy.make_env()`` (other kwargs, say);
            its actions must be the policy's moves.
    """

    def __init__(
        self,
        policy: EnvDQNPolicy,
        *,
        expert: Expert | None = None,
        parallel: int = DEFAULT_PARALLEL,
        max_steps: int | None = None,
        make_env: Callable[[], Any] | None = None,
    ) -> None:
        from hula_envs.experts import default_expert
        from hula_envs.wrappers import unslipped_step

        if not isinstance(policy, EnvDQNPolicy):
            raise ValueError(
                f"EnvEvaluator needs an environment policy, got {type(policy).__name__}"
            )
        self.policy = policy
        self.parallel = positive_int(parallel, "parallel")
        self.max_steps = None if max_steps is None else positive_int(max_steps, "max_steps")
        build = make_env or policy.make_env
        envs = [build() for _ in range(self.parallel)]
        n = int(envs[0].action_space.n)
        if n != policy.n_moves:
            raise ValueError(f"the environment has {n} actions, the policy {policy.n_moves} moves")
        self.expert: Expert = expert if expert is not None else default_expert(envs[0])
        if not callable(self.expert):
            raise ValueError(f"expert must be callable, got {self.expert!r}")
        self._slots = [_Slot(env, unslipped_step(env)) for env in envs]
        gamma = policy.settings.get("gamma", 0.9)
        self.gamma = float(gamma) if isinstance(gamma, int | float) else 0.9

    def close(self) -> None:
        for slot in self._slots:
            slot.env.close()

    def _flat(self, obs: list[Any]) -> NDArray[np.float64]:
        return flat_batch(self.policy, obs)

    def run(
        self,
        rule: AskRule,
        *,
        episodes: int,
        seed: int = 0,
        budget: int | None = None,
        record: bool = False,
        progress: bool = False,
        desc: str | None = None,
    ) -> Run:
        """``episodes`` episodes (episode ``i`` reset with ``seed + i``) under ``rule`` with at
        most ``budget`` calls each (``None``: unlimited); ``record`` keeps a :class:`Trace`."""
        episodes = positive_int(episodes, "episodes")
        if episodes > MAX_EPISODES:
            raise ValueError(f"at most {MAX_EPISODES} episodes, got {episodes}")
        seed = positive_int(seed, "seed", zero=True)
        limit = math.inf if budget is None else positive_int(budget, "budget", zero=True)
        if rule.kind == "penalty" and self.policy.algo != Algo.PENALTY:
            raise ValueError("the 'penalty' rule needs a penalty policy (its call action)")
        if rule.rule.call_steps != 1:
            raise ValueError(f"calls here last one step, the {rule.kind!r} rule's do not")
        policy, n_moves = self.policy, self.policy.n_moves
        ended = _Outcomes(episodes)
        trace = Trace() if record else None
        step_keys: dict[int, list[bytes]] = {}
        step_var: dict[int, list[float]] = {}
        step_gap: dict[int, list[float]] = {}
        start = time.perf_counter()
        next_episode = 0

        def begin(slot: _Slot) -> bool:
            nonlocal next_episode
            if next_episode >= episodes:
                slot.episode = -1
                return False
            i = next_episode
            next_episode += 1
            slot.episode, slot.ret, slot.calls, slot.steps, slot.rewards = i, 0.0, 0, 0, []
            slot.obs, _ = slot.env.reset(seed=seed + i)
            slot.rng = np.random.default_rng(np.random.SeedSequence([seed + i, _ASK_STREAM]))
            if record:
                step_keys[i], step_var[i], step_gap[i] = [], [], []
            return True

        active = [s for s in self._slots if begin(s)]
        with progress_bar(total=episodes, desc=desc or rule.name, enabled=progress) as bar:
            while active:
                decided = policy.decide_checked(self._flat([s.obs for s in active]))
                moves = decided.move
                q = decided.q[:, :n_moves]
                gap = RULES["qgap"].score(AskContext(q=q))
                context = AskContext(
                    greedy=decided.greedy,
                    q=q,
                    variance=decided.variance,
                    step=np.array([s.steps for s in active]),
                    calls_left=np.array([limit - s.calls for s in active]),
                    rng=[s.rng for s in active if s.rng is not None],
                    call_action=policy.call_action,
                )
                ask = rule.decide(context)
                still: list[_Slot] = []
                for j, slot in enumerate(active):
                    i = slot.episode
                    if record:
                        step_keys[i].append(observation_key(slot.obs))
                        step_var[i].append(float(decided.variance[j]))
                        step_gap[i].append(float(gap[j]))
                    action = NO_ACTION
                    if ask[j] and slot.calls < limit:
                        action = int(self.expert(slot.env))
                    if action != NO_ACTION:
                        slot.calls += 1
                        out = slot.unslipped(action)
                    else:
                        out = slot.env.step(int(moves[j]))
                    slot.obs, reward, terminated, truncated, info = out
                    r = float(reward)
                    slot.ret += r
                    slot.steps += 1
                    slot.rewards.append(r)
                    over = self.max_steps is not None and slot.steps >= self.max_steps
                    if terminated or truncated or over:
                        ended.end(slot, episode_success(bool(terminated), r, info))
                        if trace is not None:
                            trace.keys.extend(step_keys.pop(i))
                            trace.variance.extend(step_var.pop(i))
                            trace.gap.extend(step_gap.pop(i))
                            trace.return_to_go.extend(_discounted_to_go(slot.rewards, self.gamma))
                        bar.update(1)
                        if begin(slot):
                            still.append(slot)
                    else:
                        still.append(slot)
                active = still
        return Run(
            rule=rule,
            budget=budget,
            seed=seed,
            returns=ended.returns,
            calls=ended.calls,
            steps=ended.steps,
            success=ended.success,
            seconds=time.perf_counter() - start,
            trace=trace,
        )

    # --- the deployment curve ------------------------------------------------------------------

    def matched_random(
        self,
        target_calls: float,
        *,
        start_p: float,
        episodes: int,
        seed: int,
        budget: int | None,
        rounds: int = 4,
    ) -> float:
        """A ``p`` whose random asking makes about ``target_calls`` calls per episode over
        ``episodes`` episodes: from ``start_p``, each of ``rounds`` runs rescales ``p`` by
        target / measured calls, kept inside the bracket of the runs so far (else bisects);
        the ``p`` of the run closest to the target."""
        rounds = positive_int(rounds, "rounds")
        if target_calls <= 0:
            return 0.0
        lo, hi = 0.0, 1.0
        p = min(max(start_p, 1e-4), 1.0)
        best, best_gap = p, math.inf
        for _ in range(rounds):
            made = self.run(AskRule("random", p), episodes=episodes, seed=seed, budget=budget)
            got = float(made.calls.mean())
            if abs(got - target_calls) < best_gap:
                best, best_gap = p, abs(got - target_calls)
            if got == target_calls:
                break
            if got < target_calls:
                lo = p
            else:
                hi = p
            guess = p * target_calls / got if got > 0 else 2 * p
            p = guess if lo < guess < hi else (lo + hi) / 2
        return best

    def matched_threshold(
        self,
        kind: str,
        values: NDArray[np.float64],
        target_calls: float,
        *,
        episodes: int,
        seed: int,
        budget: int | None,
        rounds: int = 8,
    ) -> float:
        """A threshold of ``kind`` (``hula`` or ``qgap``) making about ``target_calls`` calls
        per episode over ``episodes`` episodes: bisection over the share ``f`` of ``values``
        above it (the ``1 - f`` quantile), ``rounds`` runs; the closest run's threshold."""
        if kind not in ("hula", "qgap"):
            raise ValueError(f"kind must be 'hula' or 'qgap', got {kind!r}")
        rounds = positive_int(rounds, "rounds")
        lo, hi = 0.0, 1.0
        best, best_gap = math.inf, math.inf
        for _ in range(rounds):
            f = (lo + hi) / 2
            threshold = _thresholds(values, [f])[0][1]
            made = self.run(AskRule(kind, threshold), episodes=episodes, seed=seed, budget=budget)
            got = float(made.calls.mean())
            if abs(got - target_calls) < best_gap:
                best, best_gap = threshold, abs(got - target_calls)
            if got < target_calls:
                lo = f
            else:
                hi = f
        return best

    def curve(
        self,
        *,
        episodes: int,
        seed: int = 0,
        budget: int | None = None,
        fractions: Sequence[float] = DEFAULT_FRACTIONS,
        calibration_episodes: int | None = None,
        calibration_rounds: int = 4,
        rules: Sequence[str] = ("hula", "random", "qgap"),
        min_visits: int = DEFAULT_MIN_VISITS,
        ns: tuple[int, ...] = (5, 10),
        at_calls: Sequence[float] = (),
        progress: bool = False,
    ) -> dict[str, Any]:
        """The deployment curve and the variance agreement, as JSON data.

        With ``at_calls``, also ``"at_calls"``: for each target of mean calls per episode,
        HULA's and the Q-gap's thresholds matched to it (:meth:`matched_threshold`) and random
        asking's ``p`` matched to HULA's calls there, each then run over the scored episodes
        (HULA policies only).

        Greedy rollouts (``episodes`` of them, recorded) give the thresholds (the ``1 - f``
        quantiles of the variance and of the Q-gap, ``f`` in ``fractions``) and the agreement;
        then each rule is run over the same ``episodes`` seeds. A penalty policy has one point,
        its own calls (``rules`` other than ``random`` are left out for it).
        """
        episodes = positive_int(episodes, "episodes")
        fr = [float(f) for f in fractions]
        if not fr or any(not 0.0 < f <= 1.0 for f in fr):
            raise ValueError(f"fractions must be numbers in (0, 1], got {list(fractions)!r}")
        unknown = set(rules) - {"hula", "random", "qgap"}
        if unknown:
            raise ValueError(f"rules must be among hula, random and qgap, got {sorted(unknown)}")
        cal = min(episodes, 300) if calibration_episodes is None else calibration_episodes
        cal = positive_int(cal, "calibration_episodes")
        started = time.perf_counter()
        run = self.run
        kw: dict[str, Any] = {"episodes": episodes, "seed": seed, "budget": budget}
        greedy = run(AskRule("never"), record=True, progress=progress, desc="greedy", **kw)
        trace = greedy.trace
        var = np.asarray(trace.variance if trace else [], dtype=np.float64)
        gaps = np.asarray(trace.gap if trace else [], dtype=np.float64)
        curves: dict[str, list[dict[str, Any]]] = {}
        is_penalty = self.policy.algo == Algo.PENALTY
        hula_points: list[Run] = []
        if is_penalty:
            own = run(AskRule("penalty"), progress=progress, desc="penalty", **kw)
            hula_points = [own]
            curves["penalty"] = [own.as_dict()]
        else:
            if "hula" in rules:
                for f, threshold in _thresholds(var, fr):
                    point = run(AskRule("hula", threshold), progress=progress, **kw)
                    hula_points.append(point)
                    curves.setdefault("hula", []).append({**point.as_dict(), "fraction": f})
            if "qgap" in rules:
                for f, threshold in _thresholds(gaps, fr):
                    point = run(AskRule("qgap", threshold), progress=progress, **kw)
                    curves.setdefault("qgap", []).append({**point.as_dict(), "fraction": f})
        if "random" in rules:
            for target in hula_points:
                want = float(target.calls.mean())
                p = self.matched_random(
                    want,
                    start_p=want / max(float(target.steps.mean()), 1.0),
                    episodes=cal,
                    seed=seed,  # the first of the scored episodes
                    budget=budget,
                    rounds=calibration_rounds,
                )
                point = run(AskRule("random", p), progress=progress, **kw)
                curves.setdefault("random", []).append({**point.as_dict(), "target_calls": want})
        matched: list[dict[str, Any]] = []
        for goal in [] if is_penalty else [float(c) for c in at_calls]:
            if not math.isfinite(goal) or goal < 0:
                raise ValueError(f"at_calls must be numbers >= 0, got {goal!r}")
            row: dict[str, Any] = {"target_calls": goal}
            ckw: dict[str, Any] = {"episodes": cal, "seed": seed, "budget": budget}
            made_by: dict[str, Run] = {}
            for kind, values in (("hula", var), ("qgap", gaps)):
                threshold = self.matched_threshold(kind, values, goal, **ckw)
                made_by[kind] = run(AskRule(kind, threshold), progress=progress, **kw)
                row[kind] = made_by[kind].as_dict()
            row["hula_minus_qgap"] = paired_difference([made_by["hula"]], [made_by["qgap"]])
            made = row["hula"]["mean_calls"]["mean"]
            p = self.matched_random(
                made,
                start_p=made / max(row["hula"]["mean_steps"], 1.0),
                rounds=calibration_rounds,
                **ckw,
            )
            row["random"] = run(AskRule("random", p), progress=progress, **kw).as_dict()
            matched.append(row)
        out: dict[str, Any] = {
            "env": self.policy.name,
            "algorithm": str(self.policy.algo),
            "episodes": episodes,
            "seed": seed,
            "budget": budget,
            "gamma": self.gamma,
            "no_expert": greedy.as_dict(),
            "curves": curves,
            "at_calls": matched,
            "agreement": variance_agreement(trace, min_visits=min_visits, ns=ns)
            if trace is not None
            else None,
            "seconds_per_episode": greedy.seconds / episodes,
            "seconds": time.perf_counter() - started,
        }
        return out


def pool_runs(runs: Sequence[Run]) -> dict[str, Any]:
    """The episodes of ``runs`` (of one rule, say one per training seed) pooled: mean return,
    success rate and mean calls with their 95% intervals over all of them, and each run's own
    means (``per_run``, in order), which show the spread between seeds that the pooled
    intervals leave out."""
    if not runs:
        raise ValueError("pool_runs needs at least one run")
    budgets = {r.budget for r in runs}
    pooled = Run(
        rule=runs[0].rule,
        budget=budgets.pop() if len(budgets) == 1 else None,
        seed=runs[0].seed,
        returns=np.concatenate([r.returns for r in runs]),
        calls=np.concatenate([r.calls for r in runs]),
        steps=np.concatenate([r.steps for r in runs]),
        success=np.concatenate([r.success for r in runs]),
        seconds=sum(r.seconds for r in runs),
    )
    per_run = [
        {
            "rule": r.rule.name,
            "episodes": r.episodes,
            "mean_return": float(r.returns.mean()),
            "mean_calls": float(r.calls.mean()),
        }
        for r in runs
    ]
    return {
        **pooled.as_dict(),
        "runs": len(runs),
        "rules": sorted({r.rule.name for r in runs}),
        "per_run": per_run,
    }


def paired_difference(first: Sequence[Run], second: Sequence[Run]) -> dict[str, Any]:
    """The mean of ``first``'s return minus ``second``'s, episode by episode, over all the pairs
    of runs, with its 95% interval. The runs of a pair are of the same episode seeds, so what
    both rules met alike (a layout, a slip before either asked) cancels in the difference."""
    if len(first) != len(second) or not first:
        raise ValueError("paired runs: give the same number of runs of each rule, at least one")
    diffs = []
    for a, b in zip(first, second, strict=True):
        if (a.seed, a.episodes) != (b.seed, b.episodes):
            raise ValueError(
                f"paired runs need the same episodes: seeds from {a.seed} ({a.episodes}) "
                f"and from {b.seed} ({b.episodes})"
            )
        diffs.append(a.returns - b.returns)
    d = np.concatenate(diffs)
    return {"episodes": int(d.size), "mean_return": mean_interval(d).as_dict()}
