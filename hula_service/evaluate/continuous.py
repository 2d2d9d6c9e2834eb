"""Monte Carlo deployment of continuous-action policies (:class:`ContinuousPolicy`) under asking
rules, with calls that last ``call_steps`` steps.

Episode ``i`` of a run resets its environment with ``seed + i`` (the actuator noise, reseeded
by its wrapper's reset, repeats too) and draws a rule's randomness from a generator of its own,
seeded from ``(seed + i, stream)``: rules see the same episodes. At each step the robot reads
its command, variance and twin critics (batched over the episodes in flight). Where the rule
asks, one call hands control to the expert for ``call_steps`` steps (its commands applied
without noise: :func:`hula_envs.wrappers.unslipped_step`), counted as one call.

Rules: ``never`` (the robot alone), ``hula`` (the variance at or above a threshold), ``random``
(probability ``p`` at each step the robot is in control), ``disagreement`` (``|Q1 - Q2|``
of TD3's twins at or above a threshold, a heuristic free in TD3) and ``penalty`` (a penalty
agent's own calls, no cut: what its training made of the call cost).
:meth:`matched` finds each rule's threshold (or ``p``) for a target of mean calls per episode
on calibration episodes, by bisection; :meth:`curve` scores the matched rules on other episodes.

An episode's return is the undiscounted sum of its rewards; it fails where it terminated
without success (an inverted pendulum that fell), succeeds as the discrete evaluator says
(``info["is_success"]``, or terminated on a positive reward). Intervals are 95%.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hula_service.evaluate.env_deployment import episode_success, flat_batch
from hula_service.evaluate.montecarlo import Estimate, mean_interval, wilson_interval
from hula_service.policies.continuous import ContinuousPolicy
from hula_service.progress import progress_bar

CONTINUOUS_RULES = ("never", "hula", "random", "disagreement", "penalty")
_ASK_STREAM = 0xC0A
BISECTIONS = 12


@dataclass(frozen=True)
class ContinuousRun:
    """Per episode of a run under ``rule`` with ``cut`` (a threshold, or ``p`` for random)."""

    rule: str
    cut: float
    seed: int
    returns: NDArray[np.float64]
    calls: NDArray[np.int64]
    failed: NDArray[np.bool_]
    success: NDArray[np.bool_]
    seconds: float

    @property
    def episodes(self) -> int:
        return len(self.returns)

    def mean_return(self) -> Estimate:
        return mean_interval(self.returns)

    def mean_calls(self) -> Estimate:
        e = mean_interval(self.calls.astype(np.float64))
        return Estimate(e.mean, max(e.low, 0.0), e.high)

    def failure_rate(self) -> Estimate:
        return wilson_interval(int(self.failed.sum()), self.episodes)

    def as_dict(self) -> dict[str, Any]:
        return {
            "rule": self.rule,
            "cut": self.cut,
            "seed": self.seed,
            "episodes": self.episodes,
            "mean_return": self.mean_return().as_dict(),
            "mean_calls": self.mean_calls().as_dict(),
            "failure_rate": self.failure_rate().as_dict(),
            "success_rate": wilson_interval(int(self.success.sum()), self.episodes).as_dict(),
        }


@dataclass
class _Slot:
    env: Any
    exact: Callable[[Any], Any]
    episode: int = -1
    obs: Any = None
    rng: np.random.Generator | None = None
    ret: float = 0.0
    calls: int = 0
    expert_left: int = 0


class ContinuousEvaluator:
    """Runs seeded episodes of a continuous policy's environment under asking rules.

    Arguments:
        policy: the policy; its environment is rebuilt with ``policy.make_env()`` (imports the
            modules its artifact names: trust it).
        expert: ``expert(env) -> command``; ``None``: the shipped one for the env.
        call_steps: steps a call lasts (``None``: the policy's ``call_steps``).
        parallel: episodes stepped side by side.
        make_env: builds one environment in place of ``policy.make_env()``.
    """

    def __init__(
        self,
        policy: ContinuousPolicy,
        *,
        expert: Callable[[Any], Any] | None = None,
        call_steps: int | None = None,
        parallel: int = 16,
        make_env: Callable[[], Any] | None = None,
    ) -> None:
        from hula_envs.experts import default_expert
        from hula_envs.wrappers import unslipped_step

        if not isinstance(policy, ContinuousPolicy):
            raise ValueError(f"needs a continuous policy, got {type(policy).__name__}")
        if not isinstance(parallel, int) or parallel < 1:
            raise ValueError(f"parallel must be a positive integer, got {parallel!r}")
        self.policy = policy
        self.call_steps = policy.call_steps if call_steps is None else int(call_steps)
        if self.call_steps < 1:
            raise ValueError(f"call_steps must be a positive integer, got {call_steps!r}")
        build = make_env or policy.make_env
        envs = [build() for _ in range(parallel)]
        self.expert = expert if expert is not None else default_expert(envs[0])
        self._slots = [_Slot(env, unslipped_step(env)) for env in envs]
        self._shape = (-1, *policy.action.shape)

    @property
    def episode_limit(self) -> int | None:
        """The environment's time limit, if it has one."""
        spec = getattr(self._slots[0].env, "spec", None)
        limit = getattr(spec, "max_episode_steps", None)
        return int(limit) if isinstance(limit, int) else None

    def close(self) -> None:
        for slot in self._slots:
            slot.env.close()

    def run(
        self,
        rule: str,
        cut: float,
        *,
        episodes: int,
        seed: int = 0,
        budget: int | None = None,
        scores: list[float] | None = None,
    ) -> ContinuousRun:
        """``episodes`` episodes (episode ``i`` reset with ``seed + i``) under ``rule``, with at
        most ``budget`` calls each (``None``: unlimited); ``scores`` (a list) gets the variance
        of every step the robot is in control."""
        from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

        with threadpool_limits(limits=1, user_api="blas"):  # small batches: one thread
            return self._run(rule, cut, episodes, seed, budget, scores)

    def _run(
        self,
        rule: str,
        cut: float,
        episodes: int,
        seed: int,
        budget: int | None,
        scores: list[float] | None,
    ) -> ContinuousRun:
        if rule not in CONTINUOUS_RULES:
            raise ValueError(f"rule must be one of {list(CONTINUOUS_RULES)}, got {rule!r}")
        if (rule == "penalty") != (self.policy.algo == "penalty") and rule != "never":
            raise ValueError(
                "a penalty agent asks by its own calls (rule 'penalty'), and only it does"
            )
        if not isinstance(episodes, int) or episodes < 1:
            raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
        if budget is not None and (not isinstance(budget, int) or budget < 0):
            raise ValueError(f"budget must be None or a whole number, got {budget!r}")
        limit = math.inf if budget is None else budget
        returns = np.zeros(episodes)
        calls = np.zeros(episodes, dtype=np.int64)
        failed = np.zeros(episodes, dtype=np.bool_)
        success = np.zeros(episodes, dtype=np.bool_)
        next_episode = 0
        start = time.perf_counter()

        def begin(slot: _Slot) -> bool:
            nonlocal next_episode
            if next_episode >= episodes:
                return False
            i, next_episode = next_episode, next_episode + 1
            slot.episode, slot.ret, slot.calls, slot.expert_left = i, 0.0, 0, 0
            slot.obs, _ = slot.env.reset(seed=seed + i)
            slot.rng = np.random.default_rng(np.random.SeedSequence([seed + i, _ASK_STREAM]))
            return True

        active = [s for s in self._slots if begin(s)]
        while active:
            batch = flat_batch(self.policy, [s.obs for s in active])
            d = self.policy.decide_checked(batch)
            commands = d.action.reshape(self._shape).astype(np.float32)
            still = []
            for j, slot in enumerate(active):
                if scores is not None and slot.expert_left == 0:
                    scores.append(float(d.variance[j]))
                free = slot.expert_left == 0 and slot.calls < limit
                if free and self._asks(rule, cut, d, j, slot):
                    slot.calls += 1
                    slot.expert_left = self.call_steps
                if slot.expert_left > 0:
                    slot.expert_left -= 1
                    out = slot.exact(np.asarray(self.expert(slot.env), dtype=np.float32))
                else:
                    out = slot.env.step(commands[j])
                slot.obs, reward, terminated, truncated, info = out
                slot.ret += float(reward)
                if terminated or truncated:
                    i = slot.episode
                    returns[i], calls[i] = slot.ret, slot.calls
                    success[i] = episode_success(bool(terminated), float(reward), info)
                    failed[i] = bool(terminated) and not success[i]
                    if begin(slot):
                        still.append(slot)
                else:
                    still.append(slot)
            active = still
        seconds = time.perf_counter() - start
        return ContinuousRun(rule, float(cut), seed, returns, calls, failed, success, seconds)

    @staticmethod
    def _asks(rule: str, cut: float, d: Any, j: int, slot: _Slot) -> bool:
        if rule == "never":
            return False
        if rule == "random":
            return bool(slot.rng is not None and slot.rng.random() < cut)
        if rule == "penalty":
            return bool(d.calls[j])
        score = d.variance[j] if rule == "hula" else d.disagreement[j]
        return bool(score >= cut)

    def matched(
        self, rule: str, target_calls: float, *, episodes: int, seed: int, budget: int | None = None
    ) -> tuple[float, ContinuousRun]:
        """The cut of ``rule`` whose mean calls per episode on these episodes is closest to
        ``target_calls`` (bisection: on ``p`` for random, on the log of the score's scale
        otherwise), and its run."""
        if rule in ("never", "penalty"):
            raise ValueError(f"the {rule!r} rule has no cut to match to a number of calls")
        lo, hi = (0.0, 1.0) if rule == "random" else (0.0, self._score_top(rule, seed))
        best: tuple[float, ContinuousRun] | None = None
        for _ in range(BISECTIONS):
            mid = (lo + hi) / 2 if rule == "random" else math.sqrt(max(lo, 1e-12) * hi)
            run = self.run(rule, mid, episodes=episodes, seed=seed, budget=budget)
            got = float(run.calls.mean())
            if best is None or abs(got - target_calls) < abs(best[1].calls.mean() - target_calls):
                best = (mid, run)
            # random: more p, more calls; a threshold: more cut, fewer calls
            if (got < target_calls) == (rule == "random"):
                lo = mid
            else:
                hi = mid
        if best is None:
            raise ValueError("no run was made")
        return best

    def _score_top(self, rule: str, seed: int) -> float:
        """The largest score the robot alone meets on a few episodes (the bisection's top)."""
        env = self._slots[0].env
        obs, _ = env.reset(seed=seed)
        top = 0.0
        for _ in range(2_000):
            d = self.policy.decide_checked(flat_batch(self.policy, [obs]))
            top = max(top, float(d.variance[0] if rule == "hula" else d.disagreement[0]))
            obs, _, terminated, truncated, _ = env.step(
                d.action.reshape(self._shape)[0].astype(np.float32)
            )
            if terminated or truncated:
                obs, _ = env.reset()
        return max(top * 1.01, 1e-9)

    def curve(
        self,
        targets: tuple[float, ...] = (1.0, 2.0),
        *,
        episodes: int = 100,
        calibration_episodes: int = 50,
        seed: int = 0,
        rules: tuple[str, ...] = ("hula", "random", "disagreement"),
        budget: int | None = None,
        progress: bool = False,
    ) -> dict[str, Any]:
        """The robot alone, and each rule matched to each target on calibration episodes
        (seeds ``seed + 10**6 + i``) and scored on ``episodes`` others (``seed + i``)."""
        out: dict[str, Any] = {"call_steps": self.call_steps, "budget": budget, "points": []}
        alone = self.run("never", 0.0, episodes=episodes, seed=seed)
        out["never"] = alone.as_dict()
        total = len(targets) * len(rules)
        with progress_bar(total=total, desc="deployment", enabled=progress, unit="rule") as bar:
            for target in targets:
                for rule in rules:
                    cut, _ = self.matched(
                        rule,
                        target,
                        episodes=calibration_episodes,
                        seed=seed + 10**6,
                        budget=budget,
                    )
                    run = self.run(rule, cut, episodes=episodes, seed=seed, budget=budget)
                    out["points"].append({"target_calls": target, **run.as_dict()})
                    bar.update(1)
        return out
