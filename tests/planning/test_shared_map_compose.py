"""Robots with bodies on a shared map with every other feature: named operators (skills,
shifts, counts), acceleration limits, lane robots beside them, checks, switch times, margins
and robust plans, alone and together. Every plan is checked on the scenario and on its routed
problem with bodies (the exact collision test); none is refused."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from attnplan.check import check_plan
from attnplan.errors import InfeasibleError
from attnplan.io import load_problem
from attnplan.mapf.schedule import leg_stops, legs_along, stays_along
from attnplan.mapf.tpg import temporal_plan_graph
from attnplan.model import Check, Distribution, Margin, Need, Operator, Problem, Robot, Robustness, RouteRequest, Scenario
from attnplan.noise import DriveNoise
from attnplan.planning.shared_map import DEFAULT_RADIUS, plan_shared_map, replan_with_bodies, shared_mission
from attnplan.scheduling.jobs import StayNeed
from attnplan.workspace.grid import Zone, empty_grid, with_rectangles

COMPOSE = Path(__file__).resolve().parents[2] / "examples" / "compose"
ROBUST_KEYS = {"coverage", "windows", "nominal_makespan", "makespan_quantile", "model"}  # measured; what it was made for is plan.robust


def _load(name: str) -> Scenario:
    return load_problem(COMPOSE / name)


def _valid(scenario: Scenario, plan) -> None:
    """The plan passes the checker on the scenario and on the routed problem with bodies,
    and the team's skills and shifts hold entry by entry (checked here once more by hand)."""
    assert check_plan(scenario, plan) == [], [str(v) for v in check_plan(scenario, plan)][:3]
    routed = Problem(scenario.operators, plan.robots, scenario.switch_time, robot_radius=scenario.robot_radius, team=scenario.team)
    assert check_plan(routed, plan) == [], [str(v) for v in check_plan(routed, plan)][:3]
    robots = {r.name: r for r in plan.robots}
    for a in plan.attention:
        if scenario.team:
            person = scenario.team[a.operator]
            robot = robots[a.robot]
            assert robot.type is None or robot.type in person.skills, (a, person)
            assert person.window_of(a.start, a.end, 1e-6) is not None, (a, person)


# --- The translation: a plan graph as a mission of the core. ---


def test_a_robot_with_limits_drives_rest_to_rest_runs_between_its_stops():
    robot = Robot("a", 4.0, 1.0, ((1.5, 2.5),), acceleration=0.5)
    legs = legs_along(robot, [0.0, 1.0, 4.0])
    assert [leg.points[0][1] for leg in legs] == [0.0, 1.0] and legs[-1].points[-1][1] == 4.0
    for leg in legs:
        assert leg.speeds[0] == 0.0 and leg.speeds[-1] == 0.0  # from rest to rest
        for (ta, _), (tb, _), va, vb in zip(leg.points, leg.points[1:], leg.speeds, leg.speeds[1:]):
            assert abs(vb - va) <= 0.5 * (tb - ta) + 1e-9  # within the limit
    # 1 cell from rest to rest at 0.5: a triangle reaching sqrt(0.5) after sqrt(2) s.
    assert legs[0].duration == pytest.approx(2 * math.sqrt(2.0))
    stays = stays_along(0, legs, [0.0, 1.0, 4.0], robot.critical, [StayNeed((0,), 1)])
    assert stays[0].entry[0] == 1 and stays[0].exit[0] == 1  # entered and left on the second run


def test_a_check_stands_inside_its_leg_and_the_stay_ends_after_it():
    robot = Robot("a", 3.0, 1.0, ((0.5, 1.5),), checks=(Check(1.5, Distribution("uniform", 1.0, 2.0)),))
    legs = legs_along(robot, [0.0, 1.0, 2.0, 3.0])
    assert legs[1].duration == pytest.approx(3.0)  # a move of 1 plus 2 s standing at 1.5
    stays = stays_along(0, legs, [0.0, 1.0, 2.0, 3.0], robot.critical, [StayNeed((0,), 1)], [1.5])
    assert stays[0].entry == (0, pytest.approx(0.5)) and stays[0].exit == (1, pytest.approx(2.5))


