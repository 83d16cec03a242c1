"""Stale and replayed robot reports never free an operator (issue 11, section 5)."""

from __future__ import annotations

import heapq
import itertools

import numpy as np
import pytest

from attnplan.execution.controller import Controller, ControllerOptions
from attnplan.execution.protocol import MessageError
from attnplan.execution.robot import FaultModel, LineSensorFSM, Pose, RobotAgent, SimulatedDrive
from attnplan.waypoints import route_for
from attnplan.planning.planner import solve

from helpers import problem


@pytest.fixture(scope="module")
def plan():
    return solve(problem(1, (60, [(5, 12), (18, 26), (44, 50)]), (58, [(15, 24), (36, 40), (45, 52)]), (55, [(20, 30)])), "greedy")


def run_until(controller: Controller, agents: dict[str, RobotAgent], stop, limit: int = 20000) -> dict[str, list[dict]]:
    """Deliver every message at once (no latency) until ``stop()``; returns each robot's reports."""
    reports: dict[str, list[dict]] = {name: [] for name in agents}
    heap: list = []
    order = itertools.count()

    def to_controller(name: str, messages: list[dict], now: float) -> None:
        for message in messages:
            reports[name].append(message)
            for to, command in controller.on_message(name, message, now):
                to_controller(to, agents[to].handle(command, now), now)

    for to, command in controller.start(0.0):
        to_controller(to, agents[to].handle(command, 0.0), 0.0)
    for _ in range(limit):
        if stop() or controller.done:
            return reports
        for name, agent in agents.items():
            due = agent.next_time()
            if due is not None:
                heapq.heappush(heap, (due, next(order), name))
        due = controller.next_deadline()
        if due is not None:
            heapq.heappush(heap, (due, next(order), None))
        now, _, name = heapq.heappop(heap)
        heap.clear()
        if name is None:
            for to, command in controller.on_timer(now):
                to_controller(to, agents[to].handle(command, now), now)
        else:
            to_controller(name, agents[name].advance(now), now)
    raise AssertionError("the run did not get there")


def agents_for(plan) -> dict[str, RobotAgent]:
    out = {}
    for robot in plan.robots:
        route = route_for(robot)
        out[robot.name] = RobotAgent(robot.name, robot.speed, SimulatedDrive(FaultModel(), np.random.default_rng(0)),
                                     pose=Pose(0, route.cells[0], route.headings[0], 0.0), sensor=LineSensorFSM())
    return out


def test_a_replayed_state_does_not_release_a_robot_inside_its_segment(plan):
    controller = Controller(plan, ControllerOptions(replan_threshold=None))
    agents = agents_for(plan)
    r1 = controller.tracks["r1"]
    assert r1.route.positions[44] == 44.0 and r1.route.positions[50] == 50.0 and r1.route.segments[2] == (44, 50)
    reports = run_until(controller, agents, lambda: r1.waypoint == 47)
    grant = controller.arbiter.grants["r1"]
    assert grant.segment == 2  # r1 is inside [44, 50], supervised
    earlier = [m for m in reports["r1"] if m["waypoint"] in (40, 46)]
    assert earlier
    for message in earlier:  # a replay: the very bytes the robot sent before
        controller.on_message("r1", dict(message), controller.now + 0.1)
        assert controller.arbiter.grants.get("r1") is grant, f"released on a replayed state at waypoint {message['waypoint']}"
    # A report with a fresh seq but an earlier waypoint (a delayed or lying report) is no exit either.
    agents["r1"].seq += 1
    controller.on_message("r1", {**earlier[0], "seq": agents["r1"].seq}, controller.now + 0.2)
    assert controller.arbiter.grants.get("r1") is grant and r1.waypoint == 47
    # The run goes on: r1 releases its operator only once it really is at waypoint 50.
    run_until(controller, agents, lambda: "r1" not in controller.arbiter.grants)
    assert agents["r1"].pose.waypoint >= 50 and r1.waypoint >= 50
    run_until(controller, agents, lambda: False)
    result = controller.result()
    assert result.completed and result.max_supervised == 1


def test_a_state_without_a_seq_is_refused(plan):
    controller = Controller(plan, ControllerOptions(replan_threshold=None))
    controller.start(0.0)
    state = {"type": "state", "robot": "r1", "ack": None, "waypoint": 0, "heading": 0, "sensor": "intersection", "busy": False}
    with pytest.raises(MessageError, match="without seq"):
        controller.on_message("r1", state, 0.1)
    with pytest.raises(MessageError, match="seq"):
        controller.on_message("r1", {**state, "seq": "7"}, 0.1)
