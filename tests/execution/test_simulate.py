"""Executing plans in simulation: robot state machine, arbiter, controller, faults, re-planning."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from attnplan.cli import main
from attnplan.execution.arbiter import AttentionArbiter
import dataclasses

import attnplan.execution.simulate as simulate_module
from attnplan.execution.controller import Controller, ControllerOptions, ExecutionResult
from attnplan.execution.robot import (
    CENTRED, INTERSECTION, LEFT, RIGHT, UNKNOWN, FaultModel, LineSensorFSM, Pose, RobotAgent, SimulatedDrive,
)
from attnplan.execution.simulate import RunResult, SimulationReport, realised_plan, realised_timelines, run_plan, simulate
from attnplan.execution.track import RobotFailure
from attnplan.instances import random_problem
from attnplan.io import load_plan, write_plan
from attnplan.model import Policy, Problem, Robot
from attnplan.planning.planner import solve
from attnplan.waypoints import route_for

from helpers import problem


@pytest.fixture(scope="module")
def figure4_plan():
    return solve(problem(1, (60, [(5, 12), (18, 26), (44, 50)]), (58, [(15, 24), (36, 40), (45, 52)]), (55, [(20, 30)])), "greedy")


# -- the robot --------------------------------------------------------------------------


def test_line_sensor_transitions():
    fsm = LineSensorFSM()
    assert fsm.state == INTERSECTION
    # Off the crossing onto the line, wander left and back, reach the next crossing.
    for reading, expected in [(CENTRED, CENTRED), (LEFT, LEFT), (CENTRED, CENTRED), (RIGHT, RIGHT), (CENTRED, CENTRED), (INTERSECTION, INTERSECTION)]:
        assert fsm.sense(reading) == expected
    assert fsm.sense(INTERSECTION) == INTERSECTION  # turning in place
    fsm.sense(CENTRED)
    fsm.sense(LEFT)
    assert fsm.sense(RIGHT) == UNKNOWN  # left to right without crossing the line: lost it
    assert fsm.lost and fsm.sense(CENTRED) == UNKNOWN  # unknown is absorbing
    assert LineSensorFSM(CENTRED).sense("no line") == UNKNOWN
    with pytest.raises(ValueError):
        LineSensorFSM("sideways")


def test_lane_route_has_unit_steps_and_stops_at_segment_boundaries():
    route = route_for(Robot("a", 5.5, 1.0, ((1.5, 3.0),)))
    assert route.positions == (0.0, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 5.5)
    assert route.cells[0] == (0, 0) and route.cells[2] is None and route.cells[4] == (3, 0) and route.cells[-1] is None
    assert route.segments == ((2, 4),)
    assert [route.segment_of_step(k) for k in range(7)] == [None, None, 0, 0, None, None, None]
    assert "between cells (1, 0) and (2, 0)" in route.where(2)


def test_grid_route_follows_the_path_with_headings():
    # East, east, then south-east (a diagonal step of length sqrt 2); critical over cell (2, 0).
    length = 2 + math.sqrt(2)
    route = route_for(Robot("a", length, 1.0, ((1.5, 2 + math.sqrt(2) / 2),), ((0, 0), (1, 0), (2, 0), (3, 1))))
    assert [c for c in route.cells if c is not None] == [(0, 0), (1, 0), (2, 0), (3, 1)]
    assert route.positions[-1] == pytest.approx(length)
    assert route.headings[0] == 0 and route.headings[route.cells.index((2, 0))] == 1
    entry, exit_ = route.segments[0]
    assert route.positions[entry] == pytest.approx(1.5) and route.positions[exit_] == pytest.approx(2 + math.sqrt(2) / 2)


def test_agent_executes_steps_idempotently_and_reports_state():
    agent = RobotAgent("a", 2.0, SimulatedDrive(FaultModel(), np.random.default_rng(0)), pose=Pose(0, (0, 0), 0, 0.0))
    [reply] = agent.handle({"type": "step", "seq": 1, "target": 1, "distance": 1.0, "cell": [1, 0]}, 0.0)
    assert reply["ack"] == 1 and reply["busy"] and agent.next_time() == pytest.approx(0.5)
    # The same command again (a retry) does nothing more.
    agent.handle({"type": "step", "seq": 2, "target": 1, "distance": 1.0, "cell": [1, 0]}, 0.1)
    [done] = agent.advance(0.5)
    assert (done["waypoint"], done["cell"], done["sensor"], done["busy"]) == (1, [1, 0], INTERSECTION, False)
    # A stale step for a waypoint already passed is ignored; a turn changes the heading.
    agent.handle({"type": "step", "seq": 3, "target": 1, "distance": 1.0, "cell": [1, 0]}, 0.6)
    assert agent.pose.waypoint == 1 and agent.action is None
    replies = agent.handle({"type": "turn", "seq": 4, "heading": 2}, 0.7)
    assert replies[-1]["heading"] == 2 and replies[-1]["ack"] == 4
    assert agent.handle({"type": "wait", "seq": 5}, 0.8)[-1]["activity"] == "waiting"
    assert agent.realised_breakpoints(1.0) == ((0.0, 0.0), (0.5, 1.0), (1.0, 1.0))


# -- the arbiter ------------------------------------------------------------------------


def test_arbiter_never_grants_more_than_p_and_respects_switch_time():
    rng = np.random.default_rng(3)
    for trial in range(200):
        p = int(rng.integers(1, 4))
        switch = float(rng.choice([0.0, 1.0]))
        arbiter = AttentionArbiter(p, switch)
        now = 0.0
        for _ in range(60):
            now += float(rng.uniform(0, 1))
            robot = f"r{int(rng.integers(0, 6))}"
            if robot in arbiter.grants and rng.random() < 0.6:
                arbiter.release(robot, now)
            else:
                arbiter.request(robot, 0, priority=(float(rng.uniform(0, 10)), 0), now=now)
            arbiter.grant_ready(now)
            assert len(arbiter.grants) <= p
        arbiter.close(now)
        assert arbiter.max_supervised <= p
        by_operator: dict[int, list] = {}
        for a in arbiter.attention:
            by_operator.setdefault(a.operator, []).append(a)
        for entries in by_operator.values():
            entries.sort(key=lambda a: a.start)
            for prev, nxt in zip(entries, entries[1:]):
                gap = 0.0 if prev.robot == nxt.robot else switch
                assert nxt.start >= prev.end + gap - 1e-9


def test_arbiter_serves_waiting_robots_in_plan_order():
    arbiter = AttentionArbiter(1)
    for name, planned in [("c", 9.0), ("a", 1.0), ("b", 5.0)]:
        arbiter.request(name, 0, priority=(planned, 0), now=0.0)
    order = []
    for t in range(3):
        [grant] = arbiter.grant_ready(float(t))
        order.append(grant.robot)
        arbiter.release(grant.robot, float(t) + 0.5)
    assert order == ["a", "b", "c"]


# -- the controller in simulation -------------------------------------------------------


def test_without_faults_the_run_is_the_plan(figure4_plan):
    run = run_plan(figure4_plan, FaultModel(latency=0.0), rng=np.random.default_rng(0))
    assert run.completed and run.violations == () and run.execution.replans == 0
    assert run.makespan == pytest.approx(figure4_plan.makespan)
    for planned, realised in zip(figure4_plan.policies, run.policies):
        assert realised.finish_time == pytest.approx(planned.finish_time)
    assert run.max_supervised == 1


def test_with_message_latency_the_run_lags_by_at_most_the_round_trips(figure4_plan):
    run = run_plan(figure4_plan, FaultModel(latency=0.01), rng=np.random.default_rng(0))
    steps = max(len(route_for(r).positions) for r in figure4_plan.robots)
    assert run.completed and figure4_plan.makespan <= run.makespan <= figure4_plan.makespan + 2 * 0.01 * 3 * steps


def test_early_robots_wait_at_the_segment_boundary(figure4_plan):
    fast = FaultModel(speed_factor=2.0, latency=0.0)
    run = run_plan(figure4_plan, FaultModel(latency=0.0), rng=np.random.default_rng(0), robot_faults={"r3": fast},
                   options=ControllerOptions(replan_threshold=None))
    assert run.completed and run.violations == ()
    r3 = [r.name for r in figure4_plan.robots].index("r3")
    planned_entry = figure4_plan.policies[r3].departure(20.0)
    realised_entry = run.policies[r3].departure(20.0)
    assert realised_entry == pytest.approx(planned_entry)  # there early, went in on time
    assert run.execution.waiting["r3"] > 0


@pytest.fixture
def controllers(monkeypatch):
    """The controllers that run_plan makes, to look inside them afterwards."""
    made: list[Controller] = []

    class Recording(Controller):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(simulate_module, "Controller", Recording)
    return made


def _shifted(robot: Robot, x0: float) -> tuple:
    """The robot's critical segments still ahead of arc length x0, from x0 (by hand, not merge_segments)."""
    return tuple((max(s - x0, 0.0), f - x0) for s, f in robot.critical if f > x0 + 1e-6)


