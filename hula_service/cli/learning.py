"""What a training run shows its user: the summary after ``hula train``, the warning when the
run did not learn, and the learning curve that ``hula show`` draws.

The trainer stores the curve in the stats as ``curve``: ``env_steps``, ``episodes``,
``mean_return`` and ``success_rate`` (``None`` where the env reports no success), each point the
mean over the last 100 ended episodes; an artifact from before has none.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from hula_service.policies.training import unlearned_reasons

SPARK = "▁▂▃▄▅▆▇█"
SPARK_ASCII = "_.-:=+*#"
"""The sparkline's levels, lowest first; ASCII where the terminal cannot print the blocks."""
SPARK_WIDTH = 48


@dataclass(frozen=True)
class Curve:
    """A run's learning curve: one entry per point, ``None`` where nothing was measured."""

    env_steps: list[int]
    mean_return: list[float | None]
    success_rate: list[float | None]

    @property
    def has_success(self) -> bool:
        return any(v is not None for v in self.success_rate)


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return None if math.isnan(value) or math.isinf(value) else float(value)


def learning_curve(stats: dict[str, Any]) -> Curve | None:
    """The curve in ``stats`` (``None``: an artifact from before curves were recorded);
    ``ValueError`` naming what is wrong if it is malformed."""
    raw = stats.get("curve")
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise ValueError("training.curve is not a JSON object")
    steps, returns = raw.get("env_steps"), raw.get("mean_return")
    success = raw.get("success_rate")
    if not isinstance(steps, list) or not isinstance(returns, list):
        raise ValueError("training.curve lacks its env_steps or mean_return list")
    if success is None:
        success = [None] * len(steps)
    if not isinstance(success, list) or not len(steps) == len(returns) == len(success):
        raise ValueError("training.curve's lists differ in length")
    if not all(isinstance(s, int) and not isinstance(s, bool) for s in steps):
        raise ValueError("training.curve.env_steps holds something other than whole numbers")
    return Curve(list(steps), [_number(v) for v in returns], [_number(v) for v in success])


