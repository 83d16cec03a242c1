"""Composed plans through execution (issue 27): robots with bodies and acceleration limits on a
shared map, a lane robot with limits beside them, named operators with skills and a shift
break, a switch time, a zone asking for two operators and a check, a lane segment with a
check; nominal, with a margin and robust. Each runs in the simulator under faults (speed
noise 0.2, message loss 0.1, stalls 0.02), with simulated and with console confirmations,
over TCP to robot processes and over VDA 5050 (the in-process bus here; the broker and AGV
processes in tests/execution/vda5050/test_cli.py): every run completes with 0 violations and 0
collisions, judged by the independent checker on the realised motion.

Also the two failures the composed plans found, each on a mission of its own: a robot that
held an operator inside a segment while waiting there for a robot that needed that operator
(a deadlock), and a profiled plan's stop between two waypoints (a step that crept for the
whole stop and was declared stalled).
"""

from __future__ import annotations

import asyncio
import json
import threading
import urllib.request

import numpy as np
import pytest

from attnplan.check import check_plan
from attnplan.cli import main
from attnplan.execution.console import Console
from attnplan.execution.controller import ControllerOptions
from attnplan.execution.live import operator_names, run_live
from attnplan.execution.robot import FaultModel
from attnplan.execution.simulate import Confirmations, realised_collisions, realised_violations, run_plan, simulate, unconfirmed_entries
from attnplan.execution.links import serve_controller
from attnplan.execution.sessions import ControllerSession
from attnplan.io import plan_from_data, problem_from_data, write_plan
from attnplan.model import Attention, Distribution, Margin, Plan, Policy, Problem, Robot, Robustness
from attnplan.planning.application import PlanRequest, checked_plan
from attnplan.noise import DriveNoise

from .test_transport import first_line
from vda5050_bus import Bus

FAULTS = FaultModel(speed_noise=0.2, message_loss=0.1, stall_prob=0.02)
SECRET = "composed missions, every feature"

# Every feature at once: r1 and r3 brake and speed up, r2 (a forklift) only ben and cy may
# watch, ben is off from 8 s to 12 s, the crane zone needs two operators and a check where a
# robot leaves it, r4 is a lane robot (no body) with limits and a checked segment.
MISSION = {
    "operators": [
        {"name": "ana", "skills": ["agv", "crane"]},
        {"name": "ben", "skills": ["agv", "forklift", "crane"], "available": [[0, 8], [12, 1000]]},
        {"name": "cy", "skills": ["agv", "forklift", "crane"]},
    ],
    "switch_time": 1.0,
    "workspace": {
        "width": 12, "height": 7, "connectivity": 8, "obstacles": [[6, 0, 6, 2]],
        "dangerous": [[3, 0, 4, 6], {"rect": [8, 4, 9, 6], "skill": "crane", "operators": 2, "supervision": {"extra": [0.5, 1.0]}}],
    },
    "robots": [
        {"name": "r1", "start": [0, 1], "goal": [11, 1], "type": "agv", "acceleration": 0.5},
        {"name": "r2", "start": [0, 5], "goal": [11, 5], "type": "forklift"},
        {"name": "r3", "start": [0, 3], "goal": [11, 6], "type": "agv", "acceleration": 1.0, "deceleration": 0.5},
        {"name": "r4", "length": 16, "type": "agv", "acceleration": 0.5, "critical": [[3, 6], {"span": [10, 12], "supervision": {"extra": [0.5, 1.5]}}]},
    ],
}
KINDS = {"nominal": {}, "margin": {"margin": Margin(1.0)}, "robust": {"robust": Robustness(DriveNoise(0.2), scenarios=100)}}


@pytest.fixture(scope="module")
def scenario():
    return problem_from_data(MISSION)


@pytest.fixture(scope="module")
def plans(scenario):
    """The mission planned three ways (shortest routes: how routes are chosen is not what
    execution tests)."""
    return {kind: checked_plan(PlanRequest(scenario, replan="none", time_limit=30.0, **options)) for kind, options in KINDS.items()}