def test_replanning_triggers_on_drift(figure4_plan, controllers):
    slow = {"r1": FaultModel(speed_factor=0.5, latency=0.0)}
    rng = np.random.default_rng(1)
    replanned = run_plan(figure4_plan, FaultModel(latency=0.0), rng=rng, robot_faults=slow, options=ControllerOptions(replan_threshold=3.0))
    fixed = run_plan(figure4_plan, FaultModel(latency=0.0), rng=rng, robot_faults=slow, options=ControllerOptions(replan_threshold=None))
    assert replanned.execution.replans >= 1 and fixed.execution.replans == 0
    assert replanned.completed and fixed.completed and replanned.violations == fixed.violations == ()
    controller = controllers[0]
    adopted = [h for h in controller.history if h.adopted]
    assert len(adopted) == replanned.execution.replans
    robots = {r.name: r for r in figure4_plan.robots}
    for h in controller.history:  # every problem: what is left from where the robots were
        for r in h.problem.robots:
            x0 = h.positions[r.name]
            assert r.length == pytest.approx(robots[r.name].length - x0) and r.critical == _shifted(robots[r.name], x0)
    first = adopted[0]
    x0 = first.positions["r1"]
    assert 0 < x0 < 60 and "r1" in first.reason
    [r1] = [r for r in first.problem.robots if r.name == "r1"]
    assert r1.length == 60 - x0 and r1.critical[-1] == (44 - x0, 50 - x0)  # shifted, not dropped
    assert any(s < h.positions["r1"] < f for h in controller.history for s, f in robots["r1"].critical), "never re-planned inside a segment"
    # The late robot's planned entry into its last segment moved with the re-plans: later than
    # planned (50) and reachable from where it was at the last re-plan.
    last = adopted[-1]
    planned_entry = figure4_plan.policies[0].departure(44.0)
    assert planned_entry == 50.0
    assert controller.tracks["r1"].planned_departure(44.0) >= last.time + (44.0 - last.positions["r1"]) - 1e-6 > planned_entry + 3


