"""Routes for a scenario's robots, turning it into a scheduling problem."""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from ..errors import InfeasibleError
from ..model import Problem, Robot, RouteRequest, Scenario
from .astar import shortest_path
from .critical import routed_robot
from .grid import Grid


def route(scenario: Scenario, request: RouteRequest) -> Robot:
    """The robot driving ``request``'s shortest path (:func:`~.critical.routed_robot`), with
    the needs and checks of the zones it crosses.

    Raises
    ------
    InfeasibleError
        When no path joins the start and the goal, or when the path crosses a zone that too
        few operators can watch a robot of this type in (its skill and the type's together).
    """
    path = shortest_path(scenario.grid, request.start, request.goal)
    if path is None:
        raise InfeasibleError(
            f"infeasible: robot {request.name} has no route from {list(request.start)} to {list(request.goal)} "
            "(blocked cells cut them apart)"
        )
    robot = routed_robot(scenario.grid, request, path)
    _watchable(scenario, robot)
    return robot


def _watchable(scenario: Scenario, robot: Robot) -> None:
    """Refuse a route through a zone whose skill, with the robot's type, too few named operators
    have (io checks each alone; only a route says which robot meets which zone)."""
    if not scenario.team or robot.type is None:
        return
    for k, (s, f) in enumerate(robot.critical):
        skills, count = robot.skills_for(k), robot.need(k).operators
        able = [o.name for o in scenario.team if o.can_watch(skills)]
        if len(able) < count:
            who = f"only {len(able)} can ({', '.join(able)})" if able else "no operator has them all"
            raise InfeasibleError(
                f"infeasible: robot {robot.name} (type {robot.type}) crosses a dangerous zone between {s:g} and {f:g} along its "
                f"route that needs {count} operator(s) with the skill(s) {', '.join(sorted(skills))}; {who}"
            )


def shortest_routes(scenario: Scenario) -> Problem:
    """Every robot on its shortest path (``--replan none``): robots will wait for operators."""
    robots = tuple(route(scenario, r) if isinstance(r, RouteRequest) else r for r in scenario.robots)
    return Problem(scenario.operators, robots, scenario.switch_time, team=scenario.team)


def _move_graphs(grid: Grid) -> tuple[csr_matrix, csr_matrix]:
    """The grid's legal moves as two weighted graphs: by length, and by operator time (half
    of each edge belongs to each of its cells, as in critical_segments, times the count of
    each dangerous cell's zone)."""
    h, w = grid.height, grid.width
    counts = np.zeros((h, w))
    counts[grid.dangerous] = 1.0
    if grid.zone is not None:
        for z, zone in enumerate(grid.zones, start=1):
            counts[grid.zone == z] = zone.operators
    ys, xs = np.nonzero(~grid.blocked)
    rows, cols, lengths, work = [], [], [], []
    for dx, dy in grid.moves():
        nx, ny = xs + dx, ys + dy
        ok = (nx >= 0) & (nx < w) & (ny >= 0) & (ny < h)
        ok[ok] &= ~grid.blocked[ny[ok], nx[ok]]
        if dx and dy:  # no corner cutting past blocked cells
            ok[ok] &= ~grid.blocked[ys[ok], nx[ok]] & ~grid.blocked[ny[ok], xs[ok]]
        step = math.hypot(dx, dy)
        rows.append(ys[ok] * w + xs[ok])
        cols.append(ny[ok] * w + nx[ok])
        lengths.append(np.full(int(ok.sum()), step))
        work.append(step / 2 * (counts[ys[ok], xs[ok]] + counts[ny[ok], nx[ok]]))
    index = (np.concatenate(rows), np.concatenate(cols))
    shape = (h * w, h * w)
    return csr_matrix((np.concatenate(lengths), index), shape=shape), csr_matrix((np.concatenate(work), index), shape=shape)


def operator_load_bound(scenario: Scenario) -> float:
    """A bound no plan of the scenario beats, whatever the routes: the operators' work, shared.

    Per robot, W = the least operator time any route from its start to its goal needs (time
    over dangerous cells at full speed, times each zone's count; checks, waits and limits only
    add to it), which cannot start before the robot can first be over a dangerous cell (head)
    and must end at least the shortest way from danger to its goal (tail) before it arrives.
    All of it lies within [least head, makespan - least tail] and at most p operators work at
    once, so makespan >= least head + sum W / p + least tail (over robots with W > 0).
    Fixed-trajectory robots count with their own segments."""
    requests = [r for r in scenario.robots if isinstance(r, RouteRequest)]
    work, heads, tails = [], [], []
    if requests:
        grid = scenario.grid
        w = grid.width
        lengths, operator_time = _move_graphs(grid)
        ends = sorted({c for r in requests for c in (r.start, r.goal)})
        row = {c: k for k, c in enumerate(ends)}
        indices = [y * w + x for x, y in ends]
        need = dijkstra(operator_time, indices=indices)
        far = dijkstra(lengths, indices=indices)
        danger = grid.dangerous.ravel()
        # Over a dangerous cell from halfway along the edge into it: at most half a diagonal
        # (half a side on a 4-connected grid).
        half = 0.5 if grid.connectivity == 4 else math.sqrt(2) / 2
        near = np.maximum(0.0, (far[:, danger].min(axis=1) if danger.any() else np.full(len(ends), np.inf)) - half)
        for r in requests:
            x, y = r.goal
            spent = float(need[row[r.start], y * w + x]) / r.speed
            if spent > 0:
                work.append(spent)
                start_cell = r.start
                heads.append(0.0 if grid.is_dangerous(start_cell) else float(near[row[r.start]]) / r.speed)
                tails.append(0.0 if grid.is_dangerous(r.goal) else float(near[row[r.goal]]) / r.speed)
    for robot in scenario.robots:
        if isinstance(robot, Robot) and robot.critical:
            work.append(sum((f - s) / robot.speed * robot.need(k).operators for k, (s, f) in enumerate(robot.critical)))
            heads.append(robot.critical[0][0] / robot.speed)
            tails.append((robot.length - robot.critical[-1][1]) / robot.speed)
    if not work:
        return 0.0
    operators = len(scenario.team) if scenario.team else scenario.operators
    if operators == 0:
        return math.inf
    return min(heads) + sum(work) / operators + min(tails)