def judge(plan: Plan, policies, attention) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Violations and collisions of a realised run, by the independent checker."""
    return realised_violations(plan, policies, attention)[0], realised_collisions(plan, policies)[0]


def test_the_plans_carry_every_feature(scenario, plans):
    for kind, plan in plans.items():
        assert check_plan(scenario, plan) == [], kind
        assert plan.robot_radius is not None and plan.robots[3].path is None  # bodies, and a lane robot beside them
        assert [p.velocities is not None for p in plan.policies] == [True, False, True, True]  # speed profiles
        assert [o.name for o in plan.team] == ["ana", "ben", "cy"] and plan.team[1].available and plan.switch_time == 1.0
        crane = [r for r in plan.robots if any(n.operators == 2 for n in r.needs)]
        assert crane and all(r.checks for r in crane) and plan.robots[3].checks  # k-operator segments, checks
    assert plans["margin"].margin == Margin(1.0) and "robust" in plans["robust"].stats


@pytest.mark.parametrize("kind", list(KINDS))
def test_simulated_runs_under_faults_complete_with_no_violation_or_collision(plans, kind):
    plan = plans[kind]
    report = simulate(plan, 20, FAULTS, seed=3, time_limit=60)
    summary = report.summary()
    assert summary["completed"] == 20 and summary["timed_out"] == 0, summary["failures"][:3]
    assert summary["violations"] == 0 and summary["collisions"] == 0, [r.violations + r.collisions for r in report.runs if r.violations or r.collisions][:2]
    assert summary["min_separation"] >= 2 * plan.robot_radius - 1e-9
    assert max(summary["max_supervised"]) <= 3


@pytest.mark.parametrize("kind", ["nominal", "robust"])
def test_simulated_operators_confirm_late_or_not_at_all_and_nobody_enters_unconfirmed(plans, kind):
    plan = plans[kind]
    confirmations = Confirmations(Distribution.lognormal(1.0, 0.5), miss=0.1)
    report = simulate(plan, 12, FAULTS, seed=5, options=ControllerOptions(confirm_timeout=5.0), confirmations=confirmations, time_limit=60)
    summary = report.summary()
    assert summary["completed"] == 12, summary["failures"][:3]
    assert summary["violations"] == 0 and summary["collisions"] == 0 and summary["unconfirmed_entries"] == 0
    assert summary["lapsed_offers"] > 0  # missed offers went to other operators
    # The crane zone's stays were confirmed by two operators each.
    log = report.runs[0].execution.log
    for robot in (r for r in plan.robots if any(n.operators == 2 for n in r.needs)):
        k = next(k for k, n in enumerate(robot.needs) if n.operators == 2)
        assert len({rec.operator for rec in log if rec.robot == robot.name and rec.segment == k and rec.confirmed is not None and not rec.dropped}) == 2


def test_the_simulate_command_runs_a_composed_plan_under_faults(plans, tmp_path, capsys):
    path = tmp_path / "plan.json"
    write_plan(plans["margin"], path)
    code = main(["simulate", str(path), "--runs", "8", "--speed-noise", "0.2", "--message-loss", "0.1", "--stall-prob", "0.02", "--json", "-q"])
    summary = json.loads(capsys.readouterr().out)
    summary = summary[0] if isinstance(summary, list) else summary
    assert code == 0 and summary["completed"] == 8 and summary["violations"] == 0 and summary["collisions"] == 0


# --- The console: operators confirm on their pages. ---


def operators_at_their_pages(urls: dict[str, str], confirmed: list) -> list[threading.Thread]:
    """Each named operator at its own page (``urls``: name -> the page's address with its
    token), in a thread: reads the pushed snapshots and confirms every offer made to it, once,
    appending (operator, robot, segment) to ``confirmed`` before it posts, until the mission
    is done."""

    def operator(name: str, url: str) -> None:
        base, token = url.split("?token=")
        stream = urllib.request.urlopen(f"{base}/events?token={token}", timeout=60)
        for raw in stream:
            line = raw.decode().strip()
            if not line.startswith("data: "):
                continue
            snapshot = json.loads(line[6:])
            me = next(o for o in snapshot["operators"] if o["name"] == name)
            pending = me["pending"]
            if pending and (name, pending["robot"], pending["segment"]) not in confirmed:
                confirmed.append((name, pending["robot"], pending["segment"]))
                body = json.dumps({"robot": pending["robot"], "segment": pending["segment"]}).encode()
                request = urllib.request.Request(f"{base}/confirm?token={token}", data=body, headers={"Content-Type": "application/json"})
                urllib.request.urlopen(request, timeout=10).read()
            if snapshot["done"]:
                return

    threads = [threading.Thread(target=operator, args=item, daemon=True) for item in urls.items()]
    for thread in threads:
        thread.start()
    return threads


@pytest.mark.slow
def test_operators_confirm_at_the_console_in_a_live_composed_mission(plans):
    """simulate --console --confirm: a live run (plan seconds at 1/50 of real time) whose robots
    enter only once every operator of their stays has clicked Confirm on its own page."""
    plan = plans["robust"]
    names = operator_names(plan)
    confirmed: list = []

    async def live():
        console = Console(names)
        await console.start("127.0.0.1", 0)
        try:
            threads = operators_at_their_pages({name: console.url(name) for name in names}, confirmed)
            await asyncio.sleep(0.3)  # the pages are open
            result = await run_live(plan, console, time_scale=0.02, faults=FAULTS, seed=4,
                                    options=ControllerOptions(confirm_timeout=30.0, stall_timeout=1e5), linger=0.3)
            return result, threads
        finally:
            await console.stop()

    result, threads = asyncio.run(live())
    for thread in threads:
        thread.join(10)
    assert result.completed, [str(f) for f in result.failures] + list(result.execution.blocked)
    assert result.violations == () and result.collisions == () and result.unconfirmed == ()
    clicks = {(robot, segment) for _, robot, segment in confirmed}
    stays = {(r.name, k) for r in plan.robots for k in range(len(r.critical))}
    assert stays <= clicks  # every stay was confirmed at a page
    assert len([c for c in confirmed if c[1:] in {(r.name, k) for r in plan.robots for k, n in enumerate(r.needs) if n.operators == 2}]) >= 4


# --- TCP: robot processes on real sockets. ---


@pytest.mark.slow
def test_a_composed_mission_over_tcp_with_robot_processes_and_console_confirmations(plans, processes):
    """The controller's session over TCP (in this process, to judge what the robots reported),
    four ``attnplan robot`` processes with speed noise and stalls, operators confirming on
    their console pages: the mission completes, and the motion as the robots reported it has
    no violation and no collision."""
    plan = plans["nominal"]
    names = operator_names(plan)
    session = ControllerSession(plan, SECRET.encode(), time_scale=0.04, options=ControllerOptions(confirm_timeout=30.0, stall_timeout=1e5))
    console = Console(names)
    listening = threading.Event()
    address: dict = {}
    outcome: dict = {}
    confirmed: list = []

    def run() -> None:
        try:
            outcome["result"] = asyncio.run(serve_controller(
                session, "127.0.0.1", 0, on_listening=lambda host, port: (address.update(port=port), listening.set()),
                connect_timeout=40, console=console, console_address=("127.0.0.1", 0),
            ))
        except BaseException as exc:  # reported below
            outcome["error"] = exc
            listening.set()

    controller = threading.Thread(target=run, daemon=True)
    controller.start()
    assert listening.wait(20) and "error" not in outcome, outcome
    operators = operators_at_their_pages({name: console.url(name) for name in names}, confirmed)
    robots = [
        processes.start("robot", robot.name, "--connect", f"127.0.0.1:{address['port']}", "--speed-noise", "0.2", "--stall-prob", "0.02",
                        "--seed", str(k), "-q", env={"ATTNPLAN_SECRET": SECRET})
        for k, robot in enumerate(plan.robots)
    ]
    controller.join(120)
    assert not controller.is_alive() and "error" not in outcome, outcome
    for process in robots:
        assert process.wait(timeout=20) == 0, process.stderr.read()
    for thread in operators:
        thread.join(10)
    result = outcome["result"]
    assert result.completed, [str(f) for f in result.failures] + list(result.blocked)
    policies = session.realised_policies()
    assert [p.breakpoints[-1][1] for p in policies] == pytest.approx([r.length for r in plan.robots])
    assert judge(plan, policies, result.attention) == ((), ())
    assert unconfirmed_entries(plan, policies, result.log) == ()
    assert {(robot, segment) for _, robot, segment in confirmed} >= {(r.name, k) for r in plan.robots for k in range(len(r.critical))}


@pytest.mark.slow
def test_the_controller_and_robot_commands_run_a_composed_mission_with_console_confirmations(plans, processes, tmp_path):
    """attnplan controller --console --confirm and four attnplan robot processes (speed noise,
    stalls) on real sockets; every operator confirms at its own page. The command judges the
    realised run as the robots reported it and writes it (--trace), which check accepts."""
    plan = plans["margin"]
    write_plan(plan, tmp_path / "plan.json")
    (tmp_path / "secret").write_text(SECRET + "\n")
    ctl = processes.start(
        "controller", str(tmp_path / "plan.json"), "--listen", "127.0.0.1:0", "--secret-file", str(tmp_path / "secret"),
        "--time-scale", "0.04", "--connect-timeout", "40", "--stall-timeout", "100000", "--console", "127.0.0.1:0", "--confirm",
        "--trace", str(tmp_path / "realised.json"),
    )
    lines = [first_line(ctl) for _ in range(2 + len(plan.team))]
    assert lines[0].startswith("operator console") and lines[-1].startswith("listening on 127.0.0.1:"), lines
    urls = dict(line.strip().split(": ", 1) for line in lines[1:-1])
    port = int(lines[-1].split()[2].rstrip(";").rsplit(":", 1)[1])
    confirmed: list = []
    operators_at_their_pages(urls, confirmed)
    robots = [
        processes.start("robot", robot.name, "--connect", f"127.0.0.1:{port}", "--speed-noise", "0.2", "--stall-prob", "0.02",
                        "--seed", str(k), "-q", env={"ATTNPLAN_SECRET": SECRET})
        for k, robot in enumerate(plan.robots)
    ]
    out, err = ctl.communicate(timeout=120)
    assert ctl.returncode == 0, out + err
    assert "4/4 robots at their goal" in out
    assert "realised run (as the robots reported it): 0 violations, 0 collisions" in out, out
    assert (tmp_path / "realised.json").exists()
    supervised = int(out.split("most robots supervised at once ")[1].split()[0])
    assert supervised <= 3
    stays = sum(len(r.critical) for r in plan.robots) + sum(n.operators - 1 for r in plan.robots for n in r.needs)
    assert out.count("confirms watching") >= stays  # every operator of every stay, at its page
    for process in robots:
        assert process.wait(timeout=20) == 0


# --- VDA 5050: the master and simulated AGVs on the in-process bus. ---


@pytest.mark.parametrize("kind", list(KINDS))
def test_a_composed_mission_over_vda5050_through_a_lossy_bus(plans, kind):
    plan = plans[kind]
    for seed in range(2):
        bus = Bus(plan, drop=0.1, seed=seed, faults=FaultModel(speed_noise=0.2, stall_prob=0.02))
        bus.run()
        result = bus.master.result()
        assert result.completed, [str(f) for f in result.failures] + list(result.blocked)
        assert not bus.master.reports
        assert judge(plan, bus.master.realised_policies(), result.attention) == ((), ())


def test_times_that_are_numpy_numbers_go_out_as_json_numbers(plans):
    """A robust plan's re-plans give numpy times: the controller's deadlines (the drivers'
    clocks follow them) are plain floats, and the simulated AGV's states stay valid when its
    clock is numpy's (a state with a numpy speed was refused by its own message check)."""
    plan = plans["robust"]
    bus = Bus(plan, drop=0.1, seed=1, faults=FaultModel(speed_noise=0.2, stall_prob=0.02))
    for agv in bus.agvs.values():  # every AGV's clock as numpy's
        for name in ("receive", "advance"):
            method = getattr(agv, name)
            setattr(agv, name, lambda *args, _method=method, **kwargs: _method(*args[:-1], np.float64(args[-1]), **kwargs))
    deadlines: list = []
    bus.run(stop=lambda: deadlines.append(bus.master.controller.next_deadline()) and False)
    assert bus.master.result().completed
    assert {type(d) for d in deadlines} <= {float, type(None)}


