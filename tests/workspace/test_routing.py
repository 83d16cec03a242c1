"""The route-independent operator bound of a shared map (workspace/routing.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from attnplan.model import DEFAULT_ROBOT_RADIUS, Operator, RouteRequest, Scenario
from attnplan.planning.shared_map import replan_with_bodies
from attnplan.instances import random_scenario
from attnplan.workspace.grid import Zone, empty_grid, with_rectangles
from attnplan.workspace.routing import operator_load_bound


def test_a_band_every_robot_must_cross_is_shared_by_the_operators():
    # Three robots cross a band of 4 dangerous columns (x = 6..9) from x = 0 to x = 19: each
    # needs 4 s of an operator, cannot be over the band before 5.5 s, and needs 9.5 s after it.
    grid = with_rectangles(empty_grid(20, 3, 4), dangerous=[[6, 0, 9, 2]])
    robots = tuple(RouteRequest(f"r{y}", (0, y), (19, y)) for y in range(3))
    one = Scenario(1, 0.0, grid, robots, collisions=True)
    assert operator_load_bound(one) == pytest.approx(5.5 + 12.0 + 9.5)
    assert operator_load_bound(Scenario(3, 0.0, grid, robots, collisions=True)) == pytest.approx(5.5 + 4.0 + 9.5)
    # A zone asking for two operators doubles the work; a named team of two shares it.
    zoned = with_rectangles(empty_grid(20, 3, 4), dangerous=[[6, 0, 9, 2]], zones=[Zone(operators=2)])
    team = (Operator("ana"), Operator("bo"))
    assert operator_load_bound(Scenario(2, 0.0, zoned, robots, collisions=True, team=team)) == pytest.approx(5.5 + 12.0 + 9.5)


def test_a_way_around_costs_no_operator():
    grid = with_rectangles(empty_grid(12, 5, 8), dangerous=[[5, 0, 6, 3]])  # row 4 stays safe
    robots = (RouteRequest("a", (0, 0), (11, 0)),)
    assert operator_load_bound(Scenario(1, 0.0, grid, robots, collisions=True)) == 0.0


@pytest.mark.parametrize("seed", range(4))
def test_no_plan_beats_it(seed):
    scenario = random_scenario(6, 1, rng=np.random.default_rng(seed), width=12, height=12, dangerous_regions=3, collisions=True)
    bound = operator_load_bound(scenario)
    plan = replan_with_bodies(scenario, "none", radius=DEFAULT_ROBOT_RADIUS, time_limit=5)
    assert math.isfinite(bound) and plan.makespan >= bound - 1e-9


def discrete_optimum(grid, robots, operators: int) -> int:
    """The fewest synchronous unit steps (4-connected, no start or goal in danger) that bring
    every robot home, by breadth-first search over joint positions: no two robots in one cell,
    no swaps, no robot entering a cell occupied at the step's start, and at most ``operators``
    robots per step touching a dangerous cell or waiting in one. Such a plan, driven at unit
    speed between cell centres and watched for every step that needs it, is a plan of the
    continuous model (discs of radius sqrt(2)/4 stay at least 1 apart), so no lower bound of
    that model may exceed this."""
    starts = tuple(r.start for r in robots)
    goals = tuple(r.goal for r in robots)

    def moves(c):
        x, y = c
        out = [c]
        for nx, ny in ((x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)):
            if grid.inside((nx, ny)) and not grid.is_blocked((nx, ny)):
                out.append((nx, ny))
        return out

    import itertools

    frontier, seen, steps = [starts], {starts}, 0
    while frontier:
        if goals in seen:
            return steps
        steps += 1
        nxt = []
        for here in frontier:
            for there in itertools.product(*(moves(c) for c in here)):
                if len(set(there)) < len(there) or there in seen:
                    continue
                if any(b != a and b in here for a, b in zip(here, there)):
                    continue  # entering an occupied cell (following, or a swap)
                need = sum(1 for a, b in zip(here, there) if (a != b and (grid.is_dangerous(a) or grid.is_dangerous(b)))
                           or (a == b and grid.is_dangerous(a)))
                if need <= operators:
                    seen.add(there)
                    nxt.append(there)
        frontier = nxt
    raise AssertionError("unsolvable")


def test_the_operators_bound_binds_and_a_brute_force_plan_keeps_it():
    # Two robots cross one dangerous column with one operator: each is over it for 1 s, not
    # before 1.5 s, and needs 1.5 s after it, so no plan beats 1.5 + 2 + 1.5 = 5 s (the
    # travel bound says 4). In steps the best is 6 (the second waits two steps): 5 <= 6.
    grid = with_rectangles(empty_grid(5, 2, 4), dangerous=[[2, 0, 2, 1]])
    robots = (RouteRequest("a", (0, 0), (4, 0)), RouteRequest("b", (0, 1), (4, 1)))
    scenario = Scenario(1, 0.0, grid, robots, collisions=True)
    assert operator_load_bound(scenario) == pytest.approx(5.0)
    assert discrete_optimum(grid, robots, 1) == 6
    plan = replan_with_bodies(scenario, "joint", radius=DEFAULT_ROBOT_RADIUS, time_limit=5)
    assert plan.lower_bound == pytest.approx(5.0)  # the shared-map plan states the operators' bound
    assert plan.makespan >= 5.0 - 1e-9


@pytest.mark.parametrize("seed", range(6))
def test_no_brute_force_plan_beats_it_on_tiny_maps(seed):
    # A dangerous column (full, or with a gap: a way round) between the robots' sides, one
    # operator; starts and goals drawn on either side, so most robots must cross.
    rng = np.random.default_rng(seed)
    width, height, x0 = 5, 3, 2
    grid = with_rectangles(empty_grid(width, height, 4), dangerous=[[x0, 0, x0, height - 1 - seed % 2]])
    left = [(x, y) for x in range(x0) for y in range(height)]
    right = [(x, y) for x in range(x0 + 1, width) for y in range(height)]
    a, b = rng.permutation(len(left)), rng.permutation(len(right))
    robots = tuple(RouteRequest(f"r{k}", left[a[k]], right[b[k]]) if k < 2 else RouteRequest(f"r{k}", right[b[k]], left[a[k]])
                   for k in range(3))
    bound = operator_load_bound(Scenario(1, 0.0, grid, robots, collisions=True))
    optimum = discrete_optimum(grid, robots, 1)
    assert bound <= optimum + 1e-9
    if seed % 2 == 0:  # no way round: three crossings of 1 s each share the one operator
        assert bound >= 3.0 + 1.0 - 1e-9  # (plus the least head and tail, 0.5 each at least)
    else:
        assert bound == 0.0  # the gap costs no operator
