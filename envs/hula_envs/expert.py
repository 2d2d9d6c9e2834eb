"""The scripted expert: one move along a shortest safe path to a goal, found once by BFS."""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import NDArray

from hula_envs.cells import DELTAS, FREE, GOAL


def neighbours(rows: int, cols: int) -> NDArray[np.int64]:
    """``[s, d]``: the state one move ``d`` away from state ``s``, ``-1`` beyond the map's edge."""
    r, c = np.divmod(np.arange(rows * cols, dtype=np.int64), cols)
    table = np.empty((rows * cols, len(DELTAS)), dtype=np.int64)
    for d, (dr, dc) in enumerate(DELTAS):
        nr, nc = r + dr, c + dc
        inside = (nr >= 0) & (nr < rows) & (nc >= 0) & (nc < cols)
        table[:, d] = np.where(inside, nr * cols + nc, -1)
    return table


def shortest_safe_moves(
    grid: NDArray[np.uint8], nbr: NDArray[np.int64] | None = None
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Breadth-first search from every goal over free cells, never through a trap.

    Returns ``(action, distance)`` indexed by state (``row * cols + col``). ``action`` is the move
    (0 up, 1 down, 2 left, 3 right; the first in that order on a tie) that shortens the safe
    distance by one, or ``-1`` where no safe path exists (and on goals, traps and obstacles).
    ``distance`` is the number of moves to the nearest goal, ``-1`` where none is reachable.
    ``nbr`` is :func:`neighbours` of the grid's shape, if the caller has it already.
    """
    rows, cols = (int(x) for x in grid.shape)
    kinds = grid.reshape(-1)
    if nbr is None:
        nbr = neighbours(rows, cols)
    free = kinds == FREE
    # Free neighbours only: the search never enters a goal, trap or obstacle.
    free_nbr = np.where((nbr >= 0) & free[np.maximum(nbr, 0)], nbr, -1).tolist()
    dist_list = [-1] * (rows * cols)
    queue = deque(np.flatnonzero(kinds == GOAL).tolist())
    for g in queue:
        dist_list[g] = 0
    # Plain lists: the search visits every cell once, so it is linear in the map's size.
    while queue:
        s = queue.popleft()
        d1 = dist_list[s] + 1
        for n in free_nbr[s]:
            if n >= 0 and dist_list[n] < 0:
                dist_list[n] = d1
                queue.append(n)
    dist = np.array(dist_list, dtype=np.int64)
    # A move shortens the distance by one only onto a free cell or a goal (traps and obstacles
    # have distance -1), and only from a free cell with a positive distance.
    nbr_dist = np.where(nbr >= 0, dist[np.maximum(nbr, 0)], -1)
    shortens = (nbr_dist == (dist - 1)[:, None]) & (dist > 0)[:, None]
    action = np.where(shortens.any(axis=1), shortens.argmax(axis=1), -1).astype(np.int64)
    return action, dist