# --- What the composed plans found. ---


def test_a_robot_waits_outside_a_segment_where_it_would_wait_for_a_robot_without_an_operator():
    """x and y cross one zone; y, a forklift, passes the crossing first, watched by ben, x by
    cy. y runs ten times slower than planned: when it reaches the zone ben's shift is over and
    only cy, who may watch both, is left. Had x gone in with cy, it would wait inside for y,
    and y outside for cy: a deadlock. x waits outside until y has its operator."""
    scenario = problem_from_data({
        "operators": [{"name": "cy", "skills": ["agv", "forklift"]}, {"name": "ben", "skills": ["forklift"], "available": [[0, 6]]}],
        "workspace": {"width": 7, "height": 7, "connectivity": 4, "dangerous": [[1, 1, 5, 5]]},
        "robots": [{"name": "x", "start": [0, 3], "goal": [6, 3], "type": "agv"}, {"name": "y", "start": [4, 0], "goal": [4, 6], "type": "forklift"}],
    })
    plan = checked_plan(PlanRequest(scenario, replan="none", time_limit=30.0))
    assert {(plan.team[a.operator].name, a.robot) for a in plan.attention} == {("cy", "x"), ("ben", "y")}
    events: list[str] = []
    run = run_plan(plan, rng=np.random.default_rng(0), robot_faults={"y": FaultModel(speed_factor=0.1)},
                   options=ControllerOptions(replan_threshold=None, shift_grace=0.0), on_event=lambda t, text: events.append(text))
    assert run.completed, run.execution.blocked
    assert judge(plan, run.policies, run.attention) == ((), ())
    assert any("x waits" in e and "it would wait for y, which has no operator yet" in e for e in events)
    watched = {(plan.team[a.operator].name, a.robot) for a in run.attention}
    assert watched == {("cy", "x"), ("cy", "y")}  # ben was off shift: cy watched both, one after the other