def test_remaining_problem_is_built_from_where_robots_are(figure4_plan):
    controller = Controller(figure4_plan, ControllerOptions(replan_threshold=3.0))
    r1, r2, r3 = (controller.tracks[n] for n in ("r1", "r2", "r3"))
    r1.waypoint = r1.route.positions.index(8.0)  # inside its first segment (5, 12), holding the operator
    controller.arbiter.request("r1", 0, priority=(0.0, 0), now=0.0)
    assert [g.robot for g in controller.arbiter.grant_ready(0.0)] == ["r1"]
    r2.waypoint = r2.route.positions.index(13.0)  # stopped mid-route, before its segments
    r3.finished_at = 10.0
    problem, active = controller.remaining_problem(20.0)
    assert problem.operators == 1 and [t.robot.name for t in active] == ["r1", "r2"]
    assert [(r.name, r.length, r.critical) for r in problem.robots] == [
        ("r1", 52.0, ((0.0, 4.0), (10.0, 18.0), (36.0, 42.0))),  # cut to start at 0
        ("r2", 45.0, ((2.0, 11.0), (23.0, 27.0), (32.0, 39.0))),
    ]
    # At most one robot with critical work left: nothing to re-plan.
    r2.waypoint = r2.route.last
    assert controller.remaining_problem(20.0) is None


