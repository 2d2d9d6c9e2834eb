"""What a training run on an environment says of itself: its learning curve and whether it
learned at all (``stats["unlearned"]``: the reasons it did not, empty when it did)."""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
from numpy.typing import NDArray

MIN_UPDATES = 1_000
"""Fewer gradient updates than this cannot have fitted a network: the run is unlearned."""
RECENT = 100
"""Episodes the recent return and success rate are the mean of."""
CURVE_POINTS = 100
"""Points of the stored learning curve."""
MARGIN = 0.05
"""The recent return must beat the random policy's by this share of the best return's lead."""


class TrainingReport:
    """Follows the episodes of a vector env as it steps: returns, successes, the curve.

    An episode succeeds where the env says so (``info["is_success"]``), else where it
    terminated on a reward above the mean of its other rewards (a goal reached: FrozenLake's,
    MiniGrid's, Taxi's, Acrobot's; not CartPole's fall, where the last reward is the usual one).
    Episodes that began before learning started are played at random: their mean return is
    the random policy's level.
    """

    def __init__(self, num_envs: int, budget: int, unit: str) -> None:
        self.unit, self.budget = unit, budget
        self._ret = np.zeros(num_envs)
        self._len = np.zeros(num_envs, dtype=np.int64)
        self._random = np.ones(num_envs, dtype=bool)  # the running episode began at random
        self.recent: deque[float] = deque(maxlen=RECENT)
        self.recent_success: deque[bool] = deque(maxlen=RECENT)
        self.random_returns: list[float] = []
        self.episodes = 0
        self.successes = 0
        self.first_reward: float | None = None
        self.rewards_vary = False
        self.best_return = -math.inf
        self.worst_return = math.inf
        self.curve: dict[str, list[Any]] = {
            "env_steps": [],
            "episodes": [],
            "mean_return": [],
            "success_rate": [],
        }
        self._next_point = 1

    def step(
        self,
        reward: NDArray[Any],
        terminated: NDArray[np.bool_],
        truncated: NDArray[np.bool_],
        infos: dict[str, Any],
        *,
        learning: bool,
    ) -> None:
        """One vector step; ``learning``: past the warm-up (new episodes are not random)."""
        reward = np.asarray(reward, dtype=np.float64)
        if self.first_reward is None and len(reward):
            self.first_reward = float(reward[0])
        if not self.rewards_vary and np.any(reward != self.first_reward):
            self.rewards_vary = True
        before = self._ret.copy()
        self._ret += reward
        self._len += 1
        # Same-step autoreset: the ended episodes' last infos are in infos["final_info"].
        final = infos.get("final_info") or {}
        flags, given = final.get("is_success"), final.get("_is_success")
        for i in np.flatnonzero(terminated | truncated):
            if flags is not None and (given is None or given[i]):
                success = bool(flags[i])
            else:
                others = before[i] / max(int(self._len[i]) - 1, 1)
                baseline = others if self._len[i] > 1 else 0.0
                success = bool(terminated[i]) and float(reward[i]) > baseline
            self._end(int(i), success)
            self._random[i] = not learning

    def _end(self, i: int, success: bool) -> None:
        ret = float(self._ret[i])
        self.recent.append(ret)
        self.recent_success.append(success)
        self.best_return = max(self.best_return, ret)
        self.worst_return = min(self.worst_return, ret)
        if self._random[i]:
            self.random_returns.append(ret)
        self.episodes += 1
        self.successes += success
        self._ret[i], self._len[i] = 0.0, 0

    @property
    def mean_return(self) -> float | None:
        return float(np.mean(self.recent)) if self.recent else None

    @property
    def success_rate(self) -> float | None:
        """Of the recent episodes; ``None`` while no episode of the run has succeeded."""
        if not self.recent_success or self.successes == 0:
            return None
        return float(np.mean(self.recent_success))

    @property
    def random_return(self) -> float | None:
        return float(np.mean(self.random_returns)) if self.random_returns else None

    def maybe_point(self, env_steps: int, done: int) -> bool:
        """Adds a curve point when ``done`` (in the budget's unit) passes the next mark."""
        if done * CURVE_POINTS < self._next_point * self.budget or self.mean_return is None:
            return False
        while self._next_point * self.budget <= done * CURVE_POINTS:
            self._next_point += 1
        self.point(env_steps)
        return True

    def point(self, env_steps: int) -> None:
        if self.mean_return is None:
            return
        self.curve["env_steps"].append(int(env_steps))
        self.curve["episodes"].append(int(self.episodes))
        self.curve["mean_return"].append(round(self.mean_return, 6))
        rate = self.success_rate
        self.curve["success_rate"].append(None if rate is None else round(rate, 4))

    def postfix(self) -> dict[str, str]:
        """What the progress bar shows: the recent return and success rate."""
        out = {}
        if self.mean_return is not None:
            out["ret"] = f"{self.mean_return:.3g}"
        if self.success_rate is not None:
            out["succ"] = f"{self.success_rate:.2f}"
        return out

    def unlearned(self, *, env_steps: int, updates: int, finite_loss: bool) -> list[str]:
        """Why the run did not learn, one sentence a reason; empty when nothing says so."""
        reasons = []
        if not self.rewards_vary and self.best_return == self.worst_return:
            reasons.append(
                f"every reward in {env_steps:,} env steps was {self.first_reward}: the agent "
                "never saw an outcome better or worse than another"
            )
        if updates < MIN_UPDATES:
            reasons.append(
                f"only {updates:,} gradient updates (at least {MIN_UPDATES:,} are needed)"
            )
        if not finite_loss:
            reasons.append("the loss became NaN or infinite (training stopped there)")
        recent, random = self.mean_return, self.random_return
        if recent is not None and random is not None and self.rewards_vary:
            lead = max(self.best_return - random, 0.0)
            if recent <= random or recent - random < MARGIN * lead:
                reasons.append(
                    f"the mean return of the last {len(self.recent)} episodes, {recent:.4g}, "
                    f"is at the random policy's level ({random:.4g}; the best episode "
                    f"returned {self.best_return:.4g})"
                )
        return reasons

    def stats(self) -> dict[str, Any]:
        return {
            "curve": self.curve,
            "random_return": self.random_return,
            "mean_return_last_100": self.mean_return,
            "success_rate_last_100": self.success_rate,
        }

    def summary(
        self,
        *,
        env_steps: int,
        updates: int,
        wall: float,
        expert_calls: int,
        finite_loss: bool,
        losses: dict[str, float],
    ) -> dict[str, Any]:
        """A run's training statistics, as the artifact stores them: its counts and time,
        ``losses`` (by name), :meth:`stats` and the :meth:`unlearned` reasons."""
        return {
            "env_steps": env_steps,
            "episodes": self.episodes,
            "gradient_updates": updates,
            "wall_time_s": round(wall, 3),
            "env_steps_per_s": round(env_steps / wall, 1) if wall > 0 else None,
            "expert_calls": expert_calls,
            **losses,
            **self.stats(),
            "unlearned": self.unlearned(
                env_steps=env_steps, updates=updates, finite_loss=finite_loss
            ),
        }
