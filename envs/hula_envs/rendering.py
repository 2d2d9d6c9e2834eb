"""Drawing a world and the agent: text for ``ansi``, an RGB array for ``rgb_array``."""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

from hula_envs.cells import FREE, GOAL, OBSTACLE, TRAP
from hula_envs.world import World

CELL_PX = 16
COLOURS = {
    FREE: (235, 235, 235),
    OBSTACLE: (60, 60, 60),
    TRAP: (200, 40, 40),
    GOAL: (40, 170, 60),
}
AGENT_COLOUR = (30, 90, 220)
START_COLOUR = (215, 225, 245)


def render_ansi(world: World, state: int) -> str:
    """The map as text with the agent drawn as ``A``."""
    return world.draw({int(state): "A"})


@functools.lru_cache(maxsize=32)
def _base_image(world: World) -> NDArray[np.uint8]:
    palette = np.zeros((max(COLOURS) + 1, 3), dtype=np.uint8)
    for kind, colour in COLOURS.items():
        palette[kind] = colour
    cells = palette[world.grid]
    if len(world.start_states) < len(world.free_states):
        rows, cols = np.divmod(world.start_states, world.cols)
        cells[rows, cols] = START_COLOUR
    img = np.repeat(np.repeat(cells, CELL_PX, axis=0), CELL_PX, axis=1)
    img[::CELL_PX, :, :] = 180  # grid lines
    img[:, ::CELL_PX, :] = 180
    return img


def render_rgb(world: World, state: int) -> NDArray[np.uint8]:
    """An ``(rows * 16, cols * 16, 3)`` image of the map with the agent as a blue square."""
    img = _base_image(world).copy()
    r, c = world.cell_of(state)
    m = CELL_PX // 4
    img[r * CELL_PX + m : (r + 1) * CELL_PX - m, c * CELL_PX + m : (c + 1) * CELL_PX - m] = (
        AGENT_COLOUR
    )
    return img


def render_frame(world: World, state: int, mode: str) -> str | NDArray[np.uint8] | None:
    """The frame of render mode ``mode``: text for ``ansi``, an image for ``rgb_array``.

    ``human`` prints the text map to stdout, as the toy-text environments do, and returns ``None``.
    """
    if mode == "human":
        print(render_ansi(world, state), flush=True)
        return None
    if mode == "ansi":
        return render_ansi(world, state)
    return render_rgb(world, state)
