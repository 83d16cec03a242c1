"""A* on a grid with the octile heuristic and no corner cutting (compiled with numba)."""

from __future__ import annotations

import heapq

import numpy as np
from numba import njit

from ..model import SQRT2, Cell
from .grid import Grid


@njit(cache=True)
def _astar(blocked, connectivity, sx, sy, gx, gy):
    """Parents (flat index, -1 unreached) of an A* search from (sx, sy) to (gx, gy), and the cost."""
    height, width = blocked.shape
    n = height * width
    g = np.full(n, np.inf)
    parent = np.full(n, -1, np.int64)
    closed = np.zeros(n, np.bool_)
    start, goal = sy * width + sx, gy * width + gx
    g[start] = 0.0
    dxs = np.array([1, -1, 0, 0, 1, 1, -1, -1])
    dys = np.array([0, 0, 1, -1, 1, -1, 1, -1])
    moves = 4 if connectivity == 4 else 8
    # (f, tie-break, node): the counter keeps the heap from comparing equal f by node index
    # only, and prefers deeper nodes (larger g) among equal f, which expands fewer nodes.
    heap = [(0.0, 0.0, start)]
    while heap:
        _, _, node = heapq.heappop(heap)
        if closed[node]:
            continue
        closed[node] = True
        if node == goal:
            break
        x, y = node % width, node // width
        for k in range(moves):
            nx, ny = x + dxs[k], y + dys[k]
            if nx < 0 or ny < 0 or nx >= width or ny >= height or blocked[ny, nx]:
                continue
            step = 1.0
            if k >= 4:
                if blocked[y, nx] or blocked[ny, x]:
                    continue  # no corner cutting
                step = SQRT2
            nxt = ny * width + nx
            cost = g[node] + step
            if cost < g[nxt] - 1e-12:
                g[nxt] = cost
                parent[nxt] = node
                ddx, ddy = abs(gx - nx), abs(gy - ny)
                if connectivity == 4:
                    h = float(ddx + ddy)
                else:
                    h = max(ddx, ddy) - min(ddx, ddy) + SQRT2 * min(ddx, ddy)
                heapq.heappush(heap, (cost + h, -cost, nxt))
    return parent, g[goal]


def shortest_path(grid: Grid, start: Cell, goal: Cell) -> list[Cell] | None:
    """The shortest start-goal path through cell centres, or None when the goal is unreachable.

    Examples
    --------
    >>> from attnplan.workspace.grid import empty_grid
    >>> shortest_path(empty_grid(4, 3), (0, 1), (3, 1))
    [(0, 1), (1, 1), (2, 1), (3, 1)]
    """
    parent, cost = _astar(grid.blocked, grid.connectivity, start[0], start[1], goal[0], goal[1])
    if not np.isfinite(cost):
        return None
    width = grid.width
    node, path = goal[1] * width + goal[0], []
    start_index = start[1] * width + start[0]
    while node != start_index:
        path.append((int(node % width), int(node // width)))
        node = parent[node]
    path.append(start)
    return path[::-1]
