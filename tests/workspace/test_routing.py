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
