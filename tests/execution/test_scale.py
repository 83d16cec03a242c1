"""Execution at fleet scale (issue 16): the controller's deadline heaps and counts agree with a
scan of every robot at every event, and the arbiter that remembers finding nothing grants as
one that always looks; runs are the same on any number of processes, and Ctrl-C stops them
cleanly; a run past its wall-clock limit is stopped and reported; busy robots are polled less
and less often."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from attnplan.cli import RunsProgressBar, main
from attnplan.execution.arbiter import AttentionArbiter
from attnplan.execution.controller import Controller, ControllerOptions
from attnplan.execution.robot import FaultModel
from attnplan.execution.simulate import Confirmations, SimulatedMission, run_plan, simulate
from attnplan.experiments.sweep import SweepProgress
from attnplan.instances import random_problem, random_scenario
from attnplan.io import load_problem, write_plan
from attnplan.model import Distribution, Operator
from attnplan.planning.planner import solve
from attnplan.planning.shared_map import plan_shared_map

EXAMPLES = Path(__file__).parents[2] / "examples"
FAULTS = FaultModel(speed_noise=0.2, message_loss=0.1, stall_prob=0.02, failure_prob=0.002)


def scanned_deadline(c: Controller) -> float | None:
    """``next_deadline`` the slow way: every robot's timeouts, looked at one by one."""
    if c.done:
        return None
    times = [c.watchdog]
    threshold = c.options.replan_threshold
    floor = max(c.last_drift_check + max(threshold or 0.0, c.options.ack_timeout), c.last_replan + (threshold or 0.0))
    for t in c.tracks.values():
        if not t.active:
            continue
        if not t.connected:
            if t.lost_since is not None:
                times.append(t.lost_since + c.options.reconnect_timeout)
            continue
        if t.pending is not None:
            times.append(t.deadline)
        times += [x for x in (t.hold_until, t.check_until) if x is not None]
        if threshold is not None and t.check_until is None and t.hold_until is None:
            if t.pending is not None and t.pending["type"] == "step":
                times.append(max(t.planned_departure(t.route.positions[t.pending["target"]]) + threshold, floor))
            elif t.robot.name in c.arbiter.waiting:
                times.append(max(t.planned_departure(t.route.positions[t.waypoint]) + threshold, floor))
    a = c.arbiter
    if a.waiting:  # an operator's switch ends or a shift starts
        later = [a.free_at[o] + a.switch_time for o in range(a.operators) if not a.busy[o]]
        later += [s for o in a.team if o.available for s, _ in o.available]
        times += [min(t for t in later if t > c.now + 1e-9)] if any(t > c.now + 1e-9 for t in later) else []
    if c.options.confirm_timeout is not None:
        times += [g.offered_at[o] + c.options.confirm_timeout for g in a.grants.values() for o in g.operators if o not in g.confirmed_at]
    return min(times)


def scanned_counts(c: Controller) -> list[int]:
    live = [t for t in c.tracks.values() if t.active]
    idle = [t for t in live if t.pending is None and t.hold_until is None]
    waits = [t for t in idle if t.robot.name in c.arbiter.waiting]
    behind = [t for t in idle if t.connected and t.blocked_by is not None]
    settled = [t for t in idle if t.connected and (t.blocked_by is not None or t.robot.name in c.arbiter.waiting)]
    return [len(live), len(settled), len(behind), len(waits)]


def follow(plan, options=ControllerOptions(), *, seed=0, confirmations=None) -> int:
    """Step one noisy run, comparing the heaps and counts with the scans after every event."""
    mission = SimulatedMission(plan, FAULTS, rng=np.random.default_rng(seed), options=options, confirmations=confirmations)
    c = mission.controller
    events = 0
    while not mission.done and mission.next_time() is not None:
        mission.step()
        events += 1
        due = c.next_deadline()
        assert due == scanned_deadline(c), f"event {events} at t={mission.now}"
        assert c._counts == scanned_counts(c)
        assert c.arbiter.in_use == sum(len(g.operators) for g in c.arbiter.grants.values()) <= plan.operators
        assert set(c.followers) >= {t.blocked_by for t in c.tracks.values() if t.blocked_by is not None}
        assert all(t.robot.name in c.followers[t.blocked_by] for t in c.tracks.values() if t.blocked_by is not None)
    run = mission.finish()
    assert run.violations == () and run.collisions == ()
    return events


