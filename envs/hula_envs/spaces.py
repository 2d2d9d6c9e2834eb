"""Gymnasium observation spaces of a world's observations."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from hula_envs.cells import OUTSIDE_CODE, WINDOW_CODES
from hula_envs.world import World


def observation_space(world: World) -> spaces.Space[Any]:
    """``MultiDiscrete([rows, cols])`` for positions, a float32 ``Box`` for windows."""
    if world.observation == "position":
        return spaces.MultiDiscrete([world.rows, world.cols], dtype=np.int64)
    low = min(OUTSIDE_CODE, *WINDOW_CODES.values())
    high = max(WINDOW_CODES.values())
    return spaces.Box(low=low, high=high, shape=world.observation_shape, dtype=np.float32)