def test_replan_leaves_out_operators_held_by_failed_robots():
    plan = solve(problem(2, (20, [(2, 6)]), (20, [(4, 8), (12, 14)]), (20, [(5, 9), (15, 17)])), "greedy")
    controller = Controller(plan, ControllerOptions(replan_threshold=3.0))
    r1, r2, r3 = (controller.tracks[n] for n in ("r1", "r2", "r3"))
    r1.waypoint = 3
    controller.arbiter.request("r1", 0, priority=(0.0, 0), now=0.0)
    controller.arbiter.grant_ready(0.0)
    r1.failure = RobotFailure("r1", 3.0, 3, "here", "lost the line")
    problem_, active = controller.remaining_problem(3.0)
    assert problem_.operators == 1 and [r.name for r in problem_.robots] == ["r2", "r3"]
    controller.arbiter.request("r2", 0, priority=(0.0, 1), now=0.0)
    controller.arbiter.grant_ready(0.0)
    r2.failure = RobotFailure("r2", 3.0, 0, "here", "lost the line")
    r3.waypoint = 0
    assert controller.remaining_problem(3.0) is None  # no operator left: no re-plan (the run reports the blocked robots)


def test_a_replan_that_pauses_a_robot_inside_its_segment_is_discarded(figure4_plan, monkeypatch):
    import attnplan.planning.planner

    controller = Controller(figure4_plan, ControllerOptions(replan_threshold=3.0))
    r1 = controller.tracks["r1"]
    r1.waypoint = r1.route.positions.index(8.0)
    controller.arbiter.request("r1", 0, priority=(0.0, 0), now=0.0)
    controller.arbiter.grant_ready(0.0)
    before = {n: t.policy for n, t in controller.tracks.items()}
    real_solve = attnplan.planning.planner.solve

    def pausing(problem_, solver, **options):
        plan = real_solve(problem_, solver, **options)
        length = problem_.robots[0].length  # r1: waits 5 s where it stands, inside its segment
        return dataclasses.replace(plan, policies=(Policy(((0.0, 0.0), (5.0, 0.0), (5.0 + length, length))), *plan.policies[1:]))

    monkeypatch.setattr(attnplan.planning.planner, "solve", pausing)
    controller._replan(20.0, "test")
    [attempt] = controller.history
    assert not attempt.adopted and "r1 pause inside critical segment 1" in attempt.note
    assert controller.replans == 0 and {n: t.policy for n, t in controller.tracks.items()} == before
    monkeypatch.setattr(attnplan.planning.planner, "solve", real_solve)
    controller._replan(30.0, "test")
    assert controller.history[-1].adopted and controller.replans == 1 and r1.policy != before["r1"]


def test_a_robot_stuck_without_reports_triggers_a_replan(controllers):
    # a stalls 15 s before each unit step: it reports nothing until t=16.
    plan = solve(Problem(1, (Robot("a", 10, 1, ((6, 8),)), Robot("b", 10, 1, ((6, 8),)))), "greedy")
    stalls = {"a": FaultModel(stall_prob=1.0, stall_min=15, stall_max=15, latency=0.0)}
    run = run_plan(plan, FaultModel(latency=0.0), rng=np.random.default_rng(0), robot_faults=stalls, options=ControllerOptions(replan_threshold=3.0))
    assert run.completed and run.violations == ()
    history = controllers[0].history
    assert history and history[0].adopted and history[0].time < 15 and history[0].reason.startswith("a ")
    # Once b is at its goal only a has critical work left: no more re-plans (there were 10 before).
    assert all(h.time < run.execution.finished["b"] for h in history) and run.execution.replans <= 4


_report_seq = itertools.count(1)  # reports must be fresh: every one a new seq


def _state(controller: Controller, name: str, waypoint: int, *, sensor: str = "intersection") -> dict:
    pending = controller.tracks[name].pending
    return {"type": "state", "seq": next(_report_seq), "robot": name, "ack": None if pending is None else pending["seq"], "waypoint": waypoint,
            "heading": 0, "sensor": sensor, "busy": False}