def test_heaps_and_counts_match_a_scan_of_every_robot_at_every_event():
    plan = solve(random_problem(12, 2, rng=np.random.default_rng(5), switch_time=0.5), "greedy")
    events = sum(follow(plan, ControllerOptions(replan_threshold=3.0), seed=s) for s in range(2))
    assert events > 2000


def test_heaps_match_the_scan_for_robots_that_share_a_map_and_for_confirmed_named_operators():
    shared = plan_shared_map(random_scenario(6, 1, rng=np.random.default_rng(2), width=14, height=14))
    follow(shared, seed=1)
    team = solve(load_problem(EXAMPLES / "team12.yaml"), "greedy")
    follow(team, ControllerOptions(confirm_timeout=4.0), seed=2, confirmations=Confirmations(Distribution.lognormal(2.0, 0.8), miss=0.4))


@pytest.mark.parametrize("seed", range(3))
def test_the_arbiter_that_remembers_finding_nothing_grants_as_one_that_always_looks(seed):
    rng = np.random.default_rng(seed)
    team = (Operator("a", frozenset({"x"}), ((0.0, 30.0), (45.0, 200.0))), Operator("b", frozenset({"y"})),
            Operator("c", frozenset({"x", "y"}), ((10.0, 200.0),)), Operator("d", frozenset()))
    switch = float(rng.choice([0.5, 2.0]))
    arbiters = [AttentionArbiter(4, switch, team=team) for _ in range(2)]
    now, granted = 0.0, [[], []]
    for _ in range(400):
        now += float(rng.choice([0.0, 0.1, 0.7, 3.0]))
        robot, action = f"r{int(rng.integers(12))}", rng.random()
        able = tuple(sorted(rng.choice(4, size=int(rng.integers(1, 4)), replace=False).tolist())) if rng.random() < 0.7 else None
        ask = dict(priority=(float(rng.random()), 0), now=now, able=able, count=int(rng.choice([1, 1, 2])), duration=float(rng.uniform(1, 8)))
        segment, pick = int(rng.integers(3)), float(rng.random())
        for arbiter in arbiters:  # the same step for both
            if action < 0.5 and robot not in arbiter.grants:
                arbiter.request(robot, segment, **ask)
            elif action < 0.8 and arbiter.grants:
                arbiter.release(sorted(arbiter.grants)[int(pick * len(arbiter.grants))], now)
        arbiters[1]._nothing_until = (-1, -math.inf)  # this one always looks
        for k, arbiter in enumerate(arbiters):
            granted[k].append(sorted((g.robot, tuple(g.operators)) for g in arbiter.grant_ready(now)))
        assert granted[0][-1] == granted[1][-1] and arbiters[0].waiting.keys() == arbiters[1].waiting.keys()
    assert sum(len(g) for g in granted[0]) > 20  # it did grant, often


def test_a_disconnected_robot_has_only_its_reconnection_deadline():
    plan = solve(random_problem(3, 1, rng=np.random.default_rng(1)), "greedy")
    c = Controller(plan, ControllerOptions(reconnect_timeout=40.0))
    c.start(0.0)
    for k, robot in enumerate(plan.robots):
        c.on_disconnect(robot.name, 1.0 + k)
        assert c.next_deadline() == scanned_deadline(c)
    assert c.next_deadline() == 41.0  # the commands in flight wait for the robots to come back
    c.on_connect(plan.robots[0].name, 2.0)
    assert c.next_deadline() == scanned_deadline(c) == 42.0
    c.on_timer(42.0)
    assert c.tracks[plan.robots[1].name].failure is not None and "disconnected" in c.tracks[plan.robots[1].name].failure.reason
    assert c.next_deadline() == scanned_deadline(c)


