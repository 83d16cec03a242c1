"""Forged VDA 5050 messages: the master believes no state that an honest AGV cannot send.

Anybody who can publish on the broker (one without ACLs, or an AGV's stolen credentials) can
speak for an AGV. The attacks of issue 26 on the in-process bus (tests/support/vda5050_bus.py): a
forged state that claims a segment's end (with forged ONLINEs, which once reset the headerId
check), a forged order update that drives an AGV into a segment without an operator, a forged
stopPause that resumes a robot under a safety stop, and states that contradict what the
master released. Each is a safety fault: the robot is stopped, keeps its operator, and the run
is not clean. Honest runs (drops, noisy drives, repeated ONLINEs) stay free of faults. Then
both attacks on real processes (attnplan broker, controller, robots) by a paho-mqtt client.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from attnplan.execution.robot import FaultModel
from attnplan.execution.simulate import realised_violations
from attnplan.execution.vda5050.messages import timestamp
from attnplan.io import write_plan
from attnplan.planning.planner import solve

from helpers import problem
from vda5050_bus import EPOCH, Bus

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def lanes():
    """The paper's Figure 4 robots: three lanes, one operator."""
    return solve(problem(1, (60, [(5, 12), (18, 26), (44, 50)]), (58, [(15, 24), (36, 40), (45, 52)]), (55, [(20, 30)])), "greedy")


def inside(robot, x: float) -> bool:
    return any(s + 1e-9 < x < f - 1e-9 for s, f in robot.critical)


class Watch:
    """Steps the bus and checks at every instant: in the master's controller no more robots
    inside critical segments than operators, each holding a grant; and (``physical``) no more
    real AGVs inside segments than operators."""

    def __init__(self, bus: Bus, plan, physical: bool = True) -> None:
        self.bus, self.plan, self.physical = bus, plan, physical
        self.robots = {r.name: r for r in plan.robots}

    def check(self) -> None:
        controller = self.bus.master.controller
        believed = [n for n, t in controller.tracks.items() if inside(t.robot, t.route.positions[t.waypoint])]
        assert len(believed) <= self.plan.operators, (self.bus.now, believed)
        assert all(n in controller.arbiter.grants for n in believed), (self.bus.now, believed, dict(controller.arbiter.grants))
        if self.physical:
            real = [n for n, a in self.bus.agvs.items() if (p := a.where(self.bus.now)) is not None and inside(self.robots[n], p["x"])]
            assert len(real) <= self.plan.operators, (self.bus.now, real)

    def run(self, stop=None, until: float = 1e4) -> None:
        while self.bus.now < until and not self.bus.master.done and not (stop and stop()):
            self.bus.step()
            self.check()


def count(bus: Bus, plan) -> int:
    """What ``controller --mqtt`` prints as the realised run's violations: the checker's on
    the run as the AGVs reported it, and the master's safety faults."""
    violations, _ = realised_violations(plan, bus.master.realised_policies(), bus.master.result().attention)
    return len(violations) + len(bus.master.reports)


def last_state(bus: Bus, name: str) -> dict:
    return next(m for t, m in reversed(bus.sent) if t == f"uagv/v2/attnplan/{name}/state")


def header(name: str, header_id: int = 0) -> dict:
    """A message header for ``name``: anybody can write one."""
    return {"headerId": header_id, "timestamp": timestamp(EPOCH), "version": "2.1.0", "manufacturer": "attnplan", "serialNumber": name}


def at_node(bus: Bus, name: str, state: dict, k: int) -> dict:
    """``state`` moved to waypoint ``k`` of its order: last node, remaining nodes and edges, position."""
    first = bus.master.agvs[name].orders[state["orderId"]].first
    seq = 2 * (k - first)
    return {**state, "lastNodeId": f"{name}-w{k}", "lastNodeSequenceId": seq,
            "nodeStates": [n for n in state["nodeStates"] if n["sequenceId"] > seq],
            "edgeStates": [e for e in state["edgeStates"] if e["sequenceId"] > seq],
            "driving": False, "agvPosition": {**state["agvPosition"], "x": float(k)}}


