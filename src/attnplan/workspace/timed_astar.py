"""The paper's ``replan``: a time-augmented A* with no wait action (single robot, as written).

The outer loop that calls it (Algorithm 4) is in :mod:`attnplan.planning.paper`.
"""

from __future__ import annotations

import heapq
import itertools
import math

from ..model import SQRT2, Cell
from .grid import Grid

Interval = tuple[float, float]


def time_augmented_astar(grid: Grid, start: Cell, goal: Cell, unsupervised: list[Interval], *, speed: float = 1.0) -> tuple[list[Cell] | None, int]:
    """The paper's ``replan``: A* whose nodes carry their arrival time; a dangerous neighbour
    reached at a time inside ``unsupervised`` is treated as an obstacle. No waiting.

    Returns the path (None if none) and the number of expansions. Only arrival times at cell
    centres are tested, as in the paper, so a stay may still overlap ``unsupervised``.
    """

    blocked, danger = grid.rows
    width, height = grid.width, grid.height
    moves = [(dx, dy, (SQRT2 if dx and dy else 1.0) / speed) for dx, dy in grid.moves()]
    octile = grid.connectivity == 8

    def h(cell: Cell) -> float:
        dx, dy = abs(goal[0] - cell[0]), abs(goal[1] - cell[1])
        return (max(dx, dy) - min(dx, dy) + SQRT2 * min(dx, dy)) / speed if octile else (dx + dy) / speed

    best = {start: 0.0}
    parent: dict[Cell, Cell] = {}
    counter = itertools.count()
    queue = [(h(start), next(counter), 0.0, start)]
    expansions = 0
    while queue:
        _, _, t, cell = heapq.heappop(queue)
        if t > best[cell]:
            continue
        if cell == goal:
            path = [cell]
            while path[-1] in parent:
                path.append(parent[path[-1]])
            return path[::-1], expansions
        expansions += 1
        x, y = cell
        for dx, dy, step in moves:
            nx, ny = x + dx, y + dy
            if nx < 0 or ny < 0 or nx >= width or ny >= height or blocked[ny][nx]:
                continue
            if dx and dy and (blocked[y][nx] or blocked[ny][x]):
                continue  # no corner cutting
            arrive = t + step
            if danger[ny][nx] and any(a <= arrive <= b for a, b in unsupervised):
                continue
            nxt = (nx, ny)
            if arrive < best.get(nxt, math.inf) - 1e-12:
                best[nxt] = arrive
                parent[nxt] = cell
                heapq.heappush(queue, (arrive + h(nxt), next(counter), arrive, nxt))
    return None, expansions
