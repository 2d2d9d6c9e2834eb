"""Pictures of environment policies: MiniGrid's variance map, and the deployment curve.

:func:`minigrid_variance_map` places the agent at every free cell of a fixed-seed layout, in each
of the 4 directions, through the unwrapped ``MiniGridEnv``'s public ``grid``, ``agent_pos``,
``agent_dir`` and ``gen_obs()``, then through the env's observation wrappers
(``ObservationWrapper.observation``), and keeps the largest learned variance of the 4.
Figures are drawn with matplotlib's Agg backend (no display needed).

Building the environment imports the modules the artifact names: only for artifacts you trust.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hula_service.evaluate.curves import CURVE_STYLE, plot_deployment, pyplot
from hula_service.policies.envpolicy import EnvDQNPolicy

__all__ = [
    "CURVE_STYLE",
    "VarianceMap",
    "draw_curve",
    "draw_variance_map",
    "minigrid_variance_map",
    "pyplot",
]


@dataclass(frozen=True)
class VarianceMap:
    """``variance[y, x]``: the largest learned variance over the 4 directions at a free cell
    (``nan`` elsewhere); ``cells[y, x]``: MiniGrid's object type there (``""`` for empty)."""

    variance: NDArray[np.float64]
    cells: NDArray[np.str_]
    seed: int


def _observation_wrappers(env: Any) -> list[Any]:
    """The env's observation wrappers, innermost first; ``ValueError`` for a wrapper whose
    change of the observation cannot be replayed (it is not an ``ObservationWrapper``)."""
    import gymnasium
    from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

    from hula_envs.wrappers import SlipWrapper

    keep_obs = (
        gymnasium.ActionWrapper,
        gymnasium.RewardWrapper,
        SlipWrapper,
        TimeLimit,
        OrderEnforcing,
        PassiveEnvChecker,
    )
    found: list[Any] = []
    layer = env
    while isinstance(layer, gymnasium.Wrapper):
        if isinstance(layer, gymnasium.ObservationWrapper):
            found.append(layer)
        elif not isinstance(layer, keep_obs):
            raise ValueError(
                f"cannot rebuild observations through {type(layer).__name__} "
                "(only ObservationWrapper changes of the observation can be replayed)"
            )
        layer = layer.env
    return found[::-1]


def minigrid_variance_map(policy: EnvDQNPolicy, *, seed: int = 0) -> VarianceMap:
    """The learned variance over the free cells of ``policy``'s MiniGrid layout of ``seed``."""
    try:
        from minigrid.minigrid_env import MiniGridEnv
    except ImportError as error:
        raise ValueError(
            "the MiniGrid variance map needs minigrid: pip install 'hula-service[minigrid]'"
        ) from error
    env = policy.make_env()
    try:
        base = env.unwrapped
        if not isinstance(base, MiniGridEnv):
            raise ValueError(
                f"hula show draws MiniGrid envs, got {type(base).__name__}: "
                "hula evaluate DIR --plot PNG draws the deployment curve"
            )
        wrappers = _observation_wrappers(env)
        env.reset(seed=seed)
        grid = base.grid
        width, height = int(grid.width), int(grid.height)
        cells = np.full((height, width), "", dtype=object)
        free: list[tuple[int, int]] = []
        for y in range(height):
            for x in range(width):
                cell = grid.get(x, y)
                cells[y, x] = "" if cell is None else str(cell.type)
                if cell is None or (cell.type not in ("lava", "goal") and cell.can_overlap()):
                    free.append((x, y))
        pos, direction = base.agent_pos, base.agent_dir
        obs: list[Any] = []
        try:
            for x, y in free:
                for d in range(4):
                    base.agent_pos, base.agent_dir = (x, y), d
                    o = base.gen_obs()  # type: ignore[no-untyped-call]
                    for w in wrappers:
                        o = w.observation(o)
                    obs.append(o)
        finally:
            base.agent_pos, base.agent_dir = pos, direction
        if policy.space.type == "Dict":
            flat = np.concatenate([policy.observations(o, batch=False)[0] for o in obs])
        else:
            flat = policy.observations(np.stack([np.asarray(o) for o in obs]), batch=True)[0]
        var = policy.decide_checked(flat).variance.reshape(len(free), 4).max(axis=1)
        out = np.full((height, width), np.nan)
        for (x, y), v in zip(free, var, strict=True):
            out[y, x] = v
        return VarianceMap(out, cells.astype(str), seed)
    finally:
        env.close()


def draw_variance_map(vmap: VarianceMap, path: str | Path, *, title: str = "") -> Path:
    """A PNG of ``vmap``: the variance in colour, walls grey, lava orange, the goal green."""
    plt = pyplot()
    from matplotlib.colors import ListedColormap

    fig, ax = plt.subplots(figsize=(5.2, 4.6), dpi=110)
    try:
        shown = np.ma.masked_invalid(vmap.variance)
        image = ax.imshow(shown, cmap="viridis", origin="upper")
        fig.colorbar(image, ax=ax, label="learned variance (max over 4 directions)")
        colours = {"wall": "#7f7f7f", "lava": "#ff7f0e", "goal": "#2ca02c"}
        for kind, colour in colours.items():
            mask = np.where(vmap.cells == kind, 1.0, np.nan)
            ax.imshow(np.ma.masked_invalid(mask), cmap=ListedColormap([colour]), origin="upper")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(title or f"layout of seed {vmap.seed}", fontsize=9)
        out = Path(path)
        fig.savefig(out, bbox_inches="tight")
    finally:
        plt.close(fig)
    return out


def draw_curve(result: dict[str, Any], path: str | Path, *, what: str = "mean_return") -> Path:
    """A PNG of a deployment curve (:meth:`EnvEvaluator.curve`'s result): ``what`` (with its
    95% interval) against mean calls per episode, one line per rule
    (:func:`~hula_service.evaluate.curves.plot_deployment`)."""
    title = f"{result['env']}: {result['episodes']} episodes, 95% intervals"
    return plot_deployment(
        result["curves"], path, title=title, what=what, baseline=result["no_expert"][what]
    )
