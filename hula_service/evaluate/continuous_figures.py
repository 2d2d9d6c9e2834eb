"""``hula show`` of a continuous-action policy: what it sees along one episode of its own.

:func:`episode_trace` runs one seeded episode with the robot alone and records, at each step,
the reward, the learned variance of the return, Q and the twin critics' disagreement;
:func:`draw_episode_trace` draws them over the steps, so a person sees where HULA would ask
(where the variance is high) against what happens. :func:`draw_calls_figure` is the
deployment figure of ``hula evaluate`` and of the continuous suite: return and failure rate
against mean calls.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hula_service.evaluate.env_deployment import flat_batch
from hula_service.policies.continuous import ContinuousPolicy

MAX_STEPS = 2_000
"""An episode longer than this is cut (an env without a time limit)."""


@dataclass(frozen=True)
class EpisodeTrace:
    """One episode of the robot alone, step by step."""

    rewards: NDArray[np.float64]
    variance: NDArray[np.float64]
    q: NDArray[np.float64]
    disagreement: NDArray[np.float64]
    terminated: bool

    @property
    def steps(self) -> int:
        return len(self.rewards)


def episode_trace(policy: ContinuousPolicy, *, seed: int = 0) -> EpisodeTrace:
    """Run one episode of ``policy`` alone (reset with ``seed``), recording each step."""
    env = policy.make_env()
    rows: list[tuple[float, ...]] = []
    terminated = False
    try:
        obs, _ = env.reset(seed=seed)
        for _ in range(MAX_STEPS):
            d = policy.decide_checked(flat_batch(policy, [obs]))
            command = d.action.reshape(policy.action.shape).astype(np.float32)
            obs, reward, terminated, truncated, _ = env.step(command)
            numbers = (d.variance[0], d.q[0], d.disagreement[0])
            rows.append((float(reward), *(float(x) for x in numbers)))
            if terminated or truncated:
                break
    finally:
        env.close()
    table = np.asarray(rows, dtype=np.float64).reshape(-1, 4)
    return EpisodeTrace(table[:, 0], table[:, 1], table[:, 2], table[:, 3], bool(terminated))


def draw_episode_trace(trace: EpisodeTrace, path: str | Path, *, title: str) -> Path:
    """Reward, learned variance (and its largest steps) and the twins' disagreement against
    the step, in three panels sharing the step axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = np.arange(trace.steps)
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.4), sharex=True)
    axes[0].plot(steps, trace.rewards, color="tab:gray", lw=1)
    axes[0].set_ylabel("reward")
    axes[1].plot(steps, trace.variance, color="tab:blue", lw=1.2)
    top = np.argsort(trace.variance)[-max(1, trace.steps // 20) :]
    axes[1].scatter(
        top,
        trace.variance[top],
        color="tab:red",
        s=12,
        zorder=3,
        label="the 5% of steps with the highest variance",
    )
    axes[1].set_ylabel("learned variance")
    axes[1].legend(fontsize=8, loc="upper right")
    axes[2].plot(steps, trace.disagreement, color="tab:green", lw=1)
    axes[2].set_ylabel("|Q1 - Q2|")
    axes[2].set_xlabel("step")
    for ax in axes:
        ax.grid(alpha=0.3)
    end = "terminated" if trace.terminated else "ended by its time limit"
    fig.suptitle(f"{title}: {trace.steps} steps, return {trace.rewards.sum():.1f}, {end}")
    return _save(fig, path)


def describe(trace: EpisodeTrace) -> dict[str, Any]:
    """Numbers of a trace for a one-line summary."""
    peak = int(np.argmax(trace.variance)) if trace.steps else 0
    return {
        "steps": trace.steps,
        "return": float(trace.rewards.sum()),
        "peak_step": peak,
        "peak_variance": float(trace.variance[peak]) if trace.steps else 0.0,
        "median_variance": float(np.median(trace.variance)) if trace.steps else 0.0,
    }


def draw_calls_figure(
    curves: dict[str, list[dict[str, Any]]],
    never: dict[str, Any],
    path: str | Path,
    *,
    title: str,
    penalty: Sequence[dict[str, Any]] = (),
    penalty_name: str = "penalty",
) -> Path:
    """Return and failure rate against mean calls per episode, side by side: each rule's
    points (``curves``, 95% intervals), the penalty agents labelled with their cost, the robot
    alone (``never``) at 0 calls."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hula_service.evaluate.curves import draw_deployment

    labelled = [(p, f"cost {p['call_cost']:g}") for p in penalty]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, what, label in (
        (axes[0], "mean_return", "return"),
        (axes[1], "failure_rate", "failure rate"),
    ):
        draw_deployment(
            ax,
            curves,
            what=what,
            baseline=never[what],
            baseline_at_zero=True,
            labelled=labelled,
            labelled_name=penalty_name,
        )
        ax.set_xlabel("mean calls per episode")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    return _save(fig, path)


def _save(fig: Any, path: str | Path) -> Path:
    """Lay out, write (making the folder) and close a figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
