"""The time limit of shared-map planning is a cap: every search stops at its deadline with its best.

These tests check the mechanism, not timings: a search given a deadline already past does the
least that gives a plan (one serial schedule, one stop choice, one candidate) and the plan is
still valid; with no deadline the same search takes its full budget of steps.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from attnplan.check import check_collisions, check_plan
from attnplan.io import load_problem
from attnplan.mapf.discrete import solve_discrete
from attnplan.mapf.tpg import temporal_plan_graph
from attnplan.planning import shared_map
from attnplan.scheduling import mission as core

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture
def serial_calls(monkeypatch):
    """Counts the serial schedules the core's search runs."""
    calls = []
    real = core._serial

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(core, "_serial", counted)
    return calls


def _site_mission():
    scenario = load_problem(EXAMPLES / "site.yaml")
    requests = [r for r in scenario.robots if hasattr(r, "start")]
    paths = solve_discrete(scenario.grid, [r.start for r in requests], [r.goal for r in requests], time_limit=5, operators=scenario.operators).paths
    graph = temporal_plan_graph(paths)
    return scenario, graph, paths, shared_map.shared_mission(scenario, graph, paths, radius=scenario.robot_radius)


def test_a_search_given_an_expired_deadline_returns_its_first_schedule(serial_calls):
    _, _, _, shared = _site_mission()
    schedule = core.schedule_mission(shared.mission, time_limit=60, steps=500, order=shared.order(), deadline=time.monotonic() - 1)
    assert len(serial_calls) == 1  # the first order, always finished; no other order, no swap
    again = core.schedule_mission(shared.mission, time_limit=60, steps=500, order=shared.order())
    assert len(serial_calls) > 100  # without the deadline: the priority orders and the swaps
    assert again.makespan <= schedule.makespan


def test_a_serial_schedule_past_its_deadline_is_abandoned_in_flight():
    _, _, _, shared = _site_mission()
    timing = core._Timing(shared.mission)
    with pytest.raises(core._OutOfTime):
        core._serial(shared.mission, shared.order(), (), timing.fresh(), time.monotonic() - 1)
    # The same order without a deadline places every stay.
    assert core._serial(shared.mission, shared.order(), (), timing.fresh(), None).makespan > 0


def test_stop_choices_after_the_deadline_are_not_tried(monkeypatch):
    scenario, graph, paths, _ = _site_mission()
    tried = []
    real = shared_map._schedule
    monkeypatch.setattr(shared_map, "_schedule", lambda shared, **kw: tried.append(kw["deadline"]) or real(shared, **kw))
    shared_map._best_stops(scenario, graph, paths, radius=scenario.robot_radius, margin=None, time_limit=60, seed=0, deadline=time.monotonic() - 1)
    assert len(tried) == 1  # stopping before every stay only (the others need time left)
    shared_map._best_stops(scenario, graph, paths, radius=scenario.robot_radius, margin=None, time_limit=60, seed=0)
    assert len(tried) >= 3  # every choice: before every stay, before none (and where it waited)


def test_a_time_limit_too_short_for_more_gives_the_first_candidates_valid_plan(monkeypatch):
    scenario, *_ = _site_mission()  # numba's kernels loaded first: LaCAM's half second is its own
    candidates = []
    real = shared_map._plan_routes
    monkeypatch.setattr(shared_map, "_plan_routes", lambda *a, **kw: candidates.append(kw.get("discrete") is not None) or real(*a, **kw))
    plan = shared_map.replan_with_bodies(scenario, "joint", radius=scenario.robot_radius, time_limit=1e-3)
    # Past the deadline only the first MAPF solution is timed (its searches return their
    # first results); the 4-connected one, the shortest and the joint routes are not tried.
    assert candidates == [True]
    assert check_plan(scenario, plan) == []
    assert check_collisions(list(plan.robots), list(plan.policies), scenario.robot_radius) == []


def test_the_mapf_search_stops_after_its_budget_of_neighbourhoods():
    scenario = load_problem(EXAMPLES / "site.yaml")
    requests = [r for r in scenario.robots if hasattr(r, "start")]
    grid = scenario.grid
    solution = solve_discrete(grid, [r.start for r in requests], [r.goal for r in requests], time_limit=60, budget=0)
    assert solution.stats["lns_iterations"] == 0


def test_swap_steps_shrink_with_the_size_of_a_serial_schedule():
    _, _, _, shared = _site_mission()
    mission = shared.mission
    assert shared_map.swap_steps(mission) == max(100, 30 * len(mission.stays))  # small: the steps it always had
    many = core.Mission(mission.chains * 200, mission.team, mission.switch_time)  # 200 copies, no precedences
    size = sum(len(c.legs) for c in many.chains) + 1
    assert shared_map.swap_steps(many) == shared_map.SWAP_WORK // size
