"""The grid as the graph the discrete MAPF solvers search, and the plans they pass around.

The free cells of a :class:`~attnplan.workspace.grid.Grid` become vertices 0..n-1 with padded
neighbour lists (the legal moves, no corner cutting), so the compiled kernels of PIBT and
space-time A* work on plain integer arrays. A plan inside these modules is an array
(steps + 1, robots) of vertices (``configs`` / ``paths``); a robot's route is its column up to
its arrival. The distance tables are breadth-first searches from each goal (every move is one
step, and moves are symmetric).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..workspace.grid import Cell, Grid

UNREACHED = 1 << 30  # distance of a cell from which a goal cannot be reached


@dataclass(frozen=True, eq=False)
class Graph:
    """The free cells of a grid as vertices 0..n-1 with padded neighbour lists (legal moves)."""

    index: np.ndarray      # int32 (height, width): vertex of a cell, -1 when blocked
    xs: np.ndarray         # int32 (n,): cell x of each vertex
    ys: np.ndarray         # int32 (n,)
    neighbours: np.ndarray  # int32 (n, moves): vertices one legal move away, -1 padded
    degree: np.ndarray     # int32 (n,)

    def vertex(self, cell: Cell) -> int:
        return int(self.index[cell[1], cell[0]])

    def cell(self, vertex: int) -> Cell:
        return int(self.xs[vertex]), int(self.ys[vertex])


def grid_graph(grid: Grid) -> Graph:
    """The graph of ``grid``'s free cells; its moves are the grid's (4 or 8), diagonals without corner cutting."""
    free = ~grid.blocked
    index = np.full(grid.blocked.shape, -1, np.int32)
    ys, xs = np.nonzero(free)
    index[ys, xs] = np.arange(len(xs), dtype=np.int32)
    moves = grid.moves()
    neighbours = np.full((len(xs), len(moves)), -1, np.int32)
    degree = np.zeros(len(xs), np.int32)

    def free_at(x, y):
        inside = (x >= 0) & (y >= 0) & (x < grid.width) & (y < grid.height)
        out = np.zeros(len(x), bool)
        out[inside] = free[y[inside], x[inside]]
        return out

    rows = np.arange(len(xs))
    for dx, dy in moves:
        nx, ny = xs + dx, ys + dy
        legal = free_at(nx, ny)
        if dx and dy:  # no corner cutting: both side cells of a diagonal move must be free
            legal &= free_at(xs + dx, ys) & free_at(xs, ys + dy)
        at = rows[legal]
        neighbours[at, degree[at]] = index[ny[legal], nx[legal]]
        degree[at] += 1
    return Graph(index, xs.astype(np.int32), ys.astype(np.int32), neighbours, degree)


@njit(cache=True)
def distance_tables(neighbours, degree, goals):
    """Steps from every vertex to each goal (breadth-first search from the goal; moves are symmetric)."""
    n = neighbours.shape[0]
    dist = np.full((goals.size, n), UNREACHED, np.int32)
    queue = np.empty(n, np.int32)
    for a in range(goals.size):
        d = dist[a]
        d[goals[a]] = 0
        queue[0] = goals[a]
        head, tail = 0, 1
        while head < tail:
            v = queue[head]
            head += 1
            for k in range(degree[v]):
                u = neighbours[v, k]
                if d[u] == UNREACHED:
                    d[u] = d[v] + 1
                    queue[tail] = u
                    tail += 1
    return dist


def arrival_steps(paths: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Per robot the step after which it never leaves its goal again (0 if it starts there and stays)."""
    away = paths != goals[None, :]
    last_away = np.where(away.any(axis=0), paths.shape[0] - 1 - np.argmax(away[::-1], axis=0), -1)
    return last_away + 1


def padded(routes: list[np.ndarray], makespan: int) -> np.ndarray:
    """Paths (makespan + 1, robots): each route held at its end."""
    out = np.empty((makespan + 1, len(routes)), np.int32)
    for r, route in enumerate(routes):
        out[: route.size, r] = route
        out[route.size:, r] = route[-1]
    return out
