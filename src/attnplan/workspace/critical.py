"""Critical segments of a grid path: where the robot is over dangerous cells (PRIMER.md)."""

from __future__ import annotations

from ..model import Robot, RouteRequest
from .grid import Cell, Grid, step_length


def critical_segments(grid: Grid, path: list[Cell] | tuple[Cell, ...]) -> tuple[float, tuple[tuple[float, float], ...]]:
    """The path's length and its critical segments.

    A robot is over a cell while it is within the cell's square, so a run of dangerous
    cells k..k' is critical from halfway along the edge entering cell k to halfway along
    the edge leaving cell k' (clipped to [0, length]). On a diagonal edge the halfway
    point is the shared corner, where the robot passes from one cell to the next.

    Examples
    --------
    >>> import numpy as np
    >>> from attnplan.workspace.grid import empty_grid, with_rectangles
    >>> grid = with_rectangles(empty_grid(5, 1), dangerous=[[2, 0, 3, 0]])
    >>> critical_segments(grid, [(x, 0) for x in range(5)])
    (4.0, ((1.5, 3.5),))
    """
    at = [0.0]
    for a, b in zip(path, path[1:]):
        at.append(at[-1] + step_length(a, b))
    length = at[-1]
    segments = []
    k = 0
    while k < len(path):
        if not grid.is_dangerous(path[k]):
            k += 1
            continue
        end = k
        while end + 1 < len(path) and grid.is_dangerous(path[end + 1]):
            end += 1
        start = 0.0 if k == 0 else (at[k - 1] + at[k]) / 2
        finish = length if end == len(path) - 1 else (at[end] + at[end + 1]) / 2
        if finish > start:
            segments.append((start, finish))
        k = end + 1
    return length, tuple(segments)


def routed_robot(grid: Grid, request: RouteRequest, cells: list[Cell] | tuple[Cell, ...]) -> Robot:
    """The robot of ``request`` driving along ``cells`` (a legal path from its start to its goal).

    Its length and critical segments follow the half-edge rule of :func:`critical_segments`;
    name, speed, type and acceleration limits are the request's. Every planner that gives a
    workspace robot a route builds its :class:`~attnplan.model.Robot` here, so that all of
    them read the map the same way.
    """
    length, critical = critical_segments(grid, cells)
    return Robot(
        request.name, length, request.speed, critical, tuple(cells),
        acceleration=request.acceleration, deceleration=request.deceleration, type=request.type,
    )