def test_no_replan_for_a_robot_late_at_its_goal(figure4_plan):
    controller = Controller(figure4_plan, ControllerOptions(replan_threshold=3.0))
    controller.start(0.0)
    r3 = controller.tracks["r3"]
    controller.on_message("r3", _state(controller, "r3", r3.route.last), 200.0)  # very late, at its goal
    assert r3.finished_at == 200.0 and controller.history == []


def test_a_failed_robot_stops_waiting():
    plan = solve(problem(1, (6, [(2, 4)]), (6, [(2, 4)])), "greedy")
    controller = Controller(plan, ControllerOptions(replan_threshold=None))
    controller.start(0.0)
    for t, k in ((1.0, 1), (2.0, 2)):
        for name in ("r1", "r2"):
            controller.on_message(name, _state(controller, name, k), t)
    [waiter] = [n for n in ("r1", "r2") if controller.tracks[n].waiting_since is not None]
    other = ({"r1", "r2"} - {waiter}).pop()
    controller.on_message(waiter, _state(controller, waiter, 2, sensor="unknown"), 3.0)  # fails while waiting
    for t, k in ((3.0, 3), (4.0, 4), (5.0, 5), (6.0, 6)):
        controller.on_message(other, _state(controller, other, k), t)
    result = controller.result()
    assert result.end_time == 6.0 and [f.robot for f in result.failures] == [waiter]
    assert result.waiting == {waiter: 1.0, other: 0.0}  # waited from 2 until it failed at 3, not until the end


def _run(makespan, waiting, *, failed=False, replans=0):
    failures = (RobotFailure("r2", 5.0, 1, "at cell (1, 0)", "lost the line"),) if failed else ()
    execution = ExecutionResult(finished={"r1": 1.0}, failures=failures, blocked=(), waiting=waiting, replans=replans,
                                max_supervised=1, attention=(), end_time=makespan or 5.0)
    return RunResult(execution, (), (), makespan, (), messages=10, lost=2)


def test_simulation_report_statistics_from_known_runs():
    runs = (
        _run(10.0, {"r1": 1.0, "r2": 2.0}, replans=1),
        _run(20.0, {"r1": 0.0, "r2": 0.0}),
        _run(None, {"r1": 4.0, "r2": 5.0}, failed=True, replans=2),  # not completed: no makespan
        _run(30.0, {"r1": 3.0, "r2": 0.0}),
        _run(40.0, {"r1": 0.5, "r2": 0.5}),
    )
    summary = SimulationReport(runs, operators=1, planned_makespan=9.0).summary()
    assert summary["runs"] == 5 and summary["completed"] == 4
    assert summary["mean_makespan"] == 25.0  # completed runs only
    assert summary["p95_makespan"] == pytest.approx(38.5)  # numpy's linear percentile: 30 + 0.85 * (40 - 30)
    assert summary["p95_makespan"] == pytest.approx(float(np.percentile([10, 20, 30, 40], 95)))
    assert summary["mean_waiting"] == pytest.approx((3 + 0 + 9 + 3 + 1) / 5)  # every run, all robots summed
    assert summary["replans"] == 3 and summary["messages"] == 50 and summary["lost_messages"] == 10
    assert summary["failures"] == [{"run": 3, "report": "robot r2 failed at t=5.000 at cell (1, 0): lost the line"}]
    assert SimulationReport(runs[2:3], 1, 9.0).summary()["mean_makespan"] is None


def test_a_robot_that_loses_the_line_is_reported_with_its_place(figure4_plan):
    lost = {"r2": FaultModel(failure_prob=1.0)}
    run = run_plan(figure4_plan, FaultModel(), rng=np.random.default_rng(0), robot_faults=lost)
    assert not run.completed
    [failure] = run.failures
    assert failure.robot == "r2" and failure.waypoint == 0 and "lost the line" in failure.reason
    assert "robot r2 failed" in str(failure) and "at cell (0, 0)" in str(failure)
    assert set(run.execution.finished) == {"r1", "r3"}  # the others finish the mission


def test_a_stalled_robot_is_declared_failed_after_the_stall_timeout(figure4_plan):
    stuck = {"r1": FaultModel(stall_prob=1.0, stall_min=1000.0, stall_max=1000.0)}
    run = run_plan(figure4_plan, FaultModel(), rng=np.random.default_rng(0), robot_faults=stuck, options=ControllerOptions(stall_timeout=20.0))
    [failure] = run.failures
    assert failure.robot == "r1" and "no progress for 20" in failure.reason and failure.time == pytest.approx(20.0, abs=1.5)


