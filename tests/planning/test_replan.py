"""SIPP against hand-worked cases and an independent timing check; joint re-planning."""

from __future__ import annotations

import math

import numpy as np
import pytest
from reference import brute_force_makespan

from attnplan.check import check_plan
from attnplan.planning.planner import solve
from attnplan.planning.replan import replan
from attnplan.workspace.astar import shortest_path
from attnplan.instances import random_scenario
from attnplan.workspace.grid import empty_grid, path_length, step_length, with_rectangles
from attnplan.workspace.timed_astar import time_augmented_astar
from attnplan.workspace.routing import shortest_routes
from attnplan.workspace.sipp import free_intervals, sipp_path


def danger_stays(grid, timed):
    """Independently: the time intervals the robot spends over dangerous cells."""
    cells, dep = timed.cells, timed.departures
    arrive = [0.0] + [dep[k] + (math.sqrt(2) if cells[k][0] != cells[k + 1][0] and cells[k][1] != cells[k + 1][1] else 1.0) for k in range(len(cells) - 1)]
    stays, current = [], None
    for k, cell in enumerate(cells):
        if grid.is_dangerous(cell):
            enter = 0.0 if k == 0 else (dep[k - 1] + arrive[k]) / 2
            leave = arrive[k] if k == len(cells) - 1 else (dep[k] + arrive[k + 1]) / 2
            current = (current[0], leave) if current else (enter, leave)
        elif current:
            stays.append(current)
            current = None
    if current:
        stays.append(current)
    return stays


def test_free_sipp_is_a_star():
    grid = with_rectangles(empty_grid(12, 8), obstacles=[[5, 0, 5, 5]], dangerous=[[8, 0, 9, 7]])
    timed = sipp_path(grid, (0, 0), (11, 7), [(0.0, math.inf)])
    assert timed.arrival == pytest.approx(path_length(shortest_path(grid, (0, 0), (11, 7))))


def test_sipp_waits_at_the_boundary_for_a_free_operator():
    # A 1-wide corridor whose cells 3..4 are dangerous; the operator is busy until t = 10.
    grid = with_rectangles(empty_grid(8, 1, 4), dangerous=[[3, 0, 4, 0]])
    timed = sipp_path(grid, (0, 0), (7, 0), [(10.0, math.inf)])
    # The robot waits in cell 2 until 9.5, enters the danger halfway along the edge at 10.
    assert timed.cells == tuple((x, 0) for x in range(8))
    assert timed.departures[2] == pytest.approx(9.5)
    assert timed.arrival == pytest.approx(9.5 + 5)
    assert danger_stays(grid, timed) == [pytest.approx((10.0, 12.0))]


def test_sipp_detours_when_waiting_costs_more():
    # Danger blocks the straight row; a detour around it costs a few cells, waiting 50 s.
    grid = with_rectangles(empty_grid(9, 5), dangerous=[[4, 0, 4, 2]])
    timed = sipp_path(grid, (0, 1), (8, 1), [(50.0, math.inf)])
    assert not any(grid.is_dangerous(c) for c in timed.cells)
    assert timed.arrival < 20


def test_sipp_stays_fit_in_the_free_intervals():
    """Every random scenario has a route (the last free interval never ends), so none may be
    missing; the route is a legal timed path, no faster than the shortest path, that never
    waits over danger and fits each of its stays in one free interval. These 30 cross
    danger in 12 scenarios with 14 stays: require enough of them for the test to mean something."""
    rng = np.random.default_rng(5)
    crossing, stays = 0, 0
    for _ in range(30):
        scenario = random_scenario(1, 1, rng=rng, width=20, height=20)
        grid, request = scenario.grid, scenario.robots[0]
        busy = sorted(rng.uniform(0, 40, (3, 2)).tolist())
        free = free_intervals([(min(a, b), max(a, b)) for a, b in busy], 1)
        assert free[-1][1] == math.inf
        timed = sipp_path(grid, request.start, request.goal, free)
        assert timed is not None, (request, free)
        cells, dep = timed.cells, timed.departures
        assert cells[0] == request.start and cells[-1] == request.goal and len(dep) == len(cells)
        assert all(grid.step_allowed(a, b) for a, b in zip(cells, cells[1:]))
        arrive = [0.0] + [dep[k] + step_length(cells[k], cells[k + 1]) for k in range(len(cells) - 1)]
        assert all(dep[k] >= arrive[k] - 1e-9 for k in range(len(cells)))  # waits are never negative
        assert all(dep[k] == pytest.approx(arrive[k], abs=1e-9) for k in range(len(cells)) if grid.is_dangerous(cells[k]))
        assert timed.arrival >= path_length(shortest_path(grid, request.start, request.goal)) - 1e-9
        found = danger_stays(grid, timed)
        crossing += bool(found)
        stays += len(found)
        for enter, leave in found:
            assert any(a - 1e-9 <= enter and leave <= b + 1e-9 for a, b in free), (enter, leave, free)
    assert crossing >= 9 and stays >= 10, (crossing, stays)


