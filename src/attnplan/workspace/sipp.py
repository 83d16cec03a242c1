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

    # State: (x, y, interval index or -1 for a safe cell). Value: earliest arrival.
    k0 = -1
    if danger[start[1]][start[0]]:
        k0 = interval_at(0.0)
        if k0 < 0:
            return None
    start_state = (start[0], start[1], k0)
    best = {start_state: 0.0}
    parent: dict[tuple, tuple] = {}
    counter = itertools.count()
    queue = [(h(*start), next(counter), 0.0, start_state)]
    expansions = 0
    while queue:
        _, _, arrival, state = heapq.heappop(queue)
        if arrival > best.get(state, math.inf):
            continue
        x, y, k = state
        if x == gx and y == gy:
            return _unwind(parent, state, arrival, expansions)
        expansions += 1
        if expansions > max_expansions:
            return None
        here_dangerous = k >= 0
        for dx, dy, step in moves:
            nx, ny = x + dx, y + dy
            if nx < 0 or ny < 0 or nx >= width or ny >= height or blocked[ny][nx]:
                continue
            if dx and dy and (blocked[y][nx] or blocked[ny][x]):
                continue  # no corner cutting
            there_dangerous = danger[ny][nx]
            at_goal = nx == gx and ny == gy
            options: list[tuple[float, int]] = []  # (departure, interval of the next state)
            if here_dangerous:
                # No waiting: leave now; the stay goes on (or ends halfway along the edge).
                end = free[k][1]
                if there_dangerous:
                    if arrival + step < end or (at_goal and arrival + step <= end):
                        options.append((arrival, k))
                elif arrival + step / 2 <= end:
                    options.append((arrival, -1))
            elif there_dangerous:
                # Wait here as needed, then enter the danger halfway along the edge inside a free interval.
                for j, (a, b) in enumerate(free):
                    depart = max(arrival, a - step / 2)
                    enter, reach = depart + step / 2, depart + step
                    if enter < b and (reach < b or (at_goal and reach <= b)):
                        options.append((depart, j))
            else:
                options.append((arrival, -1))
            for depart, j in options:
                state_next = (nx, ny, j)
                t = depart + step
                if t < best.get(state_next, math.inf) - 1e-12:
                    best[state_next] = t
                    parent[state_next] = (state, depart)
                    heapq.heappush(queue, (t + h(nx, ny), next(counter), t, state_next))
    return None


def _unwind(parent: dict, state: tuple, arrival: float, expansions: int) -> TimedPath:
    cells, departures = [(state[0], state[1])], [arrival]
    while state in parent:
        state, depart = parent[state]
        cells.append((state[0], state[1]))
        departures.append(depart)
    return TimedPath(tuple(reversed(cells)), tuple(reversed(departures)), expansions)
