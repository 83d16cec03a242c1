"""Timing a temporal plan graph with operators: capacity, precedences, collisions, the checker."""

from __future__ import annotations

import math

import numpy as np
import pytest
from .test_tpg import _random_walks

from attnplan.check import check_collisions, check_plan
from attnplan.mapf.schedule import schedule_graph
from attnplan.mapf.tpg import policy_breakpoints, temporal_plan_graph
from attnplan.model import Attention, Plan, Policy, Problem, Robot
from attnplan.scheduling.plans import assign_operators
from attnplan.workspace.critical import critical_segments
from attnplan.workspace.grid import empty_grid, with_rectangles

R = math.sqrt(2) / 4


def _plan(grid, graph, speeds, operators, switch_time=0.0):
    critical = [critical_segments(grid, route)[1] for route in graph.routes]
    timed = schedule_graph(graph, speeds, critical, operators, switch_time=switch_time)
    robots, policies = [], []
    for r, route in enumerate(graph.routes):
        length = critical_segments(grid, route)[0]
        robots.append(Robot(f"r{r}", length, speeds[r], critical[r], route))
        policies.append(Policy(policy_breakpoints(route, timed.departures[r], speeds[r])))
    stays = [s for s in timed.stays if s[2] > s[1]]
    if switch_time:
        padded = [(r, a, b + switch_time) for r, a, b in stays]
        names = assign_operators(padded, operators)
    else:
        names = assign_operators(stays, operators)
    attention = tuple(Attention(o, f"r{r}", a, b) for o, (r, a, b) in zip(names, stays))
    makespan = max(p.finish_time for p in policies)
    problem = Problem(operators, tuple(robots), switch_time)
    plan = Plan(operators, switch_time, tuple(robots), tuple(policies), attention, makespan, 0.0, "feasible", "tpg")
    return problem, plan, timed


@pytest.mark.parametrize(("operators", "required"), [(1, 14), (2, 20)])
def test_random_walks_over_danger_are_scheduled_validly(operators, required):
    """Every schedule found is valid and collision-free; with two operators all are found,
    with one most (dense walks back and forth through danger can deadlock: a robot inside
    waits for one outside that waits for the operator)."""
    from attnplan.errors import NoPlanFoundError

    found = 0
    for seed in range(20):
        rng = np.random.default_rng(seed)
        grid = with_rectangles(empty_grid(6, 6), dangerous=[(2, 0, 2, 5)])
        paths = _random_walks(rng, 6, 6, 20)
        graph = temporal_plan_graph(paths)
        speeds = [float(v) for v in rng.choice([0.5, 1.0, 2.0], len(paths))]
        switch = 0.5 if seed % 2 else 0.0
        try:
            problem, plan, timed = _plan(grid, graph, speeds, operators, switch)
        except NoPlanFoundError:
            continue
        found += 1
        assert check_plan(problem, plan) == [], [str(v) for v in check_plan(problem, plan)][:3]
        assert check_collisions(problem.robots, plan.policies, R) == []
        # The graph's precedences hold: no move departs before its predecessors arrive.
        for p in graph.precedences:
            move = graph.routes[p.before][p.before_move : p.before_move + 2]
            arrive = timed.departures[p.before][p.before_move] + math.dist(*move) / speeds[p.before]
            assert timed.departures[p.after][p.after_move] >= arrive - 1e-9
    assert found >= required


def test_one_operator_serialises_two_robots_crossing_a_dangerous_column():
    grid = with_rectangles(empty_grid(5, 3), dangerous=[(2, 0, 2, 2)])
    paths = [[(0, 0), (1, 0), (2, 0), (3, 0), (4, 0)], [(0, 2), (1, 2), (2, 2), (3, 2), (4, 2)]]
    graph = temporal_plan_graph(paths)
    problem, plan, timed = _plan(grid, graph, [1.0, 1.0], 1)
    assert check_plan(problem, plan) == []
    assert timed.added == 1
    # Each crosses [1.5, 2.5]; the second waits one second at x = 1: makespan 5.
    assert plan.makespan == pytest.approx(5.0)
    _, two, _ = _plan(grid, graph, [1.0, 1.0], 2)
    assert two.makespan == pytest.approx(4.0)


# --- The plan graph as a mission of the planning core (planning/shared_map.py builds it). ---


def _walk_scenario(paths, rng, accelerations):
    from attnplan.model import RouteRequest, Scenario

    requests = tuple(
        RouteRequest(f"r{k}", tuple(p[0]), tuple(p[-1]), speed=float(rng.choice([0.5, 1.0, 2.0])), acceleration=a)
        for k, (p, a) in enumerate(zip(paths, accelerations))
    )
    return Scenario(1, 0.0, empty_grid(6, 6), requests, robot_radius=R, collisions=True)


def test_the_mission_of_a_graph_times_it_as_its_constraint_graph_does():
    """Robots at full speed: the mission's precedences (tight lags, the follower's extra
    edge) give every move the earliest departure the graph's own longest paths give."""
    from attnplan.mapf.schedule import earliest_departures
    from attnplan.planning.shared_map import shared_mission
    from attnplan.scheduling.mission import earliest_schedule

    for seed in range(10):
        rng = np.random.default_rng(seed)
        paths = _random_walks(rng, 6, 6, 15)
        scenario = _walk_scenario(paths, rng, [None] * len(paths))
        graph = temporal_plan_graph(paths)
        mission = shared_mission(scenario, graph, paths, radius=R).mission
        speeds = [r.speed for r in scenario.robots]
        expected = earliest_departures(graph, speeds, radius=R)
        got = earliest_schedule(mission).departures
        for want, have in zip(expected, got, strict=True):
            assert have == pytest.approx(want, abs=1e-9)


def test_strict_lags_keep_robots_with_acceleration_limits_apart_in_any_mix():
    """Robots with limits drive rest-to-rest runs through the walks' cells: the mission's
    earliest timing (strict lags into and out of every run) is collision-free for the exact
    disc test, and the runs are within the limits (the checker's profile test)."""
    from attnplan.planning.shared_map import shared_mission
    from attnplan.scheduling.mission import earliest_schedule, policies_of

    for seed in range(10):
        rng = np.random.default_rng(seed)
        paths = _random_walks(rng, 6, 6, 15)
        limits = [float(rng.choice([0.5, 2.0])) if rng.random() < 0.6 else None for _ in paths]
        scenario = _walk_scenario(paths, rng, limits)
        graph = temporal_plan_graph(paths)
        shared = shared_mission(scenario, graph, paths, radius=R)
        policies = policies_of(earliest_schedule(shared.mission))
        assert check_collisions(list(shared.robots), policies, R) == [], seed
        problem = Problem(0, shared.robots, 0.0)
        plan = Plan(0, 0.0, shared.robots, tuple(policies), (), max(p.finish_time for p in policies), 0.0, "feasible", "tpg")
        assert [v for v in check_plan(problem, plan) if v.kind in ("policy", "dynamics")] == [], seed