def test_a_profiled_plan_that_stops_between_two_waypoints_is_held_at_the_first():
    """A lane robot with acceleration limits that stands 40 s at 1.5 (no waypoint: waypoints
    are at whole arc lengths and segment boundaries) before it speeds up into its segment.
    The step from 1 to 2 once took the whole stop: when its arrival report was lost, the
    controller saw no progress for longer than the stall timeout and declared the robot
    failed (3 runs in 10 at 10% message loss). It waits at 1, then drives as planned."""
    robot = Robot("a", 4.0, 1.0, ((2.6, 3.5),), acceleration=1.0)
    # 0 -> 1.5 from rest to rest (1 s up to speed 1, 0.5 s cruising, 1 s braking), stand until
    # 42.5, then 1.5 -> 4 (1 s up, 1.5 s cruising: in the segment from 44.1 to 45, 1 s braking).
    policy = Policy(
        ((0.0, 0.0), (1.0, 0.5), (1.5, 1.0), (2.5, 1.5), (42.5, 1.5), (43.5, 2.0), (45.0, 3.5), (46.0, 4.0)),
        (0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0),
    )
    problem = Problem(1, (robot,))
    plan = Plan(1, 0.0, (robot,), (policy,), (Attention(0, "a", 44.1, 45.0),), 46.0, 4.0, "feasible", "hand")
    assert check_plan(problem, plan) == []
    for seed in range(10):
        run = run_plan(plan, FaultModel(message_loss=0.3), rng=np.random.default_rng(seed))
        assert run.completed, [str(f) for f in run.failures]
        assert run.makespan == pytest.approx(46.0, abs=2.5)  # as planned, give or take lost messages
        # It stood at arc length 1 for the stop, and crossed 1 -> 2 in about the plan's moving time.
        moving = [(ta, tb) for (ta, xa), (tb, xb) in zip(run.policies[0].breakpoints, run.policies[0].breakpoints[1:]) if xa < 1.5 < xb]
        assert moving and moving[0][1] - moving[0][0] < 3.0 and moving[0][0] > 40.0
        assert judge(plan, run.policies, run.attention) == ((), ())


