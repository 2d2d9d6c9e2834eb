"""A deployment's numbers as text and as a picture: the one 95% interval formatter
(:func:`interval_text`) and the one deployment-curve plotter (:func:`plot_deployment`).

A statistic is a dictionary with a ``mean`` and, where it has one, the ``low`` and ``high`` ends
of its 95% interval (``Estimate.as_dict``, :func:`hula_service.reproduce.aggregate.interval`).
Figures are drawn with matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

CURVE_STYLE: dict[str, dict[str, Any]] = {
    "hula": {"color": "tab:blue", "marker": "o", "label": "HULA (variance threshold)"},
    "random": {"color": "tab:olive", "marker": ".", "ls": ":", "label": "random asking"},
    "qgap": {"color": "tab:purple", "marker": "v", "ls": "-.", "label": "Q-gap heuristic"},
    "penalty": {"color": "tab:red", "marker": "s", "lw": 0, "label": "penalty"},
}
"""Each rule's line in a deployment curve (by the rules' names)."""


def interval_text(
    stat: Mapping[str, Any] | None,
    fmt: str = ".3f",
    *,
    half_width: bool = False,
    missing: str = "–",
) -> str:
    """``mean [low, high]`` of a statistic (``mean ± half-width`` with ``half_width``, for
    symmetric intervals); the mean alone where it has no interval, ``missing`` where it has no
    mean."""
    if stat is None or stat.get("mean") is None:
        return missing
    mean = format(stat["mean"], fmt)
    low, high = stat.get("low"), stat.get("high")
    if low is None or high is None:
        return mean
    if half_width:
        return f"{mean} ± {format((high - low) / 2, fmt)}"
    return f"{mean} [{format(low, fmt)}, {format(high, fmt)}]"


def pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def means_and_errors(
    stats: Sequence[Mapping[str, Any]],
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """The means of ``stats`` and their error bars (``(2, n)``: below and above), ``None``
    where one has no interval."""
    mean = np.array([s["mean"] for s in stats], dtype=np.float64)
    if any(s.get("low") is None or s.get("high") is None for s in stats):
        return mean, None
    low = np.array([s["low"] for s in stats], dtype=np.float64)
    high = np.array([s["high"] for s in stats], dtype=np.float64)
    return mean, np.vstack([mean - low, high - mean])


def _yerr(points: Sequence[Mapping[str, Any]], what: str) -> NDArray[np.float64] | None:
    return means_and_errors([p[what] for p in points])[1]


def plot_deployment(
    curves: Mapping[str, Sequence[Mapping[str, Any]]],
    path: str | Path,
    *,
    title: str,
    what: str = "mean_return",
    baseline: Mapping[str, Any] | None = None,
    baseline_at_zero: bool = False,
    labelled: Sequence[tuple[Mapping[str, Any], str]] = (),
    labelled_name: str = "penalty",
    figsize: tuple[float, float] = (6.0, 4.0),
) -> Path:
    """A PNG of deployment curves: ``what`` (with its 95% interval) against mean calls per
    episode, one line per rule of ``curves`` (in its order, styled by :data:`CURVE_STYLE`).

    ``baseline``: the greedy robot's ``what``, a dashed line (or, ``baseline_at_zero``, a point
    at 0 calls). ``labelled``: single points, each with its label beside it (a penalty agent
    and its cost), drawn as ``penalty``; ``labelled_name`` names them in the legend.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=figsize, dpi=110)
    try:
        if baseline is not None and baseline_at_zero:
            ax.errorbar(
                [0.0],
                [baseline["mean"]],
                yerr=[[baseline["mean"] - baseline["low"]], [baseline["high"] - baseline["mean"]]],
                color="black",
                marker="D",
                capsize=2,
                lw=0,
                elinewidth=1,
                label="greedy (no expert)",
            )
        elif baseline is not None:
            ax.axhline(baseline["mean"], color="black", lw=0.8, ls="--", label="no expert")
        for rule, points in curves.items():
            pts = sorted(points, key=lambda p: p["mean_calls"]["mean"])
            xs = [p["mean_calls"]["mean"] for p in pts]
            ys = [p[what]["mean"] for p in pts]
            style = {"lw": 1.5, "ms": 5, **CURVE_STYLE.get(rule, {"label": rule})}
            ax.errorbar(xs, ys, yerr=_yerr(pts, what), capsize=2, **style)
        pen_style = dict(CURVE_STYLE["penalty"])
        for i, (p, text) in enumerate(labelled):
            x, y = p["mean_calls"]["mean"], p[what]["mean"]
            ax.errorbar(
                [x],
                [y],
                yerr=_yerr([p], what),
                capsize=2,
                elinewidth=1,
                ms=6,
                **{**pen_style, "label": labelled_name if i == 0 else None},
            )
            # above and below by turns: neighbouring points' labels would collide
            ax.annotate(
                text, (x, y), textcoords="offset points",
                xytext=(5, 4 + 9 * (i // 2) if i % 2 == 0 else -11 - 9 * (i // 2)),
                fontsize=7, color=pen_style["color"],
            )  # fmt: skip
        ax.set_xlabel("mean expert calls per episode")
        ax.set_ylabel(what.replace("_", " "))
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=8)
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, bbox_inches="tight")
    finally:
        plt.close(fig)
    return out
