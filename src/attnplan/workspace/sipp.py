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
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..model import SQRT2, Cell
from .grid import Grid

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


@njit(cache=True)
def _search(blocked, danger, free_start, free_end, sx, sy, gx, gy, speed, connectivity, max_expansions):
    """The compiled SIPP search. A state is a cell with its free interval (-1: a safe cell),
    packed into one integer: (y * width + x) * K + k + 1 with K = intervals + 1."""
    height, width = blocked.shape
    count = free_start.shape[0]
    K = count + 1
    n = height * width * K
    best = np.full(n, np.inf)
    parent = np.full(n, -1, np.int64)
    departed = np.zeros(n)
    dxs = np.array([1, -1, 0, 0, 1, 1, -1, -1])
    dys = np.array([0, 0, 1, -1, 1, -1, 1, -1])
    moves = 4 if connectivity == 4 else 8
    k0 = -1
    if danger[sy, sx]:
        for j in range(count):
            if free_start[j] <= 0.0 < free_end[j]:
                k0 = j
                break
        if k0 < 0:
            return -1, best, parent, departed, 0
    start_key = (sy * width + sx) * K + k0 + 1
    best[start_key] = 0.0
    heap = [(0.0, 0, 0.0, start_key)]
    serial = 1
    expansions = 0
    goal_cell = gy * width + gx
    while heap:
        _, _, arrival, key = heapq.heappop(heap)
        if arrival > best[key]:
            continue
        cell = key // K
        k = key % K - 1
        if cell == goal_cell:
            return key, best, parent, departed, expansions
        expansions += 1
        if expansions > max_expansions:
            return -1, best, parent, departed, expansions
        y = cell // width
        x = cell % width
        end = free_end[k] if k >= 0 else 0.0
        for m in range(moves):
            nx, ny = x + dxs[m], y + dys[m]
            if nx < 0 or ny < 0 or nx >= width or ny >= height or blocked[ny, nx]:
                continue
            step = 1.0 / speed
            if m >= 4:
                if blocked[y, nx] or blocked[ny, x]:
                    continue  # no corner cutting
                step = SQRT2 / speed
            base = (ny * width + nx) * K
            at_goal = nx == gx and ny == gy
            ddx, ddy = abs(gx - nx), abs(gy - ny)
            h = (ddx + ddy) / speed if connectivity == 4 else (max(ddx, ddy) - min(ddx, ddy) + SQRT2 * min(ddx, ddy)) / speed
            for j in range(-1, count):
                # Which (departure, next interval) pairs this move allows.
                if k >= 0:
                    # No waiting over danger: leave now; the stay goes on or ends halfway along the edge.
                    if j != (k if danger[ny, nx] else -1):
                        continue
                    if danger[ny, nx]:
                        if not (arrival + step < end or (at_goal and arrival + step <= end)):
                            continue
                    elif arrival + step / 2 > end:
                        continue
                    depart = arrival
                elif danger[ny, nx]:
                    # Wait here as needed, then enter halfway along the edge inside interval j.
                    if j < 0:
                        continue
                    depart = max(arrival, free_start[j] - step / 2)
                    reach = depart + step
                    if not (depart + step / 2 < free_end[j] and (reach < free_end[j] or (at_goal and reach <= free_end[j]))):
                        continue
                else:
                    if j != -1:
                        continue
                    depart = arrival
                nxt = base + j + 1
                t = depart + step
                if t < best[nxt] - 1e-12:
                    best[nxt] = t
                    parent[nxt] = key
                    departed[nxt] = depart
                    heapq.heappush(heap, (t + h, serial, t, nxt))
                    serial += 1
    return -1, best, parent, departed, expansions


def sipp_path(
    grid: Grid,
    start: Cell,
    goal: Cell,
    free: Sequence[Interval],
    *,
    speed: float = 1.0,
    max_expansions: int = 5_000_000,
) -> TimedPath | None:
    """The earliest-arriving path from ``start`` to ``goal`` whose dangerous stretches fit in ``free``.

    Returns None when no such path exists (within ``max_expansions``).
    """
    free = [iv for iv in free if iv[1] > iv[0]]
    starts = np.array([a for a, _ in free], float)
    ends = np.array([b for _, b in free], float)
    key, best, parent, departed, expansions = _search(
        grid.blocked, grid.dangerous, starts, ends, start[0], start[1], goal[0], goal[1], float(speed),
        grid.connectivity, max_expansions,
    )
    if key < 0:
        return None
    K = len(free) + 1
    cells, departures = [], [float(best[key])]
    while key >= 0:
        y, x = divmod(int(key) // K, grid.width)
        cells.append((x, y))
        if parent[key] >= 0:
            departures.append(float(departed[key]))
        key = parent[key]
    return TimedPath(tuple(reversed(cells)), tuple(reversed(departures)), int(expansions))
