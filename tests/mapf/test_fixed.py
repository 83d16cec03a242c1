"""Fixed routes on a shared map: prioritized timing along the routes, then the plan graph."""

from __future__ import annotations

import math

import numpy as np
import pytest

from attnplan.check import check_collisions
from attnplan.errors import InfeasibleError
from attnplan.mapf.fixed import plan_fixed_routes
from attnplan.mapf.schedule import earliest_departures
from attnplan.mapf.tpg import policy_breakpoints, temporal_plan_graph
from attnplan.model import Policy, Robot
from attnplan.workspace.astar import shortest_path
from attnplan.workspace.grid import empty_grid, path_length, with_rectangles

R = math.sqrt(2) / 4


def _conflicts(paths):
    """An independent discrete check: vertex, swap, crossing diagonals, stay at the goal."""
    found = []
    steps = len(paths[0])
    assert all(len(p) == steps for p in paths)
    for t in range(steps):
        cells = [tuple(p[t]) for p in paths]
        if len(set(cells)) < len(cells):
            found.append(("vertex", t))
        if t + 1 < steps:
            for i in range(len(paths)):
                for j in range(i + 1, len(paths)):
                    a, b = paths[i][t : t + 2], paths[j][t : t + 2]
                    if tuple(a[0]) == tuple(b[1]) and tuple(a[1]) == tuple(b[0]) and a[0] != a[1]:
                        found.append(("swap", t))
                    diag = lambda m: m[0][0] != m[1][0] and m[0][1] != m[1][1]
                    block = lambda m: (min(m[0][0], m[1][0]), min(m[0][1], m[1][1]))
                    if diag(a) and diag(b) and block(a) == block(b):
                        found.append(("crossing", t))
    return found


def _timed_collisions(paths, speeds):
    graph = temporal_plan_graph(paths)
    departures = earliest_departures(graph, speeds)
    robots = [Robot(f"r{k}", path_length(route), speeds[k], (), route) for k, route in enumerate(graph.routes)]
    policies = [Policy(policy_breakpoints(route, departures[k], speeds[k])) for k, route in enumerate(graph.routes)]
    return check_collisions(robots, policies, R)


def test_crossing_routes_take_turns():
    a = [(0, 1), (1, 1), (2, 1)]
    b = [(1, 0), (1, 1), (1, 2)]
    paths = plan_fixed_routes([a, b], ["a", "b"])
    assert _conflicts(paths) == []
    assert [p[0] for p in paths] == [(0, 1), (1, 0)] and [p[-1] for p in paths] == [(2, 1), (1, 2)]
    assert len(paths[0]) == 4  # one of them waits a step
    assert _timed_collisions(paths, [1.0, 1.0]) == []


def test_a_goal_on_another_route_is_passed_before_arrival():
    # a parks at (2, 0), which b must cross: b goes first whatever the initial order.
    a = [(0, 0), (1, 0), (2, 0)]
    b = [(4, 0), (3, 0), (2, 0), (2, 1), (2, 2)]
    paths = plan_fixed_routes([a, b], ["a", "b"])
    assert _conflicts(paths) == []
    assert _timed_collisions(paths, [1.0, 1.0]) == []


def test_a_head_on_meeting_in_a_corridor_is_infeasible_and_named():
    a = [(x, 0) for x in range(5)]
    with pytest.raises(InfeasibleError, match="robot (a|b) cannot follow its route"):
        plan_fixed_routes([a, a[::-1]], ["a", "b"])


def test_shortest_routes_on_random_maps_are_kept_apart():
    """Whenever an order is found the paths are conflict-free, follow the routes, and time
    collision-free at mixed speeds; most random instances have one (the others have routes
    through each other's goals in both directions, which fixed routes cannot resolve)."""
    solved = 0
    for seed in range(12):
        solved += _random_instance(seed)
    assert solved >= 7


def _random_instance(seed: int) -> bool:
    rng = np.random.default_rng(seed)
    grid = with_rectangles(empty_grid(16, 16), obstacles=[tuple(int(v) for v in (x, y, x, y)) for x, y in rng.integers(0, 16, (25, 2))])
    free = [(x, y) for x in range(16) for y in range(16) if not grid.is_blocked((x, y))]
    picks = [free[k] for k in rng.permutation(len(free))]
    routes = []
    while len(routes) < 12:  # pairs that a path joins (a random wall may enclose a cell)
        start, goal = picks.pop(), picks.pop()
        route = shortest_path(grid, start, goal)
        if route is not None:
            routes.append(route)
    try:
        paths = plan_fixed_routes(routes, [f"r{k}" for k in range(12)])
    except InfeasibleError as exc:
        assert "is in its way" in str(exc) or "cannot follow" in str(exc)
        return False
    assert _conflicts(paths) == []
    for k, route in enumerate(routes):
        squeezed = [c for i, c in enumerate(paths[k]) if i == 0 or c != paths[k][i - 1]]
        assert squeezed == [tuple(c) for c in route]  # the route itself, only waits added
    speeds = [float(v) for v in rng.choice([0.5, 1.0, 2.0], 12)]
    assert _timed_collisions(paths, speeds) == []
    return True
