"""Critical segments of a grid path: where the robot is over dangerous cells (docs/glossary.md)."""

from __future__ import annotations

from ..model import Cell, Check, Need, Robot, RouteRequest
from .grid import Grid, step_length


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
    name, speed, type and acceleration limits are the request's. A run of dangerous cells is
    one critical segment, and it asks for what its zones ask (:class:`~.grid.Zone`): their
    skill (a region of dangerous cells has at most one, ``with_rectangles`` makes sure), the
    largest count among them, and a check wherever the robot leaves a zone with supervision
    (halfway along the edge out of its last cell: the segment's end, or inside the segment
    where the run goes on into another zone). A robot whose goal lies in such a zone is not
    checked there: it stops needing an operator on arrival. A robot whose start cell is
    dangerous is over it from t = 0, inside its first segment (which the half-edge rule
    starts at 0, its boundary): it ``starts_inside``, and needs its operators while it waits
    there before departing (docs/glossary.md). Its goal gets no such rule: a robot that has
    arrived is finished. Every planner that gives a
    workspace robot a route builds its :class:`~attnplan.model.Robot` here, so that all of
    them read the map the same way.

    Examples
    --------
    >>> from attnplan.model import Distribution
    >>> from attnplan.workspace.grid import Zone, empty_grid, with_rectangles
    >>> crane = Zone("crane", 2, Distribution("uniform", 1.0, 3.0))
    >>> grid = with_rectangles(empty_grid(6, 1), dangerous=[[1, 0, 2, 0], [3, 0, 3, 0]], zones=[crane, None])
    >>> robot = routed_robot(grid, RouteRequest("r1", (0, 0), (5, 0)), [(x, 0) for x in range(6)])
    >>> robot.critical, robot.needs, [c.position for c in robot.checks]
    (((0.5, 3.5),), (Need(skill='crane', operators=2),), [2.5])
    """
    path = tuple(cells)
    length, critical = critical_segments(grid, path)
    needs: list[Need] = []
    checks: list[Check] = []
    if grid.zone is not None and critical:
        at = [0.0]
        for a, b in zip(path, path[1:]):
            at.append(at[-1] + step_length(a, b))
        zones = [grid.zone_at(cell) for cell in path]
        last = len(path) - 1
        k = 0
        while k <= last:  # the runs of dangerous cells, in the order critical_segments found them
            if zones[k] is None:
                k += 1
                continue
            end = k
            while end < last and zones[end + 1] is not None:
                end += 1
            run = zones[k : end + 1]
            if not (0.0 if k == 0 else (at[k - 1] + at[k]) / 2) < (length if end == last else (at[end] + at[end + 1]) / 2):
                k = end + 1
                continue  # a one-cell path: no segment (critical_segments skips it too)
            skill = next((z.skill for z in run if z.skill is not None), None)
            needs.append(Need(skill, max(z.operators for z in run)))
            for j in range(k, min(end, last - 1) + 1):
                here, beyond = zones[j].supervision, zones[j + 1].supervision if zones[j + 1] is not None else None
                if here is not None and beyond != here:  # the robot leaves the zone with this check
                    checks.append(Check((at[j] + at[j + 1]) / 2, here))
            k = end + 1
        assert len(needs) == len(critical), "routed_robot reads runs as critical_segments does"
    return Robot(
        request.name, length, request.speed, critical, path,
        checks=tuple(checks), acceleration=request.acceleration, deceleration=request.deceleration,
        type=request.type, needs=() if all(n == Need() for n in needs) else tuple(needs),
        starts_inside=bool(critical) and grid.is_dangerous(path[0]),
    )
