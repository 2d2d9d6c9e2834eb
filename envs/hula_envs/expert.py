"""The scripted expert: one move along a shortest safe path to a goal, found once by BFS."""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import NDArray

from hula_envs.cells import DELTAS, FREE, GOAL


def shortest_safe_moves(grid: NDArray[np.uint8]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Breadth-first search from every goal over free cells, never through a trap.

    Returns ``(action, distance)`` indexed by state (``row * cols + col``). ``action`` is the move
    (0 up, 1 down, 2 left, 3 right; the first in that order on a tie) that shortens the safe
    distance by one, or ``-1`` where no safe path exists (and on goals, traps and obstacles).
    ``distance`` is the number of moves to the nearest goal, ``-1`` where none is reachable.
    """
    rows, cols = grid.shape
    dist = np.full(rows * cols, -1, dtype=np.int64)
    queue: deque[tuple[int, int]] = deque()
    for r, c in zip(*np.nonzero(grid == GOAL), strict=True):
        dist[r * cols + c] = 0
        queue.append((int(r), int(c)))
    while queue:
        r, c = queue.popleft()
        for dr, dc in DELTAS:
            nr, nc = r + dr, c + dc
            if 0 <= nr < rows and 0 <= nc < cols and grid[nr, nc] == FREE:
                n = nr * cols + nc
                if dist[n] < 0:
                    dist[n] = dist[r * cols + c] + 1
                    queue.append((nr, nc))
    action = np.full(rows * cols, -1, dtype=np.int64)
    for r, c in zip(*np.nonzero(grid == FREE), strict=True):
        s = r * cols + c
        if dist[s] <= 0:
            continue
        for d, (dr, dc) in enumerate(DELTAS):
            nr, nc = r + dr, c + dc
            inside = 0 <= nr < rows and 0 <= nc < cols
            if inside and grid[nr, nc] in (FREE, GOAL) and dist[nr * cols + nc] == dist[s] - 1:
                action[s] = d
                break
    return action, dist
