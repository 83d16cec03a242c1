"""Safe Interval Path Planning (Phillips & Likhachev, ICRA 2011) for operator attention.

A dangerous cell may only be crossed while an operator is free: the robot's whole stay over
a run of dangerous cells must fit in one *free interval*, a maximal stretch of time in which
fewer than p other robots are supervised. Safe cells are always passable and the robot may
wait in them; it never waits over a dangerous cell (that would hold an operator longer).
Each search state is a cell with the free interval it is in (a single one for safe cells),
reached as early as possible; that makes the search optimal in arrival time.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

from .grid import SQRT2, Cell, Grid

Interval = tuple[float, float]


def free_intervals(stays: Sequence[tuple[float, float]], operators: int, horizon: float = math.inf) -> list[Interval]:
    """The maximal intervals in [0, horizon) during which fewer than ``operators`` of ``stays`` run.

    Examples
    --------
    >>> free_intervals([(2.0, 4.0), (3.0, 6.0)], 1)
    [(0.0, 2.0), (6.0, inf)]
    >>> free_intervals([(2.0, 4.0), (3.0, 6.0)], 2)
    [(0.0, 3.0), (4.0, inf)]
    """
    if operators <= 0:
        return []
    events = sorted([(s, 1) for s, e in stays if e > s] + [(e, -1) for s, e in stays if e > s], key=lambda x: (x[0], x[1]))
    out: list[Interval] = []
    load, start = 0, 0.0
    for t, delta in events:
        if delta > 0 and load == operators - 1 and t > start:
            out.append((start, t))
        load += delta
        if delta < 0 and load == operators - 1:
            start = t
    out.append((start, horizon))
    return [(a, b) for a, b in out if b > a]


@dataclass(frozen=True)
class TimedPath:
    """A path through cell centres and the time the robot leaves each cell (after waiting)."""

    cells: tuple[Cell, ...]
    departures: tuple[float, ...]  # time leaving each cell; the last one is the arrival at the goal
    expansions: int

    @property
    def arrival(self) -> float:
        return self.departures[-1]


def sipp_path(
    grid: Grid,
    start: Cell,
    goal: Cell,
    free: Sequence[Interval],
    *,
    speed: float = 1.0,
    max_expansions: int = 2_000_000,
) -> TimedPath | None:
    """The earliest-arriving path from ``start`` to ``goal`` whose dangerous stretches fit in ``free``.

    Returns None when no such path exists (within ``max_expansions``).
    """
    free = [iv for iv in free if iv[1] > iv[0]]
    blocked, danger = grid.rows
    width, height = grid.width, grid.height
    moves = [(dx, dy, (SQRT2 if dx and dy else 1.0) / speed) for dx, dy in grid.moves()]
    gx, gy = goal
    octile = grid.connectivity == 8

    def h(x: int, y: int) -> float:
        dx, dy = abs(gx - x), abs(gy - y)
        if not octile:
            return (dx + dy) / speed
        return (max(dx, dy) - min(dx, dy) + SQRT2 * min(dx, dy)) / speed

    def interval_at(t: float) -> int:
        for k, (a, b) in enumerate(free):
            if a <= t < b:
                return k
        return -1

    # A state is a cell with its free interval (-1: a safe cell), packed into one integer
    # key (dict lookups on ints are much faster than on tuples): (y * width + x) * K + k + 1.
    K = len(free) + 1
    k0 = -1
    if danger[start[1]][start[0]]:
        k0 = interval_at(0.0)
        if k0 < 0:
            return None
    start_key = (start[1] * width + start[0]) * K + k0 + 1
    best = {start_key: 0.0}
    parent: dict[int, tuple[int, float]] = {}
    counter = itertools.count()
    queue = [(h(*start), next(counter), 0.0, start_key)]
    expansions = 0
    goal_cell = gy * width + gx
    while queue:
        _, _, arrival, key = heapq.heappop(queue)
        if arrival > best[key]:
            continue
        cell, k = divmod(key, K)
        k -= 1
        if cell == goal_cell:
            return _unwind(parent, key, arrival, expansions, width, K)
        expansions += 1
        if expansions > max_expansions:
            return None
        y, x = divmod(cell, width)
        end = free[k][1] if k >= 0 else 0.0
        for dx, dy, step in moves:
            nx, ny = x + dx, y + dy
            if nx < 0 or ny < 0 or nx >= width or ny >= height or blocked[ny][nx]:
                continue
            if dx and dy and (blocked[y][nx] or blocked[ny][x]):
                continue  # no corner cutting
            base = (ny * width + nx) * K
            at_goal = nx == gx and ny == gy
            if k >= 0:
                # No waiting over danger: leave now; the stay goes on, or ends halfway along the edge.
                if danger[ny][nx]:
                    if not (arrival + step < end or (at_goal and arrival + step <= end)):
                        continue
                    moves_to = ((arrival, base + k + 1),)
                elif arrival + step / 2 <= end:
                    moves_to = ((arrival, base),)
                else:
                    continue
            elif danger[ny][nx]:
                # Wait here as needed, then enter the danger halfway along the edge inside a free interval.
                moves_to = []
                for j, (a, b) in enumerate(free):
                    depart = arrival if arrival > a - step / 2 else a - step / 2
                    reach = depart + step
                    if depart + step / 2 < b and (reach < b or (at_goal and reach <= b)):
                        moves_to.append((depart, base + j + 1))
            else:
                moves_to = ((arrival, base),)
            for depart, nxt in moves_to:
                t = depart + step
                if t < best.get(nxt, math.inf) - 1e-12:
                    best[nxt] = t
                    parent[nxt] = (key, depart)
                    ddx, ddy = abs(gx - nx), abs(gy - ny)
                    hh = (ddx + ddy) / speed if not octile else (max(ddx, ddy) - min(ddx, ddy) + SQRT2 * min(ddx, ddy)) / speed
                    heapq.heappush(queue, (t + hh, next(counter), t, nxt))
    return None


def _unwind(parent: dict, key: int, arrival: float, expansions: int, width: int, K: int) -> TimedPath:
    def cell_of(k: int) -> Cell:
        y, x = divmod(k // K, width)
        return x, y

    cells, departures = [cell_of(key)], [arrival]
    while key in parent:
        key, depart = parent[key]
        cells.append(cell_of(key))
        departures.append(depart)
    return TimedPath(tuple(reversed(cells)), tuple(reversed(departures)), expansions)