@pytest.mark.slow
def test_the_same_runs_whatever_the_number_of_processes():
    plan = solve(load_problem(EXAMPLES / "random16.yaml"), "greedy")
    one = simulate(plan, 6, FAULTS, seed=9)
    two = simulate(plan, 6, FAULTS, seed=9, workers=2)
    assert one.summary() == two.summary()
    assert [r.policies for r in one.runs] == [r.policies for r in two.runs]
    # Run k is seeded by k alone: the first runs of a longer simulation are the same runs.
    assert [r.makespan for r in simulate(plan, 3, FAULTS, seed=9).runs] == [r.makespan for r in one.runs[:3]]


def test_a_run_past_its_time_limit_is_stopped_judged_and_reported(tmp_path, capsys):
    plan = solve(load_problem(EXAMPLES / "random16.yaml"), "greedy")
    run = run_plan(plan, FAULTS, rng=np.random.default_rng(0), time_limit=0.0)
    assert run.timed_out and not run.completed and run.violations == ()
    assert run.execution.aborted.startswith("time limit") and len(run.failures) == len(plan.robots)
    assert run.execution.end_time < plan.makespan  # stopped early, not run to the end
    write_plan(plan, tmp_path / "p.json")
    code = main(["simulate", str(tmp_path / "p.json"), "--runs", "2", "--run-time-limit", "1e-9", "--speed-noise", "0.2", "-q"])
    out = capsys.readouterr().out
    assert code == 0 and "runs stopped at the time limit of 1e-09 wall seconds: 2" in out
    assert out.count("time limit: the run was stopped") == 2  # one line per run, not one per robot


def test_a_robot_busy_past_its_expected_end_is_polled_less_and_less_often():
    # a stalls 20 s before its one step: the controller keeps asking, but not 80 times.
    plan = solve(random_problem(2, 1, rng=np.random.default_rng(3), length=(3.0, 3.0), segments=(0, 0)), "greedy")
    stall = {plan.robots[0].name: FaultModel(stall_prob=1.0, stall_min=20, stall_max=20, latency=0.0)}
    queries = []
    mission = SimulatedMission(plan, FaultModel(latency=0.0), rng=np.random.default_rng(0), robot_faults=stall,
                               options=ControllerOptions(replan_threshold=None, stall_timeout=100.0))
    original = mission._to_robots

    def counting(now, outgoing):
        queries.extend(now for name, m in outgoing if m["type"] == "query" and name == plan.robots[0].name)
        original(now, outgoing)

    mission._to_robots = counting
    mission.run()
    assert mission.finish().completed
    during = [t for t in queries if t < 20.0]
    assert 6 <= len(during) <= 15
    gaps = np.diff(during)
    assert gaps.max() <= ControllerOptions().query_interval + 1e-9 and gaps[0] < gaps[-1]


def test_the_progress_bar_keeps_quiet_on_short_jobs(capsys):
    import io

    stream = io.StringIO()
    bar = RunsProgressBar(stream, silent=2.0)
    bar(SweepProgress(done=5, total=10, skipped=0, failed=0, elapsed=1.0, finished_now=5))
    assert stream.getvalue() == ""
    bar(SweepProgress(done=10, total=10, skipped=0, failed=0, elapsed=4.0, finished_now=10))
    assert "10/10 runs  2.50 runs/s" in stream.getvalue()


@pytest.mark.parametrize("workers", [0, -1])
def test_workers_must_be_positive(tmp_path, capsys, workers):
    plan = solve(random_problem(2, 1, rng=np.random.default_rng(3)), "greedy")
    write_plan(plan, tmp_path / "p.json")
    with pytest.raises(SystemExit) as stop:
        main(["simulate", str(tmp_path / "p.json"), "--workers", str(workers)])
    assert stop.value.code == 2 and "--workers" in capsys.readouterr().err


@pytest.mark.slow
def test_ctrl_c_stops_a_simulation_on_several_processes_at_once_and_cleanly(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    plan = solve(load_problem(EXAMPLES / "random16.yaml"), "greedy")
    write_plan(plan, tmp_path / "p.json")
    proc = subprocess.Popen([sys.executable, "-m", "attnplan", "simulate", str(tmp_path / "p.json"), "--runs", "5000", "--workers", "2",
                             "--speed-noise", "0.2", "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(4.0)  # the workers are up and running chunks
    proc.send_signal(signal.SIGINT)
    started = time.monotonic()
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and time.monotonic() - started < 10
    assert "Traceback" not in err and out == ""