def test_a_failed_robot_holding_the_only_operator_blocks_the_others_and_says_so():
    # Both segments start at 0: whoever goes first is granted the operator and loses the
    # line on its first step, inside its segment; the operator stays with it.
    plan = solve(problem(1, (6, [(0, 4)]), (6, [(0, 2)])), "greedy")
    run = run_plan(plan, FaultModel(failure_prob=1.0), rng=np.random.default_rng(0))
    [failure] = run.failures
    [blocked] = run.execution.blocked
    other = ({"r1", "r2"} - {failure.robot}).pop()
    assert blocked.startswith(f"robot {other} blocked at cell (0, 0)") and f"held by failed robot(s) {failure.robot}" in blocked
    assert run.violations == () and not run.completed


def test_the_watchdog_bounds_every_run(figure4_plan):
    run = run_plan(figure4_plan, FaultModel(), rng=np.random.default_rng(0), options=ControllerOptions(watchdog=10.0))
    assert run.execution.aborted and not run.completed
    assert {f.robot for f in run.failures} == {"r1", "r2", "r3"} and all("watchdog" in f.reason for f in run.failures)


@pytest.mark.slow
def test_invariant_holds_in_1000_randomised_fault_runs():
    rng = np.random.default_rng(2026)
    plans = []
    for _ in range(20):
        p = random_problem(int(rng.integers(2, 6)), int(rng.integers(1, 3)), rng=rng, length=(8.0, 25.0),
                           segment_length=(1.0, 5.0), switch_time=float(rng.choice([0.0, 0.5])))
        plans.append(solve(p, "greedy", time_limit=0.2))
    completed = 0
    for k in range(1000):
        r = np.random.default_rng([2026, k])
        plan = plans[k % len(plans)]
        faults = FaultModel(
            speed_noise=float(r.uniform(0, 0.4)), message_loss=float(r.uniform(0, 0.3)),
            stall_prob=float(r.uniform(0, 0.05)), failure_prob=float(r.choice([0.0, 0.01])),
        )
        run = run_plan(plan, faults, rng=r, options=ControllerOptions(replan_threshold=float(r.choice([3.0, 10.0])), seed=k))
        assert run.max_supervised <= plan.operators, k
        assert run.violations == (), (k, run.violations)
        assert run.execution.end_time < 20 * plan.makespan + 100 + 1e-6  # the watchdog bound
        if run.completed:
            completed += 1
            assert set(run.execution.finished) == {r_.name for r_ in plan.robots}
        else:
            reported = {f.robot for f in run.failures} | {line.split()[1] for line in run.execution.blocked}
            assert reported | set(run.execution.finished) == {r_.name for r_ in plan.robots}, k
    assert completed >= 600  # failures are 1% per step in half the runs


def test_simulate_reports_and_timelines(figure4_plan):
    report = simulate(figure4_plan, 8, FaultModel(speed_noise=0.2, message_loss=0.1, stall_prob=0.05), seed=4)
    summary = report.summary()
    assert summary["runs"] == 8 and summary["completed"] == 8 and summary["violations"] == 0
    assert len(summary["max_supervised"]) == 8 and max(summary["max_supervised"]) <= 1
    assert summary["mean_makespan"] >= summary["planned_makespan"] * 0.5
    timelines = realised_timelines(report)
    assert len(timelines) == 8
    policies, attention = timelines[0]
    assert len(policies) == 3 and {a.robot for a in attention} == {"r1", "r2", "r3"}
    # Same seed, same runs.
    again = simulate(figure4_plan, 8, FaultModel(speed_noise=0.2, message_loss=0.1, stall_prob=0.05), seed=4)
    assert again.summary() == summary