def sparkline(values: list[float | None], *, width: int = SPARK_WIDTH, ascii: bool = False) -> str:
    """``values`` (at most ``width`` of them, evenly picked) as one line of block characters,
    lowest to highest; a space where a value is missing."""
    levels = SPARK_ASCII if ascii else SPARK
    if len(values) > width:
        values = [values[round(i * (len(values) - 1) / (width - 1))] for i in range(width)]
    known = [v for v in values if v is not None]
    if not known:
        return " " * len(values)
    low, high = min(known), max(known)
    span = high - low
    top = len(levels) - 1
    return "".join(
        " "
        if v is None
        else levels[top // 2 if span == 0 else min(top, int((v - low) / span * top + 0.5))]
        for v in values
    )


def _can_print(text: str, stream: TextIO) -> bool:
    try:
        text.encode(stream.encoding or "ascii")
    except (UnicodeEncodeError, LookupError):
        return False
    return True


def _fmt(value: Any, spec: str = ".3f") -> str:
    number = _number(value)
    return "n/a" if number is None else format(number, spec)


def summary(policy: Any, out: Path, *, stream: TextIO | None = None) -> str:
    """The lines printed after ``hula train`` on an env: what was trained, how long, how well
    compared with random actions, and the curve as a sparkline."""
    stream = stream or sys.stdout
    s = policy.stats
    steps, wall = s.get("env_steps", 0), _number(s.get("wall_time_s"))
    rate = f", {steps / wall:,.0f} steps/s" if wall else ""
    success = _number(s.get("success_rate_last_100"))
    episodes = s.get("episodes", 0)
    recent = (  # the trainer's recent means are of the last 100, or of all if fewer ended
        f"all {episodes} episode{'s' * (episodes != 1)}"
        if isinstance(episodes, int) and episodes < 100
        else "last 100 episodes"
    )
    lines = [
        f"trained {policy.algo} on {policy.name} -> {out}",
        f"  training          {steps:,} env steps, {episodes:,} episodes, "
        f"{s.get('gradient_updates', 0):,} gradient updates in "
        f"{_fmt(wall, '.1f' if wall and wall >= 1 else '.2f')} s{rate}",
        f"  random actions    mean return {_fmt(s.get('random_return'))}",
        f"  {recent:<17} mean return {_fmt(s.get('mean_return_last_100'))}, success rate "
        + ("n/a (no episode counted as a success)" if success is None else f"{success:.2f}"),
        f"  expert calls      {s.get('expert_calls', 0):,} in training",
    ]
    try:
        curve = learning_curve(s)
    except ValueError as exc:
        lines.append(f"  learning curve    not shown: {exc}")
        curve = None
    if curve is not None and curve.env_steps:
        plain = not _can_print(SPARK, stream)
        known = [v for v in curve.mean_return if v is not None]
        span = f" ({_fmt(known[0])} -> {_fmt(known[-1])})" if known else ""
        lines.append(
            f"  mean return       {sparkline(curve.mean_return, ascii=plain)}{span} over "
            f"{curve.env_steps[-1]:,} env steps"
        )
        if curve.has_success:
            rates = [v for v in curve.success_rate if v is not None]
            lines.append(
                f"  success rate      {sparkline(curve.success_rate, ascii=plain)} "
                f"({rates[0]:.2f} -> {rates[-1]:.2f})"
            )
    return "\n".join(lines)


def unlearned_warning(policy: Any, out: Path, *, allowed: bool, prog: str = "hula") -> str:
    """The warning for a run that did not learn, with each reason and what to do (``""``: it
    learned)."""
    reasons = unlearned_reasons(policy.stats)
    if not reasons:
        return ""
    lines = [f"{prog}: WARNING: {policy.algo} on {policy.name} did not learn:"]
    lines += [f"  - {reason}" for reason in reasons]
    if allowed:
        lines.append(
            f"{out} is written and marked servable (--allow-unlearned): the service will serve "
            "it as it is."
        )
    else:
        lines.append(
            f"{out} is written all the same, but the service will not serve it. Train longer "
            "with --steps, check the reward, or pass --allow-unlearned to keep and serve it "
            "anyway."
        )
    return "\n".join(lines)


_LINES: dict[str, dict[str, Any]] = {
    "mean_return": {"color": "tab:blue", "lw": 1.5, "label": "mean return (last 100 episodes)"},
    "success_rate": {
        "color": "tab:green",
        "lw": 1.2,
        "ls": "-.",
        "label": "success rate (last 100 episodes)",
    },
}
"""The learning curve's lines, by the curve's field."""


def _gaps(values: Sequence[float | None]) -> list[float]:
    """``values`` with ``nan`` for ``None`` (no episode ended yet): gaps in a plotted line."""
    return [math.nan if v is None else v for v in values]


def draw_learning_curve(
    curve: Curve, path: str | Path, *, title: str, random_return: float | None
) -> Path:
    """A PNG of ``curve``: the mean return against env steps, the random policy's return as a
    dashed line and, where the env reports it, the success rate on a second axis."""
    from hula_service.evaluate.env_figures import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    try:
        ax.plot(curve.env_steps, _gaps(curve.mean_return), **_LINES["mean_return"])
        if random_return is not None:
            ax.axhline(
                random_return, color="black", lw=0.8, ls="--", label="random actions' return"
            )
        ax.set_xlabel("env steps")
        ax.set_ylabel("mean return")
        handles, labels = ax.get_legend_handles_labels()
        if curve.has_success:
            right = ax.twinx()
            right.plot(curve.env_steps, _gaps(curve.success_rate), **_LINES["success_rate"])
            right.set_ylabel("success rate")
            right.set_ylim(-0.02, 1.02)
            more, names = right.get_legend_handles_labels()
            handles, labels = handles + more, labels + names
        ax.legend(handles, labels, fontsize=8, loc="best")
        ax.set_title(title, fontsize=9)
        out = Path(path)
        fig.savefig(out, bbox_inches="tight")
    finally:
        plt.close(fig)
    return out