# -- a forged state that claims a segment's end ---------------------------------------------------

@pytest.mark.parametrize("variant", ["headerId 0 between ONLINEs", "headerId above between ONLINEs", "a forged restart (OFFLINE, ONLINE)"])
def test_a_forged_exit_is_a_fault_and_the_operator_stays(lanes, variant):
    """Issue 26: r2 inside segment 1 ([15, 24]) at 18; somebody publishes ONLINE, a state at
    24 (the segment's end) and ONLINE again. Once the operator was freed; now the state is a
    fault (stale, or further than r2 can have driven), r2 is stopped and keeps its operator."""
    events: list[str] = []
    bus = Bus(lanes, seed=3, on_event=lambda t, e: events.append(e))
    watch = Watch(bus, lanes)
    tracks = bus.master.controller.tracks
    watch.run(stop=lambda: tracks["r2"].waypoint == 18)
    assert "r2" in bus.master.controller.arbiter.grants
    real = last_state(bus, "r2")
    topic = "uagv/v2/attnplan/r2/"
    online = json.dumps({**header("r2"), "connectionState": "ONLINE"}).encode()
    if variant.startswith("a forged restart"):
        bus.inject("master", topic + "connection", json.dumps({**header("r2"), "connectionState": "OFFLINE"}).encode())
    bus.inject("master", topic + "connection", online)
    forged = {**at_node(bus, "r2", real, 24), "headerId": 0 if "0" in variant or "restart" in variant else real["headerId"] + 1}
    bus.inject("master", topic + "state", json.dumps(forged).encode())
    bus.inject("master", topic + "connection", online)
    watch.run()
    assert not any(e.startswith("r2 leaves critical segment 1") for e in events), events
    assert bus.master.reports and bus.master.reports[0].startswith("r2 "), bus.master.reports
    assert "r2" in bus.master.controller.arbiter.grants  # it keeps its operator
    assert bus.agvs["r2"].paused and bus.agvs["r2"].where(bus.now)["x"] < 24  # stopped inside, watched
    assert {f.robot for f in bus.master.result().failures} == {"r2"}
    assert count(bus, lanes) > 0


def test_a_forged_exit_just_ahead_of_the_agv_frees_nothing(lanes):
    """A forged state at the segment's end that r2, at 22, could almost reach (within the
    allowance: no fault yet) is held until an AGV at its planned speed can be there; r2's own
    next state, at 23, comes first and contradicts it: a fault, and the operator stays."""
    events: list[str] = []
    bus = Bus(lanes, seed=3, on_event=lambda t, e: events.append(e))
    watch = Watch(bus, lanes)
    watch.run(stop=lambda: bus.master.controller.tracks["r2"].waypoint == 22)
    real = last_state(bus, "r2")
    forged = {**at_node(bus, "r2", real, 24), "headerId": real["headerId"] + 1, "driving": True}
    bus.master.receive("uagv/v2/attnplan/r2/state", json.dumps(forged).encode(), bus.now)
    assert bus.master.reports == [] and bus.master.agvs["r2"].held is not None  # plausible: held, not believed
    watch.run()
    assert not any(e.startswith("r2 leaves critical segment 1") for e in events), events
    assert len(bus.master.reports) >= 1 and "r2 sent a stale state" in bus.master.reports[0], bus.master.reports
    assert "r2" in bus.master.controller.arbiter.grants and count(bus, lanes) > 0


