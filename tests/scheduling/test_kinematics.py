"""Acceleration limits: free runs, the stop model's exact plans, the bound that proves them,
the checker's profile rules (hand cases and mutations) and plan format 2."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from attnplan.check import check_plan
from attnplan.cli import main
from attnplan.io import load_problem, plan_from_data, plan_to_data
from attnplan.model import Margin, Policy, Problem, Robot
from attnplan.planning.planner import solve
from attnplan.scheduling.lanes import retime_lanes
from attnplan.scheduling.mission import relaxed_mission, solve_mission_exact
from attnplan.scheduling.kinematics import free_run, time_at

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
F4 = EXAMPLES / "figure4-accel.yaml"


def test_free_runs_are_trapezoids_or_triangles():
    # 10 long at speed 1, A = 0.5, D = 1: 1 along speeding up (2 s), 0.5 braking (1 s), 8.5 cruising.
    run = free_run(10.0, 1.0, 0.5, 1.0)
    assert run == [(0.0, 0.0, 0.0), (2.0, 1.0, 1.0), (10.5, 9.5, 1.0), (11.5, 10.0, 0.0)]
    assert time_at(run, 0.25) == pytest.approx(1.0)  # x = A t^2 / 2
    assert time_at(run, 5.0) == pytest.approx(6.0)
    # No room for full speed: peak sqrt(2 L A D / (A + D)).
    tri = free_run(1.0, 5.0, 1.0, 1.0)
    assert tri[1][2] == pytest.approx(1.0) and tri[-1][0] == pytest.approx(2.0)


def test_exact_is_optimal_on_figure4_with_acceleration():
    problem = load_problem(F4)
    plan = solve(problem, "exact", time_limit=5)
    assert check_plan(problem, plan) == []
    assert plan.status == "optimal" and plan.makespan == pytest.approx(71.0)
    # The relaxed problem's optimum is the bound that proves it, and the instant optimum is below.
    relaxed, _ = solve_mission_exact(relaxed_mission(problem), time_limit=5, workers=2)
    assert relaxed.makespan == pytest.approx(71.0)
    instant = replace(problem, robots=tuple(replace(r, acceleration=None) for r in problem.robots))
    nominal = solve(instant, "exact")
    assert nominal.makespan == pytest.approx(69.0)
    # The instant plan re-timed to respect A: stopping where it waited costs more.
    baseline = retime_lanes(problem, nominal, solver="greedy", stop_at="entry")
    assert check_plan(problem, baseline) == [] and baseline.makespan > plan.makespan + 1
    assert check_plan(problem, nominal) != []  # instant stops break the limits
    greedy = solve(problem, "greedy")
    assert check_plan(problem, greedy) == [] and greedy.makespan >= plan.makespan - 1e-9


def test_the_16_robot_mission_is_within_one_percent_of_its_bound():
    problem = load_problem(EXAMPLES / "random16-accel.yaml")
    plan = solve(problem, "auto", time_limit=5)
    assert check_plan(problem, plan) == []
    assert plan.makespan <= 1.01 * plan.lower_bound
    assert plan.lower_bound > max(r.travel_time for r in problem.robots)  # the bound counts acceleration


def test_robots_with_and_without_limits_share_the_operators():
    problem = Problem(
        1,
        (
            Robot("fast", 20.0, 1.0, ((4.0, 9.0),), acceleration=0.5),
            Robot("instant", 20.0, 1.0, ((3.0, 8.0),)),
            Robot("slow", 15.0, 0.5, ((2.0, 4.0), (10.0, 12.0)), acceleration=0.1, deceleration=0.2),
        ),
    )
    for solver in ("exact", "greedy", "auto"):
        plan = solve(problem, solver, time_limit=3)
        assert check_plan(problem, plan) == []
        # The robot without limits keeps instant speed changes; the others are profiled.
        assert plan.policies[1].velocities is None and plan.policies[0].velocities is not None


def _valid_profile_plan():
    problem = load_problem(F4)
    # One worker: the same optimal plan on every machine (there are several).
    return problem, solve(problem, "exact", time_limit=5, workers=1)


PROBLEM, PLAN = _valid_profile_plan()


def _with_policy(plan, k, policy):
    return replace(plan, policies=plan.policies[:k] + (policy,) + plan.policies[k + 1 :])


def test_the_checker_reads_the_profile():
    policy = PLAN.policies[0]
    points, speeds = list(policy.breakpoints), list(policy.velocities)
    # Without speeds the motion has instant speed changes.
    flat = _with_policy(PLAN, 0, Policy(policy.breakpoints))
    assert any(v.kind == "dynamics" and "plan format 2" in v.message for v in check_plan(PROBLEM, flat))
    # Braking twice as hard as allowed: the same distance in less time (shape and limit).
    k = next(i for i in range(1, len(points)) if speeds[i - 1] > 0 and speeds[i] == 0)
    hard = points[:k] + [(points[k][0] - 1.0, points[k][1])] + [(t - 1.0, x) for t, x in points[k + 1 :]]
    found = [str(v) for v in check_plan(PROBLEM, _with_policy(PLAN, 0, Policy(tuple(hard), policy.velocities)))]
    assert any("covers" in v for v in found)
    # A jump in speed, and a start that is not at rest.
    jumpy = list(speeds)
    jumpy[0] = 0.5
    found = [str(v) for v in check_plan(PROBLEM, _with_policy(PLAN, 0, Policy(policy.breakpoints, tuple(jumpy))))]
    assert any("starts at speed 0.5" in v for v in found)
    # Over the speed limit.
    quick = [2.0 if v > 0 else v for v in speeds]
    assert any("outside 0..1" in str(v) for v in check_plan(PROBLEM, _with_policy(PLAN, 0, Policy(policy.breakpoints, tuple(quick)))))


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2), st.integers(1, 40), st.sampled_from([1e-6, 1e-4, 0.01, 0.3]), st.sampled_from(["speed", "position"]), st.booleans())
def test_mutated_profiles_are_refused(robot, index, size, what, down):
    policy = PLAN.policies[robot]
    points, speeds = list(policy.breakpoints), list(policy.velocities)
    k = 1 + index % (len(points) - 2)  # an interior breakpoint
    if speeds[k - 1] == speeds[k] == speeds[k + 1] == 0:
        return  # standing still: no motion to disturb
    delta = -size if down else size
    if what == "speed":
        speeds[k] = max(0.0, speeds[k] + delta) if speeds[k] + delta >= 0 else speeds[k] + abs(delta)
    else:
        points[k] = (points[k][0], points[k][1] + delta)
    mutated = _with_policy(PLAN, robot, Policy(tuple(points), tuple(speeds)))
    assert check_plan(PROBLEM, mutated) != []


@pytest.mark.parametrize("pieces, step, refused", [(10_000, 5e-9, True), (3, 1e-12, False)])
def test_creeping_in_tiny_pieces_is_judged_by_its_total(pieces, step, refused):
    """A robot that stands still (speed 0) but creeps forward in many tiny pieces, each well
    within the tolerance, moves without speed: refused by the total (5e-5 here), not the pieces."""
    policy = PLAN.policies[0]
    points, speeds = list(policy.breakpoints), list(policy.velocities)
    k = next(i for i in range(len(points) - 1) if speeds[i] == speeds[i + 1] == 0 and points[i + 1][0] > points[i][0] + 1)
    (ta, xa), (tb, _) = points[k], points[k + 1]
    creep = [(ta + (tb - ta) * j / pieces, xa + step * j) for j in range(1, pieces)]
    moved = [(t, x + step * (pieces - 1)) for t, x in points[k + 1 :]]
    mutated = Policy(tuple(points[: k + 1] + creep + moved), tuple(speeds[: k + 1] + [0.0] * (pieces - 1) + speeds[k + 1 :]))
    problem = replace(PROBLEM, robots=(replace(PROBLEM.robots[0], length=PROBLEM.robots[0].length + step * (pieces - 1)),) + PROBLEM.robots[1:])
    plan = replace(_with_policy(PLAN, 0, mutated), robots=problem.robots)
    found = [str(v) for v in check_plan(problem, plan) if "covers" in str(v)]
    assert bool(found) == refused


def test_format_2_round_trips_and_format_1_still_loads(tmp_path):
    data = plan_to_data(PLAN)
    assert data["format"] == "attnplan.plan/2" and len(data["robots"][0]["policy"][0]) == 3
    again = plan_from_data(json.loads(json.dumps(data)))
    assert again.policies == PLAN.policies and again.robots == PLAN.robots
    old = plan_to_data(solve(load_problem(EXAMPLES / "figure4.yaml"), "greedy"))
    assert old["format"] == "attnplan.plan/1" and plan_from_data(old).policies[0].velocities is None
    mixed = json.loads(json.dumps(data))
    mixed["robots"][0]["policy"][3] = mixed["robots"][0]["policy"][3][:2]
    path = tmp_path / "mixed.json"
    path.write_text(json.dumps(mixed))
    assert main(["check", str(F4), str(path)]) == 2


@pytest.mark.slow
def test_limits_plan_with_margins_switch_times_checks_and_named_operators():
    """Every feature beside acceleration limits plans on the core, and the checker accepts it."""
    from attnplan.model import Check, Distribution, Need, Operator

    cases = {
        "margin": (PROBLEM, {"margin": Margin(1.0)}),
        "switch": (replace(PROBLEM, switch_time=1.0), {}),
        "checks": (replace(PROBLEM, robots=(replace(PROBLEM.robots[0], checks=(Check(12.0, Distribution("uniform", 1.0, 2.0)),)),) + PROBLEM.robots[1:]), {}),
        "team": (
            replace(
                PROBLEM, operators=2, team=(Operator("ana", frozenset({"arm"}), ((0.0, 30.0), (40.0, 1e6))), Operator("bo", frozenset({"arm"}))),
                robots=(replace(PROBLEM.robots[0], needs=(Need(None, 2), Need(), Need())),) + PROBLEM.robots[1:],
            ),
            {},
        ),
    }
    for name, (problem, options) in cases.items():
        for solver in ("greedy", "exact"):
            plan = solve(problem, solver, time_limit=5, **options)
            assert check_plan(problem, plan) == [], (name, solver)
            assert all(p.velocities is not None for p in plan.policies), name
            assert plan.lower_bound <= plan.makespan + 1e-9
    margin = solve(PROBLEM, "exact", margin=Margin(1.0), time_limit=5)
    assert margin.makespan >= PLAN.makespan - 1e-9 and margin.margin == Margin(1.0)


def test_bad_limits_are_one_line_errors(tmp_path, capsys):
    for extra, message in (("deceleration: 1", "needs an acceleration"), ("acceleration: -1", "must be > 0"), ("acceleration: 0", "must be > 0")):
        path = tmp_path / "p.yaml"
        path.write_text(f"operators: 1\nrobots:\n  - name: a\n    length: 10\n    {extra}\n")
        assert main(["solve", str(path), "-q"]) == 2
        err = capsys.readouterr().err
        assert message in err and "robots[0] (a)" in err and "Traceback" not in err


@pytest.mark.parametrize("solver", ["rrt", "lattice"])
def test_coordination_space_plans_are_re_timed_into_profiles(solver):
    options = {"samples": 3000, "seed": 2} if solver == "rrt" else {}
    plan = solve(PROBLEM, solver, **options)
    assert check_plan(PROBLEM, plan) == [] and plan.solver == solver
    assert all(p.velocities is not None for p in plan.policies) and plan.makespan >= PLAN.makespan - 1e-9


def test_positions_follow_the_pieces():
    policy = Policy(((0.0, 0.0), (2.0, 1.0), (4.0, 3.0)), (0.0, 1.0, 1.0))
    assert policy.position(1.0) == pytest.approx(0.25) and policy.speed(1.0) == pytest.approx(0.5)
    assert policy.departure(0.25) == pytest.approx(1.0) and policy.finish_time == 4.0
    assert math.isclose(policy.linearised(0.5).position(1.0), 0.25)


def test_simulated_robots_follow_the_profile():
    from attnplan.execution.robot import FaultModel
    from attnplan.execution.simulate import simulate

    report = simulate(PLAN, 2, FaultModel(), seed=1)
    summary = report.summary()
    assert summary["completed"] == 2 and summary["violations"] == 0
    # Each step takes its time on the profile (speeding up from rest takes 2 s for the first
    # unit at A = 0.5, not 1 s), plus message latency: never faster than the plan, and late
    # only by latency and the stops that hand-overs a few hundredths late force (2 s each).
    first = report.runs[0].policies[0]
    assert first.departure(1.0) == pytest.approx(PLAN.policies[0].departure(1.0), abs=0.05)
    assert PLAN.makespan <= summary["mean_makespan"] <= PLAN.makespan * 1.12


def test_the_speed_view_draws_profiles(tmp_path):
    out = tmp_path / "speed.png"
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(plan_to_data(PLAN)))
    assert main(["show", str(path), "--what", "speed", "-o", str(out), "-q"]) == 0
    assert out.stat().st_size > 10_000
    instant = tmp_path / "instant.json"
    instant.write_text(json.dumps(plan_to_data(solve(load_problem(EXAMPLES / "figure4.yaml"), "greedy"))))
    assert main(["show", str(instant), "--what", "speed", "-o", str(out)]) == 2


WORKSPACE = """
operators: 1
workspace: {width: 16, height: 12, collisions: false, dangerous: [[4, 0, 8, 11]]}
robots:
  - {name: a, start: [0, 2], goal: [15, 2], acceleration: 0.5}
  - {name: b, start: [0, 6], goal: [15, 6], acceleration: 1.0, deceleration: 0.5}
  - {name: c, start: [0, 9], goal: [15, 9]}
"""


def test_workspace_robots_with_limits_are_routed_and_profiled(tmp_path):
    from attnplan.planning.replan import replan

    path = tmp_path / "ws.yaml"
    path.write_text(WORKSPACE)
    scenario = load_problem(path)
    for mode in ("none", "joint"):
        plan = replan(scenario, mode, time_limit=2.0)
        assert check_plan(scenario, plan) == []
        assert plan.robots[1].acceleration == 1.0 and plan.policies[0].velocities is not None
    # A plan whose robots forgot their limits is refused against the requests.
    forgot = replace(plan, robots=tuple(replace(r, acceleration=None, deceleration=None) for r in plan.robots))
    assert any("acceleration limits" in str(v) for v in check_plan(scenario, forgot))
    # The paper's loop judges with Attention RRT*, whose instant plans are re-timed.
    paper = replan(scenario, "paper", samples=2000)
    assert check_plan(scenario, paper) == [] and paper.policies[0].velocities is not None
