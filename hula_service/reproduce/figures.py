"""The figures, drawn with matplotlib's Agg backend from the numbers in ``results.json``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from hula_envs.cells import GOAL, OBSTACLE, TRAP
from hula_envs.world import World, load_world
from hula_service.evaluate.curves import draw_deployment
from hula_service.reproduce.aggregate import MIN_SEEDS, RULE_LABELS
from hula_service.reproduce.reference import (
    AUTHORS_HULA,
    AUTHORS_PENALTY,
    AUTHORS_PENALTY_CAPPED,
    RefPoint,
)

DPI = 110
STYLE: dict[str, dict[str, Any]] = {
    "hula": {"color": "tab:blue", "marker": "o", "lw": 2.2, "ms": 5, "zorder": 5},
    "penalty": {"color": "tab:red", "marker": "s", "lw": 0, "ms": 7, "zorder": 6},
    "oracle": {"color": "tab:green", "marker": "^", "lw": 1.3, "ms": 4, "ls": "--"},
    "qgap": {"color": "tab:purple", "marker": "v", "lw": 1.3, "ms": 4, "ls": "-."},
    "random_states": {"color": "tab:gray", "marker": "x", "lw": 1.1, "ms": 4, "ls": ":"},
    "random_p": {"color": "tab:olive", "marker": ".", "lw": 1.1, "ms": 5, "ls": ":"},
}

AUTHORS_STYLE: dict[str, dict[str, Any]] = {
    "hula": {
        "ls": ":",
        "color": "navy",
        "marker": "o",
        "mec": "navy",
        "lw": 1.0,
        "capsize": 0,
        "label": "authors: HULA",
    },
    "penalty": {
        "ls": "",
        "marker": "s",
        "mec": "darkred",
        "ecolor": "darkred",
        "ms": 9,
        "label": "authors: penalty agents",
    },
}
"""Hollow markers of the authors' points (:func:`_authors_points` adds the rest)."""


def draw_map(
    ax: Axes,
    world: World,
    values: np.ndarray | None = None,
    *,
    vmax: float = 1.0,
    cmap: str = "viridis",
) -> Any:
    """The grid with free cells coloured by ``values`` (or white), walls, traps and goal drawn."""
    img = np.full((world.rows, world.cols), np.nan)
    free = world.free_states
    if values is not None:
        img.reshape(-1)[free] = np.asarray(values)[free]
    else:
        img.reshape(-1)[free] = 0.0
    shown = ax.imshow(
        np.ma.masked_invalid(img),
        cmap=cmap if values is not None else "Greys",
        vmin=0.0,
        vmax=vmax if values is not None else 1.0,
        interpolation="nearest",
    )
    for s in range(world.n_states):
        r, c = world.cell_of(s)
        kind = int(world.grid[r, c])
        if kind == OBSTACLE:
            ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, facecolor="black", edgecolor="black"))
        elif kind == TRAP:
            ax.add_patch(
                Rectangle(
                    (c - 0.5, r - 0.5),
                    1,
                    1,
                    facecolor="#d62728",
                    edgecolor="white",
                    hatch="xx",
                    lw=0.0,
                )
            )
        elif kind == GOAL:
            ax.add_patch(
                Rectangle((c - 0.5, r - 0.5), 1, 1, facecolor="#ffd700", edgecolor="black")
            )
            ax.plot(c, r, marker="*", color="black", ms=13)
    ax.set_xticks(range(world.cols))
    ax.set_yticks(range(world.rows))
    ax.tick_params(labelsize=7)
    ax.set_xticks(np.arange(-0.5, world.cols), minor=True)
    ax.set_yticks(np.arange(-0.5, world.rows), minor=True)
    ax.grid(which="minor", color="white", lw=0.4)
    ax.tick_params(which="minor", length=0)
    return shown


def _legend_patches(world: World) -> list[Any]:
    out = [Rectangle((0, 0), 1, 1, facecolor="black", label="wall")]
    if (world.grid == TRAP).any():
        out.append(
            Rectangle(
                (0, 0), 1, 1, facecolor="#d62728", hatch="xx", edgecolor="white", label="trap"
            )
        )
    out.append(Rectangle((0, 0), 1, 1, facecolor="#ffd700", edgecolor="black", label="goal"))
    return out