def test_an_online_again_resets_nothing_and_an_honest_run_has_no_fault(lanes):
    """The retained ONLINE again (the master resubscribed), a duplicate: no fault, no reset."""
    bus = Bus(lanes, seed=3)
    watch = Watch(bus, lanes)
    watch.run(stop=lambda: bus.master.controller.tracks["r2"].waypoint == 18)
    agv = bus.master.agvs["r2"]
    before = agv.header
    bus.master.receive("uagv/v2/attnplan/r2/connection", json.dumps({**header("r2", 1), "connectionState": "ONLINE"}).encode(), bus.now)
    assert agv.header == before is not None
    watch.run()
    assert bus.master.result().completed and count(bus, lanes) == 0


# -- a forged order update, a forged stopPause ---------------------------------------------------

@pytest.mark.parametrize("echo", [True, False], ids=["the master hears the order topic", "a broker that keeps it from the master"])
def test_a_forged_order_update_and_a_forged_stop_pause_are_faults(lanes, echo):
    """Issue 26: r1 waits at 18, the entry of segment 2 ([18, 26]), for r2's operator. A
    forged update (orderUpdateId + 1) releases up to r1-w27; each startPause of the master is
    answered by a forged stopPause 0.2 s later. The AGV reports the update the master never
    sent (or the master hears the order, which it never published): a fault; resumed under
    the safety stop: another, and cancelOrder. It never gets through the segment; the
    controller never has it inside without an operator."""
    bus = Bus(lanes, seed=3, echo=echo)
    watch = Watch(bus, lanes, physical=False)  # the AGV does drive a few centimetres in before it is stopped
    tracks, arbiter = bus.master.controller.tracks, bus.master.controller.arbiter
    watch.run(stop=lambda: tracks["r1"].waypoint == 18 and "r1" in arbiter.waiting and not bus.agvs["r1"].driving(bus.now))
    order = next(m for t, m in reversed(bus.sent) if t.endswith("/r1/order"))
    end = max((n for n in order["nodes"] if n["released"]), key=lambda n: n["sequenceId"])
    assert end["nodeId"] == "r1-w18"
    first = bus.master.agvs["r1"].orders[order["orderId"]].first
    nodes = [{"nodeId": f"r1-w{k}", "sequenceId": 2 * (k - first), "released": True, "nodePosition": {"x": float(k), "y": 0.0, "mapId": "lane-r1"},
              "actions": []} for k in range(18, 28)]
    edges = [{"edgeId": f"r1-w{k}-r1-w{k + 1}", "sequenceId": 2 * (k - first) + 1, "released": True, "startNodeId": f"r1-w{k}",
              "endNodeId": f"r1-w{k + 1}", "maxSpeed": 10.0, "length": 1.0, "actions": []} for k in range(18, 27)]
    forged = {**header("r1", 10**6), "orderId": order["orderId"], "orderUpdateId": order["orderUpdateId"] + 1, "nodes": nodes, "edges": edges}
    bus.inject("agv", "uagv/v2/attnplan/r1/order", json.dumps(forged).encode())
    answered = set()
    while not bus.master.done:
        seen = len(bus.sent)
        bus.step()
        watch.check()
        for topic, message in bus.sent[seen:]:
            if topic.endswith("/r1/instantActions") and message["actions"][0]["actionType"] == "startPause" and message["headerId"] not in answered:
                answered.add(message["headerId"])
                resume = {**header("r1", 10**6 + message["headerId"]), "actions": [{"actionType": "stopPause", "actionId": f"x{message['headerId']}", "blockingType": "HARD"}]}
                bus.inject("agv", topic, json.dumps(resume).encode(), at=bus.now + 0.2)
    reports = bus.master.reports
    expected = "r1 was sent order" if echo else "r1 reports update"
    assert reports and reports[0].startswith(expected) and "the master never" in reports[0], reports
    # resumed once (it drives again): a fault; then cancelled, a stopPause resumes nothing
    assert len(reports) == 2 and "r1 drives under the master's safety stop" in reports[1], reports
    assert bus.agvs["r1"].where(bus.now)["x"] < 19.0  # stopped at the entry: never through [18, 26]
    assert any(m["actions"][0]["actionType"] == "cancelOrder" for t, m in bus.sent if t.endswith("/r1/instantActions"))
    assert count(bus, lanes) > 0


