"""Robots sharing a map: shortest routes kept apart and attended, checked with collisions."""

from __future__ import annotations


import numpy as np
import pytest

from attnplan.check import check_collisions, check_plan
from attnplan.errors import InfeasibleError, NoPlanFoundError
from attnplan.model import RouteRequest, Scenario
from attnplan.planning.shared_map import DEFAULT_RADIUS, plan_shared_map
from attnplan.planning.replan import replan
from attnplan.instances import random_scenario
from attnplan.workspace.grid import empty_grid, with_rectangles


def test_two_robots_crossing_a_dangerous_column_with_one_operator():
    grid = with_rectangles(empty_grid(5, 5), dangerous=[(2, 0, 2, 4)])
    scenario = Scenario(1, 0.0, grid, (RouteRequest("a", (0, 2), (4, 2)), RouteRequest("b", (2, 0), (2, 4))))
    plan = plan_shared_map(scenario)
    assert check_plan(scenario, plan) == []
    assert check_collisions(list(plan.robots), list(plan.policies), DEFAULT_RADIUS) == []
    # They cross at (2, 2): one goes first, and the one operator watches them one at a time.
    assert plan.makespan > 4.0
    assert len(plan.attention) == 2


@pytest.mark.slow
def test_fixed_routes_that_block_each_other_are_refused_with_the_pair_named():
    # The demo scenario: r1's shortest route runs through r7's goal, and r7's through r1's
    # parking place, so no timing of these routes keeps them apart (re-routing must help).
    from dataclasses import replace

    scenario = random_scenario(8, 2, rng=np.random.default_rng(4), width=40, height=40)
    paper_style = replan(replace(scenario, collisions=False), "none")  # the paper's robots, without bodies
    assert check_collisions(list(paper_style.robots), list(paper_style.policies), DEFAULT_RADIUS)  # today's plans collide
    with pytest.raises(InfeasibleError, match=r"robot r\d cannot follow its route .*robot r\d is in its way"):
        plan_shared_map(scenario)


@pytest.mark.slow
def test_random_scenarios_are_planned_validly_or_refused_by_name():
    planned = 0
    for seed in range(10):
        scenario = random_scenario(10, 2, rng=np.random.default_rng(seed), width=24, height=24)
        try:
            plan = plan_shared_map(scenario)
        except (InfeasibleError, NoPlanFoundError) as exc:
            assert "robot" in str(exc) or "operator" in str(exc)
            continue
        planned += 1
        assert check_plan(scenario, plan) == []
        assert check_collisions(list(plan.robots), list(plan.policies), DEFAULT_RADIUS) == []
    assert planned >= 6


@pytest.mark.slow
@pytest.mark.parametrize("switch_time", [0.0, 1.5])
def test_one_operator_with_a_switch_time_is_ordered_along_the_steps(switch_time):
    """With the operators' order read from the discrete steps there is no attention deadlock:
    every instance whose routes can be kept apart gets a valid plan."""
    from dataclasses import replace

    planned = 0
    for seed in range(10):
        scenario = replace(random_scenario(8, 1, rng=np.random.default_rng(seed), width=20, height=20), switch_time=switch_time)
        try:
            plan = plan_shared_map(scenario)
        except InfeasibleError as exc:
            assert "cannot follow its route" in str(exc)
            continue
        planned += 1
        assert check_plan(scenario, plan) == [], [str(v) for v in check_plan(scenario, plan)][:3]
        assert check_collisions(list(plan.robots), list(plan.policies), DEFAULT_RADIUS) == []
    assert planned >= 7


@pytest.mark.slow
def test_a_discrete_solution_is_attended_reordered_or_repaired():
    """A discrete solution planned without the operators (here: fixed routes, no operator
    limit) is still turned into a valid plan: its routes re-timed with the operators."""
    from attnplan.mapf.fixed import plan_fixed_routes
    from attnplan.workspace.routing import route

    planned = 0
    for seed in range(8):
        scenario = random_scenario(8, 1, rng=np.random.default_rng(seed), width=20, height=20)
        routes = [route(scenario, r).path for r in scenario.robots]
        try:
            discrete = plan_fixed_routes(routes, [r.name for r in scenario.robots])
        except InfeasibleError:
            continue
        plan = plan_shared_map(scenario, discrete=discrete)
        planned += 1
        assert check_plan(scenario, plan) == []
        assert check_collisions(list(plan.robots), list(plan.policies), DEFAULT_RADIUS) == []
        assert [r.path for r in plan.robots] == [tuple(map(tuple, r)) for r in routes]
    assert planned >= 5


