"""Shortest 8-connected paths over a map's flyable cells: what the waypoint baselines and the
planners fly between their targets (one BFS from each cell, cached per grid)."""

from __future__ import annotations

from collections import deque
from functools import lru_cache

import numpy as np

from ..problem.dynamics import N_ACTIONS, neighbour_table

__all__ = ["routing"]


@lru_cache(maxsize=32)
def _routing(grid_bytes: bytes, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """All-pairs shortest 8-connected paths over the flyable cells, by one BFS from each cell.

    Returns ``distance`` (N, N) in moves (-1 when unreachable) and ``first_move`` (N, N): the
    action that starts a shortest path from the row cell to the column cell (-1 when none).
    """
    grid = np.frombuffer(grid_bytes, dtype=bool).reshape(shape)
    neighbours = neighbour_table(grid)
    n = grid.size
    distance = np.full((n, n), -1, dtype=np.int64)
    first_move = np.full((n, n), -1, dtype=np.int64)
    for source in np.flatnonzero(grid.reshape(-1)):
        distance[source, source] = 0
        queue = deque()
        for action in range(N_ACTIONS):
            cell = neighbours[source, action]
            if cell >= 0 and distance[source, cell] < 0:
                distance[source, cell] = 1
                first_move[source, cell] = action
                queue.append(cell)
        while queue:
            cell = queue.popleft()
            for action in range(N_ACTIONS):
                nxt = neighbours[cell, action]
                if nxt >= 0 and distance[source, nxt] < 0:
                    distance[source, nxt] = distance[source, cell] + 1
                    first_move[source, nxt] = first_move[source, cell]
                    queue.append(nxt)
    return distance, first_move


def routing(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cached :func:`_routing` for a flyable mask."""
    grid = np.ascontiguousarray(grid, dtype=bool)
    return _routing(grid.tobytes(), grid.shape)