def test_precedences_into_the_middle_of_runs_that_would_close_a_cycle_become_stops():
    # a drives along row 0 and passes (1, 0) before b, b passes (3, 0) before a: driving one
    # run each from start to goal, each would wait for a point further along the other's run.
    paths = [
        [(0, 0), (1, 0), (2, 0), (2, 0), (3, 0), (4, 0)],
        [(3, 1), (3, 0), (2, 1), (1, 1), (1, 0), (0, 0)],
    ]
    graph = temporal_plan_graph(paths)
    limited = [Robot(f"r{k}", 6.0, 1.0, acceleration=0.5) for k in range(2)]
    stops = leg_stops(graph, limited, [[], []])
    assert len(stops[0]) > 2 or len(stops[1]) > 2  # a run was cut where a precedence points into it
    requests = (RouteRequest("r0", (0, 0), (4, 0), acceleration=0.5), RouteRequest("r1", (3, 1), (0, 0), acceleration=0.5))
    scenario = Scenario(1, 0.0, empty_grid(5, 2), requests, collisions=True)
    shared = shared_mission(scenario, graph, paths, radius=DEFAULT_RADIUS, stops=stops)
    assert len(shared.mission.precedences) == len(graph.precedences)
    plan = plan_shared_map(scenario, discrete=paths, time_limit=2.0)  # the core's timing finds no cycle
    _valid(scenario, plan)


def test_two_robots_crossing_a_dangerous_column_map_to_two_chains_and_a_precedence():
    grid = with_rectangles(empty_grid(5, 5), dangerous=[(2, 0, 2, 4)])
    scenario = Scenario(1, 0.0, grid, (RouteRequest("a", (0, 2), (4, 2)), RouteRequest("b", (2, 0), (2, 4))), collisions=True)
    paths = [[(0, 2), (1, 2), (2, 2), (3, 2), (4, 2), (4, 2), (4, 2)], [(2, 0), (2, 1), (2, 1), (2, 1), (2, 2), (2, 3), (2, 4)]]
    shared = shared_mission(scenario, temporal_plan_graph(paths), paths, radius=DEFAULT_RADIUS)
    a, b = shared.mission.chains
    assert len(a.legs) == 4 and len(b.legs) == 4  # a leg per move
    assert [(s.entry, s.exit) for s in a.stays] == [((1, 0.5), (2, 0.5))]
    assert b.stays[0].entry == (0, 0.0) and b.stays[0].exit == (3, 1.0)  # b starts and ends in the column
    assert {(p.before[0], p.after[0]) for p in shared.mission.precedences} == {(0, 1)}  # a passes (2, 2) first


# --- Named operators with bodies. ---


@pytest.mark.parametrize("name", ["04-corridor-team.yaml", "05-corridor-shifts.yaml"])
def test_named_operators_with_skills_and_shifts_watch_robots_with_bodies(name):
    scenario = _load(name)
    plan = plan_shared_map(scenario, radius=scenario.robot_radius, time_limit=5.0)
    _valid(scenario, plan)
    assert plan.team == scenario.team
    ben = [k for k, o in enumerate(scenario.team) if o.name == "ben"][0]
    assert {a.operator for a in plan.attention if a.robot == "r2"} == {ben}  # only ben watches the forklift
    if name.startswith("05"):
        assert not [a for a in plan.attention if a.operator == ben and a.start < 14.0 and a.end > 6.0]  # ben's break


def test_a_zone_asking_for_two_operators_and_a_check_is_watched_by_two_people_who_wait_for_it():
    crane = Zone("crane", 2, Distribution("uniform", 1.0, 2.0))
    grid = with_rectangles(empty_grid(8, 3), dangerous=[[3, 0, 4, 2]], zones=[crane])
    team = (Operator("ana", frozenset({"crane"})), Operator("ben", frozenset({"crane"})), Operator("cy", frozenset()))
    robots = (RouteRequest("r1", (0, 0), (7, 0)), RouteRequest("r2", (0, 2), (7, 2)))
    scenario = Scenario(3, 0.0, grid, robots, collisions=True, team=team)
    plan = plan_shared_map(scenario, time_limit=3.0)
    _valid(scenario, plan)
    for robot in plan.robots:
        assert robot.needs == (Need("crane", 2),) and len(robot.checks) == 1
        watchers = {scenario.team[a.operator].name for a in plan.attention if a.robot == robot.name}
        assert watchers == {"ana", "ben"}
    # Both need the same two people: one crosses (and is checked) after the other.
    stays = sorted((a.start, a.end) for a in plan.attention if scenario.team[a.operator].name == "ana")
    assert stays[1][0] >= stays[0][1] - 1e-9


def test_a_stay_nobody_can_watch_is_infeasible_and_says_so():
    grid = with_rectangles(empty_grid(6, 1), dangerous=[[2, 0, 3, 0]])
    scenario = Scenario(1, 0.0, grid, (RouteRequest("r1", (0, 0), (5, 0), type="forklift"),), collisions=True, team=(Operator("ana", frozenset({"agv"})),))
    with pytest.raises(InfeasibleError, match=r"robot r1.*forklift"):
        plan_shared_map(scenario)


# --- Acceleration limits with bodies. ---