def finish_from_policies(plan) -> float:
    """Independently: the first time every robot is at the end of its path."""
    return max(next(t for t, x in policy.breakpoints if x >= robot.length - 1e-9) for robot, policy in zip(plan.robots, plan.policies, strict=True))


def reference_optimum(plan) -> float:
    """The brute-force optimum for the plan's own routes (tests/support/reference.py)."""
    return brute_force_makespan([(r.length, r.speed, list(r.critical)) for r in plan.robots], plan.operators, plan.switch_time)


def route_bound(scenario) -> float:
    """No route beats the shortest path: the longest shortest-path time bounds every plan."""
    return max(path_length(shortest_path(scenario.grid, r.start, r.goal)) / r.speed for r in scenario.robots)


@pytest.mark.parametrize("seed", range(6))
def test_joint_is_valid_and_never_worse_than_none(seed):
    rng = np.random.default_rng(seed)
    scenario = random_scenario(int(rng.integers(2, 5)), 1, rng=rng, width=24, height=24, collisions=False)
    none = replan(scenario, "none", solver="auto", time_limit=5)
    joint = replan(scenario, "joint", solver="auto", time_limit=5)
    assert check_plan(scenario, none) == [] and check_plan(scenario, joint) == []
    for plan in (none, joint):
        assert plan.makespan == pytest.approx(finish_from_policies(plan), abs=1e-9)
        # The scheduler works on millisecond-rounded data: within rounding of the real optimum.
        assert plan.makespan == pytest.approx(reference_optimum(plan), abs=1e-2)
        assert plan.makespan >= route_bound(scenario) - 1e-9
    assert joint.makespan <= none.makespan + 1e-9
    assert joint.stats["makespan_without_replanning"] == pytest.approx(none.makespan)
    assert joint.stats["time_saved"] == pytest.approx(none.makespan - joint.makespan, abs=1e-5)
    replanned = {r.name: r.path != before.path for r, before in zip(joint.robots, none.robots, strict=True)}
    assert {name: robot["replanned"] for name, robot in joint.stats["robots"].items()} == replanned


def test_joint_saves_time_on_the_seeded_scenarios():
    """Seeds 0..5 above: joint re-routes and is strictly better on 4 of them (hand-run once);
    a joint mode that only ever returned the shortest routes would pass the test above."""
    better = 0
    for seed in range(6):
        rng = np.random.default_rng(seed)
        scenario = random_scenario(int(rng.integers(2, 5)), 1, rng=rng, width=24, height=24, collisions=False)
        none = replan(scenario, "none", solver="auto", time_limit=5)
        joint = replan(scenario, "joint", solver="auto", time_limit=5)
        better += joint.makespan < none.makespan - 1e-3
    assert better >= 3


@pytest.mark.parametrize("mode", ["paper", "sipp"])
def test_algorithm4_modes_are_valid_and_keep_only_improvements(mode):
    rng = np.random.default_rng(11)
    scenario = random_scenario(4, 1, rng=rng, width=24, height=24, collisions=False)
    plan = replan(scenario, mode, solver="auto", time_limit=8, samples=3000)
    assert check_plan(scenario, plan) == []
    assert plan.stats["replan"] == mode
    assert plan.makespan == pytest.approx(finish_from_policies(plan), abs=1e-9)
    assert plan.makespan >= reference_optimum(plan) - 1e-6
    assert plan.makespan >= route_bound(scenario) - 1e-9
    # Without re-planning, independently: the judge (RRT* for paper, the scheduler for sipp)
    # on the shortest routes.
    shortest = shortest_routes(scenario)
    if mode == "paper":
        assert plan.solver == "rrt"
        before = solve(shortest, "rrt", time_limit=math.inf, seed=0, samples=3000)
    else:
        before = solve(shortest, "auto", time_limit=8)
        assert before.makespan == pytest.approx(reference_optimum(before), abs=1e-2)
    assert plan.stats["makespan_without_replanning"] == pytest.approx(before.makespan, abs=1e-6)
    assert plan.makespan <= before.makespan + 1e-9


def test_time_augmented_astar_avoids_danger_only_when_unsupervised():
    grid = with_rectangles(empty_grid(9, 5), dangerous=[[4, 0, 4, 2]])
    straight, _ = time_augmented_astar(grid, (0, 1), (8, 1), [])
    assert any(grid.is_dangerous(c) for c in straight)
    around, _ = time_augmented_astar(grid, (0, 1), (8, 1), [(0.0, 100.0)])
    assert not any(grid.is_dangerous(c) for c in around)
    assert path_length(around) > path_length(straight)


def test_robots_with_bodies_are_refused_here_and_planned_kept_apart_elsewhere():
    from dataclasses import replace

    from attnplan.errors import InputError

    scenario = random_scenario(2, 1, rng=np.random.default_rng(0), width=12, height=12)
    assert scenario.collisions  # the default
    with pytest.raises(InputError, match="robots have bodies .*replan_with_bodies, or set collisions: false"):
        replan(scenario, "none")
    assert check_plan(scenario, replan(replace(scenario, collisions=False), "none")) != []  # no bodies: not a plan for it
