"""A deployment's numbers as text and as a picture: the one 95% interval formatter
(:func:`interval_text`) and the one deployment-curve plotter (:func:`draw_deployment`, on a
figure of its own with :func:`plot_deployment`).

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
    "disagreement": {
        "color": "tab:green",
        "marker": "^",
        "ls": "--",
        "label": "twin critics' disagreement",
    },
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


def _errors(points: Sequence[Mapping[str, Any]], what: str) -> NDArray[np.float64] | None:
    return means_and_errors([p[what] for p in points])[1]


def draw_deployment(
    ax: Any,
    curves: Mapping[str, Sequence[Mapping[str, Any]]],
    *,
    what: str = "mean_return",
    calls: str = "mean_calls",
    styles: Mapping[str, Mapping[str, Any]] = CURVE_STYLE,
    sort: bool = True,
    bars: bool = True,
    band: str | None = None,
    baseline: Mapping[str, Any] | None = None,
    baseline_at_zero: bool = False,
    labelled: Sequence[tuple[Mapping[str, Any], str]] = (),
    labelled_name: str = "penalty",
    label_offset: tuple[float, float] | None = None,
) -> None:
    """Deployment curves on the matplotlib axes ``ax``: ``what`` against ``calls`` (statistics
    of each point) with their 95% intervals, one line per rule of ``curves`` (in its order,
    styled by ``styles``, a rule's name where it has no style), points without a mean left out.

    ``sort``: a line joins its points by calls (else in their order: a sweep's). ``bars``: the
    intervals as error bars; ``band``: the rule whose interval is a shaded band instead.
    ``baseline``: the greedy robot's ``what``, a dashed line (or, ``baseline_at_zero``, a point
    at 0 calls). ``labelled``: single points with their error bars, each with its label beside
    it (a penalty agent and its cost), drawn as ``penalty``; ``labelled_name`` names them in the
    legend; ``label_offset``: where each label is, in points (default: above and below by turns).
    """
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
        given = [p for p in points if p[calls]["mean"] is not None and p[what]["mean"] is not None]
        pts = sorted(given, key=lambda p: p[calls]["mean"]) if sort else given
        xs, _ = means_and_errors([p[calls] for p in pts])
        ys, yerr = means_and_errors([p[what] for p in pts])
        style = {"lw": 1.5, "ms": 5, **styles.get(rule, {"label": rule})}
        if bars and rule != band:
            ax.errorbar(xs, ys, yerr=yerr, capsize=2, **style)
        else:
            ax.plot(xs, ys, **style)
        if rule == band and yerr is not None:
            ax.fill_between(
                xs,
                ys - yerr[0],
                ys + yerr[1],
                color=style.get("color"),
                alpha=0.15,
                lw=0,
                label=f"{style.get('label', rule)}: 95% interval",
            )
    pen_style = dict(styles.get("penalty", CURVE_STYLE["penalty"]))
    for i, (p, text) in enumerate(labelled):
        x, y = p[calls]["mean"], p[what]["mean"]
        ax.errorbar(
            [x],
            [y],
            xerr=_errors([p], calls),
            yerr=_errors([p], what),
            capsize=2,
            elinewidth=1,
            **{"ms": 6, **pen_style, "label": labelled_name if i == 0 else None},
        )
        # above and below by turns: neighbouring points' labels would collide
        turns = (5, 4 + 9 * (i // 2) if i % 2 == 0 else -11 - 9 * (i // 2))
        ax.annotate(
            text, (x, y), textcoords="offset points", xytext=label_offset or turns,
            fontsize=7, color=pen_style["color"],
        )  # fmt: skip


def plot_deployment(
    curves: Mapping[str, Sequence[Mapping[str, Any]]],
    path: str | Path,
    *,
    title: str,
    what: str = "mean_return",
    figsize: tuple[float, float] = (6.0, 4.0),
    **drawn: Any,
) -> Path:
    """A PNG of deployment curves: ``what`` (with its 95% interval) against mean calls per
    episode, one line per rule of ``curves`` (in its order, styled by :data:`CURVE_STYLE`), as
    :func:`draw_deployment` draws them (``drawn``: its other options)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=figsize, dpi=110)
    try:
        draw_deployment(ax, curves, what=what, **drawn)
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