@pytest.mark.slow
def test_every_replan_mode_keeps_robots_apart_and_joint_is_never_worse_than_none():
    from attnplan.planning.shared_map import replan_with_bodies

    compared = 0
    for seed in range(4):
        scenario = random_scenario(6, 1, rng=np.random.default_rng(seed), width=20, height=20)
        plans = {}
        for mode in ("none", "sipp", "joint"):
            try:
                plans[mode] = replan_with_bodies(scenario, mode, time_limit=3.0)
            except (InfeasibleError, NoPlanFoundError):
                continue
            plan = plans[mode]
            assert check_plan(scenario, plan) == []
            assert check_collisions(list(plan.robots), list(plan.policies), DEFAULT_RADIUS) == []
            assert plan.stats["replan"] == mode and plan.robot_radius == DEFAULT_RADIUS
        if "none" in plans and "joint" in plans:
            compared += 1
            assert plans["joint"].makespan <= plans["none"].makespan + 1e-9
    assert compared >= 3


@pytest.mark.slow
def test_joint_routes_crowds_round_the_danger_with_the_operators_capped():
    """20 robots, a dangerous band across the map and one operator: joint's MAPF candidate
    (repaired for the operator) gives a checked plan, never worse than the shortest routes."""
    from attnplan.planning.shared_map import replan_with_bodies

    rng = np.random.default_rng(7)
    grid = with_rectangles(empty_grid(14, 14), obstacles=[[4, 4, 5, 9]], dangerous=[[6, 2, 9, 11]])
    free = [(x, y) for x in range(14) for y in range(14) if not grid.is_blocked((x, y))]
    # Starts outside the band: robots parked in it are watched from t = 0, and more than
    # one of them could not be (docs/glossary.md).
    safe = [c for c in free if not grid.is_dangerous(c)]
    starts = [safe[k] for k in rng.permutation(len(safe))[:20]]
    rest = [c for c in free if c not in starts]
    goals = [rest[k] for k in rng.permutation(len(rest))[:20]]
    robots = tuple(RouteRequest(f"r{k}", a, b) for k, (a, b) in enumerate(zip(starts, goals)))
    scenario = Scenario(1, 0.0, grid, robots, collisions=True)
    plan = replan_with_bodies(scenario, "joint", time_limit=8.0)
    assert plan.stats["routes"] in ("mapf", "mapf-4", "shortest", "joint")
    assert plan.attention and {a.operator for a in plan.attention} == {0}  # the band is crossed, watched by the one operator
    assert check_plan(scenario, plan) == []
    assert check_collisions(list(plan.robots), list(plan.policies), DEFAULT_RADIUS) == []
    try:
        base = plan_shared_map(scenario, time_limit=8.0)
    except (InfeasibleError, NoPlanFoundError):
        return
    assert plan.makespan <= base.makespan + 1e-9


@pytest.mark.slow
def test_random_scenarios_with_named_operators_on_shifts_plan_like_identical_ones():
    """The same random missions with the operators as named people (one with a break): every
    mission whose routes can be kept apart plans, within the shifts, and checks."""
    from dataclasses import replace

    from attnplan.model import Operator

    team = (Operator("ana"), Operator("ben", available=((0.0, 10.0), (20.0, 10_000.0))))
    planned = 0
    for seed in range(6):
        scenario = random_scenario(8, 2, rng=np.random.default_rng(seed), width=20, height=20)
        named = replace(scenario, team=team)
        try:
            plain = plan_shared_map(scenario, time_limit=3.0)
        except (InfeasibleError, NoPlanFoundError):
            continue
        plan = plan_shared_map(named, time_limit=3.0)
        planned += 1
        assert check_plan(named, plan) == [], [str(v) for v in check_plan(named, plan)][:3]
        assert not [a for a in plan.attention if a.operator == 1 and a.start < 20.0 and a.end > 10.0]  # ben's break
        assert plan.team == team and plain.team == ()
    assert planned >= 4