# -- states that contradict what the master released -----------------------------------------------

LIES = {
    "backwards": lambda bus, s: at_node(bus, "r3", s, 4),
    "an update never sent": lambda bus, s: {**s, "orderUpdateId": s["orderUpdateId"] + 1},
    "a node released past the base": lambda bus, s: {**s, "nodeStates": [{**n, "released": True} for n in s["nodeStates"]]},
    "a node never sent": lambda bus, s: {**s, "nodeStates": [{**s["nodeStates"][0], "nodeId": "elsewhere"}, *s["nodeStates"][1:]]},
    "its position back": lambda bus, s: [{**s, "agvPosition": {**s["agvPosition"], "x": 7.9}},  # on its way to 8, then back
                                          {**s, "headerId": s["headerId"] + 1, "agvPosition": {**s["agvPosition"], "x": 7.2}}],
    "a jump": lambda bus, s: at_node(bus, "r3", s, 11),
    "an order never given": lambda bus, s: {**s, "orderId": "r3-forged", "driving": True},
}

WHY = {"backwards": "behind waypoint 7", "an update never sent": "which the master never sent", "a node released past the base": "past its released base",
       "a node never sent": "which the master never sent", "its position back": "back along its route", "a jump": "more than it can have driven",
       "an order never given": "which the master never sent"}


@pytest.mark.parametrize("lie", list(LIES))
def test_a_state_that_contradicts_the_master_is_a_fault(lanes, lie):
    bus = Bus(lanes, seed=3)
    watch = Watch(bus, lanes)
    # r3 drives its first base (to 20, the entry of its segment), at 7 now
    watch.run(stop=lambda: bus.master.controller.tracks["r3"].waypoint == 7 and bus.master.agvs["r3"].released >= 12)
    real = last_state(bus, "r3")
    lied = LIES[lie](bus, {**real, "headerId": real["headerId"] + 1})
    for state in lied if isinstance(lied, list) else [lied]:
        bus.master.receive("uagv/v2/attnplan/r3/state", json.dumps(state).encode(), bus.now)
    assert len(bus.master.reports) == 1 and bus.master.reports[0].startswith("r3 "), bus.master.reports
    assert WHY[lie] in bus.master.reports[0], bus.master.reports
    watch.run()
    assert {f.robot for f in bus.master.result().failures} == {"r3"}
    assert count(bus, lanes) > 0


def test_a_stop_pause_after_a_safety_stop_is_a_fault(lanes):
    """A robot under a safety stop resumed by somebody: seen driving, a fault, and stopped again."""
    bus = Bus(lanes, seed=3)
    watch = Watch(bus, lanes)
    watch.run(stop=lambda: bus.master.controller.tracks["r3"].waypoint == 7)
    real = last_state(bus, "r3")
    bus.master.receive("uagv/v2/attnplan/r3/state", json.dumps({**real, "headerId": real["headerId"]}).encode(), bus.now)  # stale
    assert len(bus.master.reports) == 1
    watch.run(until=bus.now + 0.5)
    assert bus.agvs["r3"].paused
    resume = {**header("r3", 10**6), "actions": [{"actionType": "stopPause", "actionId": "x", "blockingType": "HARD"}]}
    bus.inject("agv", "uagv/v2/attnplan/r3/instantActions", json.dumps(resume).encode())
    watch.run(until=bus.now + 0.5)
    assert len(bus.master.reports) == 2 and "under the master's safety stop" in bus.master.reports[1]
    assert bus.agvs["r3"].paused and bus.agvs["r3"].cancelled
    watch.run()
    assert count(bus, lanes) >= 2