def test_robots_with_acceleration_limits_share_the_map_velocity_continuously():
    scenario = _load("02-corridor-accel.yaml")
    plan = plan_shared_map(scenario, radius=scenario.robot_radius, time_limit=5.0)
    _valid(scenario, plan)
    for policy in plan.policies:
        assert policy.velocities is not None and policy.velocities[0] == 0.0 and policy.velocities[-1] == 0.0
    plain = plan_shared_map(_load("01-corridor.yaml"), time_limit=5.0)
    assert plan.makespan > plain.makespan  # braking and speeding up cost time


def test_robots_with_and_without_limits_cross_each_other():
    grid = with_rectangles(empty_grid(7, 7), dangerous=[(3, 0, 3, 6)])
    robots = (RouteRequest("a", (0, 3), (6, 3), acceleration=0.5), RouteRequest("b", (3, 0), (3, 6)), RouteRequest("c", (0, 0), (6, 6), acceleration=1.0))
    scenario = Scenario(1, 1.0, grid, robots, collisions=True)
    plan = plan_shared_map(scenario, time_limit=3.0)
    _valid(scenario, plan)
    assert plan.policies[1].velocities is None and plan.policies[0].velocities is not None


# --- Lane robots beside robots with bodies. ---


def test_a_lane_robot_shares_the_operator_with_robots_on_the_map():
    scenario = _load("06-corridor-lane.yaml")
    plan = plan_shared_map(scenario, radius=scenario.robot_radius, time_limit=5.0)
    _valid(scenario, plan)
    lane = next(r for r in plan.robots if r.name == "r4")
    assert lane.path is None and lane.critical == ((5.0, 9.0), (15.0, 19.0))
    assert len([a for a in plan.attention if a.robot == "r4"]) == 2
    entries = sorted((a.start, a.end) for a in plan.attention)  # one operator: never two at once
    assert all(b[0] >= a[1] - 1e-9 for a, b in zip(entries, entries[1:]))


def test_joint_re_planning_keeps_lane_robots_and_plans_the_map_with_mapf():
    scenario = _load("06-corridor-lane.yaml")
    plan = replan_with_bodies(scenario, "joint", radius=scenario.robot_radius, time_limit=4.0)
    _valid(scenario, plan)
    assert plan.stats["routes"] in ("mapf", "mapf-4", "shortest", "joint")
    assert [r.name for r in plan.robots] == ["r1", "r2", "r3", "r4"]


# --- Margins in every combination. ---


@pytest.mark.parametrize("name", ["02-corridor-accel.yaml", "05-corridor-shifts.yaml", "06-corridor-lane.yaml"])
def test_margins_hold_with_every_feature(name):
    scenario = _load(name)
    margin = Margin(1.0, 0.1)
    plan = plan_shared_map(scenario, radius=scenario.robot_radius, time_limit=4.0, margin=margin)
    assert plan.margin == margin
    _valid(scenario, plan)
    assert check_plan(scenario, replace(plan, margin=None), margin=margin) == []


# --- Robust plans with bodies. ---


def test_a_robust_plan_with_bodies_reserves_noise_and_reports_like_the_lanes():
    scenario = _load("01-corridor.yaml")
    noise = Robustness(DriveNoise(0.2), scenarios=300)
    nominal = plan_shared_map(scenario, time_limit=3.0)
    plan = replan_with_bodies(scenario, "none", radius=scenario.robot_radius, time_limit=6.0, robust=noise)
    _valid(scenario, plan)
    stats = plan.stats["robust"]
    assert ROBUST_KEYS <= set(stats) and plan.robust is not None and plan.robust.noise == noise.noise
    assert stats["coverage"] >= 0.9 and stats["windows"] <= stats["coverage"] + 1e-12
    assert 0.5 <= plan.robust.level <= 1.0
    # Every move is driven no faster than planned nominally: the reserved plan is longer.
    assert plan.makespan > nominal.makespan and stats["nominal_makespan"] <= plan.makespan + 1e-9
    assert stats["makespan_quantile"] >= stats["nominal_makespan"] - 1e-9