# a crosses b's route twice: b waits (outside its zone) for a to pass (2, 1); a, inside its
# zone, waits at (3, 1) for b to pass (4, 1). Both are watched at once, by their own operators.
CROSSING = {
    "operators": 2,
    "workspace": {"width": 7, "height": 3, "connectivity": 4, "collisions": True, "dangerous": [[1, 1, 5, 2]]},
    "robots": [{"name": "a", "start": [0, 1], "goal": [6, 1]}, {"name": "b", "start": [2, 0], "goal": [4, 0]}],
}
CROSSING_PLAN = {
    "format": "attnplan.plan/1", "operators": 2, "switch_time": 0.0, "makespan": 12.0, "lower_bound": 6.0,
    "status": "feasible", "solver": "by hand", "robot_radius": 2 ** 0.5 / 4,
    "robots": [
        {"name": "a", "length": 6.0, "speed": 1.0, "critical": [[0.5, 5.5]], "path": [[x, 1] for x in range(7)],
         "policy": [[0, 0], [3, 3], [9, 3], [12, 6]]},
        {"name": "b", "length": 6.0, "speed": 1.0, "critical": [[0.5, 5.5]],
         "path": [[2, 0], [2, 1], [2, 2], [3, 2], [4, 2], [4, 1], [4, 0]], "policy": [[0, 0], [3, 0], [9, 6]]},
    ],
    "attention": [{"operator": 0, "robot": "a", "start": 0.5, "end": 11.5}, {"operator": 1, "robot": "b", "start": 3.5, "end": 8.5}],
}