def variance_figure(world_name: str, run: dict[str, Any], path: Path) -> None:
    """Learned variance next to the ground truth, one colour scale, top-10 cells circled."""
    world = load_world(world_name)
    maps = run["hula"]["maps"]
    learned, true = np.asarray(maps["learned"]), np.asarray(maps["true"])
    free = world.free_states
    vmax = float(max(learned[free].max(), true[free].max(), 1e-9))
    wide = world.cols > world.rows
    fig = plt.figure(figsize=(14, 5.4) if wide else (11.5, 5.6))
    grid = fig.add_gridspec(1, 3, width_ratios=[1, 1, 0.04], wspace=0.12)
    axes = [fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1])]
    cax = fig.add_subplot(grid[0, 2])
    truth = (
        "ground truth: exact variance of its greedy policy"
        if world.observation == "position"
        else "ground truth: variance pooled over cells sharing a window"
    )
    agreement = run["hula"]["agreement"]
    from hula_service.evaluate.agreement import top_n

    shown: Any = None
    for ax, values, title in (
        (axes[0], learned, "learned by HULA (M - Q^2 at the greedy action)"),
        (axes[1], true, truth),
    ):
        shown = draw_map(ax, world, values, vmax=vmax)
        for s in top_n(values, free, min(10, len(free))):
            r, c = world.cell_of(int(s))
            ax.plot(c, r, marker="o", mfc="none", mec="white", ms=14, mew=1.6)
        ax.set_title(title, fontsize=10)
    fig.colorbar(shown, cax=cax, label="variance of the discounted return (gamma 0.9)")
    handles = [
        *_legend_patches(world),
        Line2D(
            [],
            [],
            marker="o",
            mfc="none",
            mec="black",
            ls="",
            ms=9,
            label="top-10 cells of that map",
        ),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=9, frameon=False)
    fig.suptitle(
        f"{world_name} world, seed {run['spec']['seed']}: learned variance vs ground truth - "
        f"top-5 agreement {agreement['top5']['overlap']:.1f}, "
        f"top-10 {agreement['top10']['overlap']:.1f}, Spearman {_num(agreement['spearman'])}",
        fontsize=11,
    )
    fig.subplots_adjust(bottom=0.14, top=0.87, left=0.04, right=0.93)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _num(x: Any, fmt: str = ".2f") -> str:
    return "n/a" if x is None else format(x, fmt)


def _lengths(values: Sequence[float], ranges: Sequence[tuple[float, float]]) -> np.ndarray:
    """Error bars from ``values`` to the ends of their ``ranges``: ``(2, n)``, below and above."""
    v, r = np.asarray(values, dtype=np.float64), np.asarray(ranges, dtype=np.float64)
    return np.vstack([v - r[:, 0], r[:, 1] - v])


def _authors_points(ax: Any, points: Sequence[RefPoint], **style: Any) -> None:
    """The authors' points (calls, return) with their error bars in both directions."""
    calls, ret = [p.calls for p in points], [p.ret for p in points]
    ax.errorbar(
        calls,
        ret,
        xerr=_lengths(calls, [p.calls_range for p in points]),
        yerr=_lengths(ret, [p.ret_range for p in points]),
        **{"mfc": "white", "ms": 8, "mew": 1.5, "zorder": 7, **style},
    )


def _limits(values: list[float], floor: float | None = None) -> tuple[float, float]:
    finite = [v for v in values if np.isfinite(v)]
    lo, hi = (min(finite), max(finite)) if finite else (0.0, 1.0)
    if floor is not None:
        lo = min(lo, floor)
    pad = 0.06 * max(hi - lo, 1e-6)
    return lo - pad, hi + pad