def test_the_robust_coverage_is_measured_again_independently():
    """Re-measure the stated coverage with code of its own: sample each executed step's time
    (the simulator's drive: speed factor exp(sigma z), overhead), run every robot holding
    before each segment until its planned entry and keeping the plan's order of cell uses
    (not the operators' order: waiting for an operator is what re-planning would be), and
    count the scenarios in which the one operator's stays never overlap."""
    from attnplan.mapf.tpg import move_order
    from attnplan.waypoints import route_for

    scenario = _load("01-corridor.yaml")
    noise = Robustness(DriveNoise(0.2), scenarios=300, seed=4)
    plan = plan_shared_map(scenario, time_limit=4.0, robust=noise)
    order = move_order(replace(plan, attention=()))  # who uses each cell first, nothing else
    routes = [route_for(robot) for robot in plan.robots]
    positions = [np.asarray(r.positions) for r in routes]
    cells = [[k for k, c in enumerate(r.cells) if c is not None] for r in routes]
    rng = np.random.default_rng(11)
    runs, held = 300, 0
    for _ in range(runs):
        clock = []
        for robot, x in zip(plan.robots, positions):
            sampled = np.diff(x) / robot.speed * np.exp(-noise.noise.speed_noise * rng.standard_normal(x.size - 1)) + noise.step_overhead
            clock.append(np.concatenate(([0.0], np.cumsum(sampled))))

        def passing(r: int, arc: float) -> tuple[int, float]:
            """The move during which robot r passes ``arc`` and when, after its start."""
            k = int(np.searchsorted(positions[r], arc - 1e-9))
            m = max(j for j, c in enumerate(cells[r][:-1]) if positions[r][c] <= arc - 1e-9) if arc > 0 else 0
            return m, clock[r][k] - clock[r][cells[r][m]]

        start = {(r, m): 0.0 for r in range(len(plan.robots)) for m in range(len(cells[r]) - 1)}
        for _sweep in range(10_000):  # longest paths by relaxation (the order is acyclic)
            changed = False
            for r, robot in enumerate(plan.robots):
                for m in range(len(cells[r]) - 1):
                    a, b = cells[r][m], cells[r][m + 1]
                    t = start[(r, m - 1)] + clock[r][a] - clock[r][cells[r][m - 1]] if m else 0.0
                    for j, n in order.get((r, m), []):
                        t = max(t, start[(j, n)] + clock[j][cells[j][n + 1]] - clock[j][cells[j][n]])
                    for s, _ in robot.critical:
                        if positions[r][a] <= s < positions[r][b]:
                            t = max(t, plan.policies[r].departure(s) - passing(r, s)[1])
                    if t > start[(r, m)] + 1e-12:
                        start[(r, m)], changed = t, True
            if not changed:
                break
        spans = []
        for r, robot in enumerate(plan.robots):
            for s, f in robot.critical:
                (ms, ds), (mf, df) = passing(r, s), passing(r, f)
                spans.append((start[(r, ms)] + ds, start[(r, mf)] + df))
        spans.sort()
        held += all(b[0] >= a[1] - 1e-9 for a, b in zip(spans, spans[1:]))
    measured, stated = held / runs, plan.stats["robust"]["coverage"]
    assert measured >= 0.9 and abs(measured - stated) <= 0.06, (measured, stated)


# --- Everything at once. ---


@pytest.mark.slow
def test_every_feature_at_once_plans_and_checks():
    crane = Zone("crane", 2, Distribution("uniform", 0.5, 1.0))
    grid = with_rectangles(empty_grid(12, 7), obstacles=[[6, 0, 6, 2]], dangerous=[[3, 0, 4, 6], [8, 4, 9, 6]], zones=[None, crane])
    team = (
        Operator("ana", frozenset({"agv", "crane"})),
        Operator("ben", frozenset({"agv", "forklift", "crane"}), ((0.0, 8.0), (12.0, 1000.0))),
        Operator("cy", frozenset({"agv", "forklift", "crane"})),
    )
    robots = (
        RouteRequest("r1", (0, 1), (11, 1), type="agv", acceleration=0.5),
        RouteRequest("r2", (0, 5), (11, 5), type="forklift"),
        RouteRequest("r3", (0, 3), (11, 6), type="agv", acceleration=1.0, deceleration=0.5),
        Robot("r4", 16.0, 1.0, ((3.0, 6.0), (10.0, 12.0)), type="agv", acceleration=0.5),
    )
    scenario = Scenario(3, 1.0, grid, robots, collisions=True, team=team)
    for options in ({}, {"margin": Margin(0.5)}, {"robust": Robustness(DriveNoise(0.2), scenarios=200)}, {"margin": Margin(0.5), "robust": Robustness(DriveNoise(0.2), scenarios=200)}):
        plan = replan_with_bodies(scenario, "joint", time_limit=6.0, **options)
        _valid(scenario, plan)
        if "robust" in options:
            assert ROBUST_KEYS <= set(plan.stats["robust"]) and plan.robust.level is not None
        assert plan.policies[0].velocities is not None and plan.robots[3].path is None


# --- The exact solver on a shared map's mission. ---


@pytest.mark.parametrize("name", ["03-corridor-switch.yaml", "05-corridor-shifts.yaml"])
def test_exact_times_a_small_shared_map_mission_optimally_for_its_model(name):
    scenario = _load(name)
    greedy = replan_with_bodies(scenario, "none", radius=scenario.robot_radius, time_limit=4.0, solver="greedy")
    exact = replan_with_bodies(scenario, "none", radius=scenario.robot_radius, time_limit=4.0, solver="exact", solver_options={"workers": 1})
    _valid(scenario, exact)
    assert exact.makespan <= greedy.makespan + 1e-9
    assert exact.stats.get("model_status") in ("optimal", None)  # None: the greedy met the route-independent bound