def test_an_instant_action_the_master_never_published_is_a_fault(lanes):
    """The master hears its AGVs' instantActions topic (it alone writes it): somebody's
    cancelOrder is a fault at once, before the AGV reports anything."""
    bus = Bus(lanes, seed=3)
    watch = Watch(bus, lanes)
    watch.run(stop=lambda: bus.master.controller.tracks["r3"].waypoint == 7)
    cancel = {**header("r3", 5), "actions": [{"actionType": "cancelOrder", "actionId": "x", "blockingType": "HARD"}]}
    bus.inject("agv", "uagv/v2/attnplan/r3/instantActions", json.dumps(cancel).encode())
    watch.run(until=bus.now + 0.001)
    assert bus.master.reports == ["r3 was sent instant actions cancelOrder that the master never published (somebody else writes its instantActions topic): stopped"]
    watch.run()
    assert {f.robot for f in bus.master.result().failures} == {"r3"} and count(bus, lanes) > 0


def test_an_agv_that_does_not_pause_is_cancelled(lanes):
    """An AGV not paused a second after a safety stop (it ignores startPause, or somebody
    answers each) gets cancelOrder too: then it has nothing left to drive."""
    bus = Bus(lanes, seed=3)
    watch = Watch(bus, lanes)
    watch.run(stop=lambda: bus.master.controller.tracks["r3"].waypoint == 7)
    bus.agvs["r3"]._pause = lambda wall: None  # it does not pause
    real = last_state(bus, "r3")
    bus.master.receive("uagv/v2/attnplan/r3/state", json.dumps(real).encode(), bus.now)  # stale: a fault
    watch.run(until=bus.now + 0.5)
    assert not bus.agvs["r3"].cancelled
    watch.run(until=bus.now + 1.0)
    assert bus.agvs["r3"].cancelled and not bus.agvs["r3"].driving(bus.now)
    assert len(bus.master.reports) == 1


# -- honest runs: no fault -------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(4))
def test_honest_noisy_lossy_runs_have_no_fault(lanes, seed):
    bus = Bus(lanes, seed=seed, drop=0.15, faults=FaultModel(speed_noise=0.3, stall_prob=0.05, stall_min=0.5, stall_max=3.0))
    Watch(bus, lanes).run()
    assert bus.master.reports == [] and bus.master.result().completed


def test_a_restart_after_the_last_will_is_no_fault_but_a_forged_first_state_is(lanes, tmp_path):
    """A restart starts the headerIds over, after the last will; its first state must still be
    where the robot can be. Here r2 dies at 18 inside its segment, and before its restart a
    forged ONLINE and a state with headerId 0 claim the segment's end."""
    bus = Bus(lanes, seed=3, state_dir=tmp_path)
    watch = Watch(bus, lanes)
    watch.run(stop=lambda: bus.master.controller.tracks["r2"].waypoint == 18)
    real = last_state(bus, "r2")
    bus.kill("r2")
    watch.run(until=bus.now + 0.02)  # the will is in; a forged restart at once
    assert not bus.master.agvs["r2"].online
    topic = "uagv/v2/attnplan/r2/"
    bus.inject("master", topic + "connection", json.dumps({**header("r2"), "connectionState": "ONLINE"}).encode())
    bus.inject("master", topic + "state", json.dumps({**at_node(bus, "r2", real, 24), "headerId": 0}).encode())
    watch.run(until=bus.now + 0.01)
    assert bus.master.reports and "further on than" in bus.master.reports[0], bus.master.reports
    assert "r2" in bus.master.controller.arbiter.grants
    bus.start_agv("r2", seed=9)
    watch.run()
    assert count(bus, lanes) > 0


# -- on real processes ---------------------------------------------------------------------------