def test_a_robot_goes_into_a_segment_where_it_would_wait_for_a_robot_planned_to_enter_later():
    """Inside its zone, a would wait for b, which has no operator yet; but b waits for a
    to pass first, and the plan has a go in first. Holding a outside for b (the rule of the
    test above, applied to every robot that needs an operator) was a deadlock: a waited
    outside for b, b for a, with no fault at all (bench/compose.py's 50-robot mix-05 and
    mix-15 never finished a run)."""
    scenario, plan = problem_from_data(CROSSING), plan_from_data(CROSSING_PLAN)
    assert check_plan(scenario, plan) == []
    for faults in (FaultModel(), FaultModel(speed_noise=0.2, message_loss=0.1, stall_prob=0.02)):
        for seed in range(5):
            run = run_plan(plan, rng=np.random.default_rng(seed), faults=faults, options=ControllerOptions(seed=seed))
            assert run.completed, run.execution.blocked
            assert judge(plan, run.policies, run.attention) == ((), ())


def test_when_every_robot_waits_a_robot_held_outside_lest_it_wait_inside_goes_in(monkeypatch):
    """The backstop: were the rule ever to hold every robot, the first planned of those it
    holds goes in rather than the run ending blocked."""
    from attnplan.execution.controller import Controller

    monkeypatch.setattr(Controller, "_waits_inside", lambda self, track, segment: "b" if track.robot.name == "a" else "a")
    plan = plan_from_data(CROSSING_PLAN)
    events: list[str] = []
    run = run_plan(plan, rng=np.random.default_rng(0), options=ControllerOptions(replan_threshold=None), on_event=lambda t, text: events.append(text))
    assert run.completed, run.execution.blocked
    assert "a goes on into critical segment 1: every robot waits" in events
    assert judge(plan, run.policies, run.attention) == ((), ())