def curves_figure(world_name: str, summary: dict[str, Any], seeds: int, path: Path) -> None:
    """Calls against return for HULA, the penalty agents, heuristics and the authors' points."""
    curves = summary["curves"]
    fig, ax = plt.subplots(figsize=(9.5, 6.5))
    rules = ("random_p", "random_states", "qgap", "oracle", "hula")
    draw_deployment(
        ax,
        {rule: curves[rule] for rule in rules},
        what="return",
        calls="calls",
        styles={rule: {**style, "label": RULE_LABELS[rule]} for rule, style in STYLE.items()},
        sort=False,
        bars=False,
        band="hula",
        labelled=[(p, f"c={p['penalty']:g}") for p in curves["penalty"]],
        labelled_name=RULE_LABELS["penalty"],
        label_offset=(5, -11),
    )
    ours = [p for rule in (*rules, "penalty") for p in curves[rule]]
    seen_x = [p["calls"]["mean"] for p in ours if p["calls"]["mean"] is not None]
    seen_y = [p["return"]["mean"] for p in ours if p["return"]["mean"] is not None]
    ref_h = AUTHORS_HULA.get(world_name, ())
    if ref_h:
        _authors_points(ax, ref_h, **AUTHORS_STYLE["hula"])
    ref_p = AUTHORS_PENALTY.get(world_name, ())
    if ref_p:
        _authors_points(ax, ref_p, **AUTHORS_STYLE["penalty"])
        for p in ref_p:
            if p.penalty is not None:
                ax.annotate(
                    f"{p.penalty:g}",
                    (p.calls, p.ret),
                    textcoords="offset points",
                    xytext=(5, 4),
                    fontsize=7,
                    color="darkred",
                )
    capped = AUTHORS_PENALTY_CAPPED.get(world_name, ())
    if capped:
        ax.plot(
            [p.calls for p in capped],
            [p.ret for p in capped],
            ls="",
            marker="D",
            mfc="white",
            mec="darkorange",
            ms=7,
            mew=1.5,
            label="authors: penalty agent capped at k calls (x = k)",
            zorder=7,
        )
    for ref in (*ref_h, *ref_p, *capped):
        seen_x += ref.calls_range
        seen_y += ref.ret_range
    # Limits from the means and the authors' points: with few seeds a 95% t-interval can be
    # far wider than the curves, and is clipped rather than allowed to flatten them.
    ax.set_xlim(*_limits(seen_x, floor=0.0))
    ax.set_ylim(*_limits(seen_y))
    ax.set_xlabel("mean expert calls per episode at deployment")
    ax.set_ylabel("mean undiscounted return per episode")
    over = (
        f"mean and 95% CI over {seeds} seeds"
        if seeds >= MIN_SEEDS
        else f"means over {seeds} seed{'s' if seeds > 1 else ''}, too few for a 95% CI"
    )
    ax.set_title(
        f"{world_name} world: expert calls vs return (exact, horizon {summary['horizon']}); "
        f"{over}\n"
        "filled: ours (band, bars: 95% CI, clipped to the plot); hollow: the authors' points",
        fontsize=10,
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def rollout_figure(world_name: str, rollouts: dict[str, Any], path: Path) -> None:
    """One episode of each agent: the path, where it called the expert (E), its ask set shaded."""
    world = load_world(world_name)
    fig, axes = plt.subplots(1, 2, figsize=(11.5, 5.8))
    for ax, key in zip(axes, ("hula", "penalty"), strict=True):
        ro = rollouts[key]
        draw_map(ax, world)
        for s in ro["ask_states"]:
            r, c = world.cell_of(int(s))
            ax.add_patch(
                Rectangle(
                    (c - 0.5, r - 0.5), 1, 1, facecolor="#ffbf80", alpha=0.55, edgecolor="none"
                )
            )
        path_rc = np.array(ro["path"], dtype=np.float64)
        ax.plot(path_rc[:, 1], path_rc[:, 0], color="tab:blue", lw=2, alpha=0.8)
        ax.plot(path_rc[0, 1], path_rc[0, 0], marker="s", color="tab:green", ms=11, ls="")
        for r, c in ro["calls"]:
            ax.text(
                c, r, "E", color="red", fontsize=13, fontweight="bold", ha="center", va="center"
            )
        ax.set_title(
            f"{ro['agent']}\nreturn {ro['return']:.0f}, {len(ro['calls'])} expert calls, "
            f"{ro['steps']} steps, ended: {ro['outcome']}",
            fontsize=10,
        )
    handles = [
        *_legend_patches(world),
        Rectangle((0, 0), 1, 1, facecolor="#ffbf80", alpha=0.55, label="cells where it asks"),
        Line2D([], [], color="tab:blue", lw=2, label="path"),
        Line2D([], [], marker="s", color="tab:green", ls="", label="start"),
        Line2D([], [], marker="$E$", color="red", ls="", ms=9, label="expert called"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=7, fontsize=8, frameon=False)
    fig.suptitle(
        f"{world_name} world: one seeded episode of each agent from the same start", fontsize=11
    )
    fig.subplots_adjust(bottom=0.1, top=0.86, wspace=0.1)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