class Mission:
    """``attnplan broker`` (open: the case the master must survive), ``controller --mqtt`` and
    one ``robot --mqtt`` per robot as processes, and an attacker: a paho-mqtt client that hears
    every state (``on_state``) and may publish anything. Every process is killed at the end."""

    def __init__(self, plan, tmp_path: Path) -> None:
        import paho.mqtt.client  # a dependency of aiomqtt: installed with attnplan

        self.mqtt = paho.mqtt.client
        self.plan, self.processes = plan, []
        plan_file = tmp_path / "plan.json"
        write_plan(plan, plan_file)
        broker = self._start("broker", "--listen", "127.0.0.1:0", "--allow-anonymous")
        lines: list[str] = []
        deadline = time.monotonic() + 30
        while not (found := re.search(r"127\.0\.0\.1:(\d+)", lines[-1] if lines else "")) and time.monotonic() < deadline:
            lines.append(broker.stdout.readline())
            assert lines[-1] or broker.poll() is None, "".join(lines)
        assert found, "".join(lines)
        self.port = int(found.group(1))
        threading.Thread(target=lambda: [None for _ in broker.stdout], daemon=True).start()
        address = f"127.0.0.1:{self.port}"
        self.controller = self._start("controller", str(plan_file), "--mqtt", address, "--time-scale", "0.1", "--connect-timeout", "60")
        for robot in plan.robots:
            self._start("robot", robot.name, "--mqtt", address, "-q", "--linger", "1")
        self.positions: dict[str, float] = {}
        self.inside_at_once = 0
        self.furthest: dict[str, int] = {}

    def _start(self, *args: str) -> subprocess.Popen:
        process = subprocess.Popen([sys.executable, "-m", "attnplan", *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
        self.processes.append(process)
        return process

    def run(self, on_message, topics=("uagv/v2/attnplan/+/state",)) -> str:
        """The mission, ``on_message(client, topic, message)`` called on each message of ``topics``
        that is not the attacker's own (headerId 10**6 and above); the controller's output."""
        robots = {r.name: r for r in self.plan.robots}
        client = self.mqtt.Client(self.mqtt.CallbackAPIVersion.VERSION2, client_id="attacker")

        def hear(_client, _userdata, raw) -> None:
            message = json.loads(raw.payload)
            if message.get("headerId", 0) >= 10**6:
                return  # our own forgery
            if raw.topic.endswith("/state") and "agvPosition" in message:
                name = message["serialNumber"]
                self.positions[name] = message["agvPosition"]["x"]
                self.furthest[name] = max(self.furthest.get(name, 0), int(message["lastNodeId"].rsplit("w", 1)[1]) if "-w" in message["lastNodeId"] else 0)
                self.inside_at_once = max(self.inside_at_once, sum(inside(robots[n], x) for n, x in self.positions.items()))
            on_message(client, raw.topic, message)

        client.on_message = hear
        client.connect("127.0.0.1", self.port)
        for topic in topics:
            client.subscribe(topic)
        client.loop_start()
        try:
            return self.controller.communicate(timeout=120)[0]
        finally:
            client.loop_stop()
            client.disconnect()

    def close(self) -> None:
        for process in self.processes:
            if process.poll() is None:
                process.kill()
            process.wait(timeout=10)


def realised_count(out: str) -> int:
    found = re.search(r"^realised run \(as the AGVs reported it\): (\d+) violations", out, re.M)
    assert found, out
    return int(found.group(1))


@pytest.mark.slow
def test_processes_a_forged_exit_by_another_client_fails_the_run(lanes, tmp_path):
    """Issue 26's attack by another client of the broker on r2 inside segment 1 ([15, 24]),
    at 18: ONLINE, a state at the segment's end, ONLINE. The controller reports the fault,
    exits non-zero with a count > 0, and no two robots are ever inside segments at once (the
    real AGVs' states, as the attacker hears them)."""
    mission = Mission(lanes, tmp_path)
    attacked = threading.Event()

    def attack(client, topic, state) -> None:
        if state["serialNumber"] == "r2" and not attacked.is_set() and state["lastNodeId"] == "r2-w18":
            attacked.set()
            base = "uagv/v2/attnplan/r2/"
            online = json.dumps({**header("r2"), "connectionState": "ONLINE"})
            seq = 2 * 24  # r2's first order starts at waypoint 0
            forged = {**state, "headerId": 10**6, "lastNodeId": "r2-w24", "lastNodeSequenceId": seq, "driving": False,
                      "nodeStates": [n for n in state["nodeStates"] if n["sequenceId"] > seq],
                      "edgeStates": [e for e in state["edgeStates"] if e["sequenceId"] > seq],
                      "agvPosition": {**state["agvPosition"], "x": 24.0}}
            client.publish(base + "connection", online, qos=1)
            client.publish(base + "state", json.dumps(forged))
            client.publish(base + "connection", online, qos=1)

    try:
        out = mission.run(attack)
        assert attacked.is_set(), out
        assert mission.controller.returncode != 0 and realised_count(out) > 0, out
        assert "safety: r2 " in out and "r2 leaves critical segment 1" not in out, out
        assert mission.inside_at_once <= lanes.operators, out
    finally:
        mission.close()


@pytest.mark.slow
def test_processes_a_forged_order_update_and_stop_pauses_fail_the_run(lanes, tmp_path):
    """Issue 26's second attack: r1 waits at 18, the entry of segment 2 ([18, 26]); another
    client sends it an order update (orderUpdateId + 1) released to r1-w27 and answers each
    startPause of the master with a stopPause 0.2 s later. Faults, exit non-zero, a count > 0,
    and r1 never gets through its segment."""
    mission = Mission(lanes, tmp_path)
    orders: list[dict] = []
    attacked = threading.Event()
    timers: list[threading.Timer] = []

    def attack(client, topic, message) -> None:
        base = "uagv/v2/attnplan/r1/"
        if topic == base + "order":
            orders.append(message)
        elif topic == base + "instantActions" and attacked.is_set() and message["actions"][0]["actionType"] == "startPause":
            resume = {**header("r1", 10**6 + message["headerId"]), "actions": [{"actionType": "stopPause", "actionId": f"x{message['headerId']}", "blockingType": "HARD"}]}
            timers.append(threading.Timer(0.2, client.publish, (base + "instantActions", json.dumps(resume))))
            timers[-1].start()
        elif topic == base + "state" and not attacked.is_set() and message["lastNodeId"] == "r1-w18" and not message["driving"] and orders:
            order = orders[-1]
            end = max((n for n in order["nodes"] if n["released"]), key=lambda n: n["sequenceId"])
            if end["nodeId"] != "r1-w18" or order["orderId"] != message["orderId"]:
                return  # its operator is granted already: nothing to forge
            attacked.set()
            seq0 = end["sequenceId"] - 2 * 18  # sequenceId of waypoint 0 (its first order starts there)
            nodes = [{"nodeId": f"r1-w{k}", "sequenceId": seq0 + 2 * k, "released": True, "nodePosition": {"x": float(k), "y": 0.0, "mapId": "lane-r1"},
                      "actions": []} for k in range(18, 28)]
            edges = [{"edgeId": f"r1-w{k}-r1-w{k + 1}", "sequenceId": seq0 + 2 * k + 1, "released": True, "startNodeId": f"r1-w{k}",
                      "endNodeId": f"r1-w{k + 1}", "maxSpeed": 10.0, "length": 1.0, "actions": []} for k in range(18, 27)]
            forged = {**header("r1", 10**6), "orderId": order["orderId"], "orderUpdateId": order["orderUpdateId"] + 1, "nodes": nodes, "edges": edges}
            client.publish(base + "order", json.dumps(forged))

    try:
        out = mission.run(attack, topics=("uagv/v2/attnplan/+/state", "uagv/v2/attnplan/r1/order", "uagv/v2/attnplan/r1/instantActions"))
        for timer in timers:
            timer.cancel()
        assert attacked.is_set(), out
        assert mission.controller.returncode != 0 and realised_count(out) > 0, out
        assert "safety: r1 was sent order" in out, out
        assert mission.furthest["r1"] < 26, (mission.furthest, out)  # never through [18, 26]
    finally:
        mission.close()