def test_realised_plan_round_trips_through_the_plan_file(figure4_plan, tmp_path):
    run = run_plan(figure4_plan, FaultModel(speed_noise=0.1), rng=np.random.default_rng(0))
    plan = realised_plan(figure4_plan, run, stats={"run": 1})
    write_plan(plan, tmp_path / "trace.json")
    loaded = load_plan(tmp_path / "trace.json")
    assert loaded.solver == "realised" and loaded.status == "feasible"
    assert loaded.stats["planned_makespan"] == figure4_plan.makespan and loaded.stats["run"] == 1
    assert loaded.policies == run.policies


def test_workspace_plan_executes_along_its_grid_path(tmp_path):
    assert main(["generate", "--robots", "4", "--operators", "1", "--size", "16x16", "--seed", "2", "-o", str(tmp_path / "s.yaml"), "-q"]) == 0
    assert main(["solve", str(tmp_path / "s.yaml"), "-o", str(tmp_path / "s.plan.json"), "--time-limit", "2", "-q"]) == 0
    plan = load_plan(tmp_path / "s.plan.json")
    report = simulate(plan, 5, FaultModel(speed_noise=0.2, message_loss=0.1), seed=1)
    assert report.completed == 5 and report.summary()["violations"] == 0


# -- the command line -------------------------------------------------------------------


@pytest.fixture
def plan_file(tmp_path, figure4_plan):
    path = tmp_path / "f4.plan.json"
    write_plan(figure4_plan, path)
    return path


def test_cli_simulate_json(plan_file, tmp_path, capsys):
    trace = tmp_path / "trace.json"
    code = main(["simulate", str(plan_file), "--runs", "5", "--speed-noise", "0.2", "--message-loss", "0.1", "--stall-prob", "0.02",
                 "--seed", "3", "--replan-threshold", "4", "--json", "--trace", str(trace)])
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    for key in ("runs", "completed", "operators", "max_supervised", "violations", "planned_makespan", "mean_makespan", "p95_makespan", "replans"):
        assert key in data
    assert data["runs"] == 5 and data["operators"] == 1 and data["violations"] == 0
    assert load_plan(trace).solver == "realised"


def test_cli_simulate_text_report(plan_file, capsys):
    assert main(["simulate", str(plan_file), "--runs", "3", "--speed-noise", "0.1"]) == 0
    out = capsys.readouterr().out
    assert "runs 3" in out and "violations 0" in out and "most robots supervised at once: 1 in 3 runs" in out
    assert "over the 3 completed runs" in out and "mean over all 3 runs" in out


def test_cli_simulate_bad_input_is_one_line(tmp_path, plan_file, capsys):
    assert main(["simulate", str(tmp_path / "missing.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no such" in err
    data = json.loads(plan_file.read_text())
    data["robots"][0]["policy"] = [[0, 0], [1, 60]]  # far too fast
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    assert main(["simulate", str(bad)]) == 2
    assert "not a valid plan" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["simulate", str(plan_file), "--message-loss", "2"])
    with pytest.raises(SystemExit):  # every message lost: nothing could ever run
        main(["simulate", str(plan_file), "--message-loss", "1"])
    assert "must be in [0, 1)" in capsys.readouterr().err


def test_simulate_refuses_a_lane_too_long_to_execute_in_one_line(tmp_path, capsys):
    plan = solve(problem(1, (1e9, [(5, 10)]), (20, [(5, 10)])), "greedy")
    path = tmp_path / "long.plan.json"
    write_plan(plan, path)
    assert main(["simulate", str(path), "--runs", "1"]) == 2  # before: MemoryError building 1e9 waypoints
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "robot r1: a lane of length 1e+09 is too long to execute" in err and "at most 100,000" in err
    # At the limit it still runs.
    assert route_for(Robot("r", 100_000.0, 1.0, ((5.0, 10.0),))).last == 100_000


def test_a_robot_of_length_zero_is_at_its_goal_from_the_start():
    from attnplan.execution.robot import FaultModel
    from attnplan.execution.simulate import simulate
    from attnplan.model import Problem, Robot

    problem = Problem(1, (Robot("still", 0.0), Robot("mover", 6.0, 1.0, ((2.0, 4.0),))))
    report = simulate(solve(problem, "greedy"), 3, FaultModel(speed_noise=0.1), seed=2)
    assert report.completed == 3 and report.summary()["failures"] == []
    assert all(run.execution.finished["still"] == 0.0 for run in report.runs)
