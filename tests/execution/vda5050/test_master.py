"""VDA 5050 master control and simulated AGVs, in one process (tests/support/vda5050_bus.py).

Whole missions through a lossy bus (every message checked against the JSON Schemas of
tests/data/vda5050, the realised run against the independent checker), the order protocol
(base released to the next decision, stitching, increasing ids), safety (an AGV past its base,
a stale state, a lost connection), malformed and foreign messages, restarts.
"""

from __future__ import annotations

import json
from collections import defaultdict

import numpy as np
import pytest

from attnplan.execution.controller import ControllerOptions
from attnplan.execution.robot import FaultModel
from attnplan.execution.simulate import realised_collisions, realised_violations
from attnplan.execution.vda5050.agv import SimulatedAgv
from attnplan.execution.vda5050.messages import MessageInvalid, Topics, timestamp, validate
from attnplan.instances import random_scenario
from attnplan.planning.planner import solve
from attnplan.planning.shared_map import plan_shared_map
from attnplan.waypoints import route_for

from helpers import problem
from vda5050_bus import EPOCH, Bus
from vda5050_schema import check_message


@pytest.fixture(scope="module")
def lanes():
    """The paper's Figure 4 robots: three lanes, one operator."""
    return solve(problem(1, (60, [(5, 12), (18, 26), (44, 50)]), (58, [(15, 24), (36, 40), (45, 52)]), (55, [(20, 30)])), "greedy")


@pytest.fixture(scope="module")
def shared():
    """Eight robots with bodies on one 16 x 16 map, two operators."""
    return plan_shared_map(random_scenario(8, 2, rng=np.random.default_rng(3), width=16, height=16))


def judge(bus: Bus, plan) -> tuple[list[str], list[str]]:
    policies = bus.master.realised_policies()
    violations, _ = realised_violations(plan, policies, bus.master.result().attention)
    return list(violations), list(realised_collisions(plan, policies)[0])


def assert_protocol(bus: Bus) -> None:
    """Every message follows the schema; headerIds count up by one per topic; orders keep
    the spec's update rules."""
    headers: dict[str, list[int]] = defaultdict(list)
    orders: dict[str, list[dict]] = defaultdict(list)
    seen: set[tuple[str, str]] = set()
    for topic, message in bus.sent:
        kind = topic.rsplit("/", 1)[1]
        validate(kind, message)  # the models, on every message (header fields included)
        body = json.dumps({k: v for k, v in message.items() if k not in ("headerId", "timestamp")}, sort_keys=True)
        if (topic, body) not in seen:  # the schema on every distinct one (resends and repeated states alike once)
            seen.add((topic, body))
            check_message(kind, message)
        assert topic.split("/")[:3] == ["uagv", "v2", "attnplan"] and topic.split("/")[3] == message["serialNumber"]
        headers[topic].append(message["headerId"])
        if kind == "order":
            orders[message["orderId"]].append(message)
    for topic, ids in headers.items():
        if topic.endswith("/connection"):
            continue  # the last will is made when connecting: its headerId is out of turn (6.14)
        # by one per message; an AGV's restarted process counts from 0 again
        runs = [k for k in range(1, len(ids)) if ids[k] == 0 and not topic.endswith(("/order", "/instantActions"))]
        for a, b in zip([0, *runs], [*runs, len(ids)]):
            assert ids[a:b] == list(range(ids[a], ids[a] + b - a)), topic
    for order_id, updates in orders.items():
        last = None
        for update in updates:
            base = [n for n in update["nodes"] if n["released"]]
            assert base and update["nodes"][: len(base)] == base  # the base first, then the horizon
            assert all(e["released"] == (e["sequenceId"] < base[-1]["sequenceId"]) for e in update["edges"])
            if last is not None:
                if update["orderUpdateId"] == last["orderUpdateId"]:
                    assert update["nodes"] == last["nodes"]  # a resend
                else:
                    assert update["orderUpdateId"] == last["orderUpdateId"] + 1
                    stitch = [n for n in last["nodes"] if n["released"]][-1]
                    # stitches on the previous base end, unchanged; or (an order the AGV has
                    # not reported yet) goes out whole again, from its first node
                    assert update["nodes"][0] == stitch or update["nodes"][0] == updates[0]["nodes"][0], order_id
            last = update


@pytest.mark.slow
@pytest.mark.parametrize("drop", [0.0, 0.1])
def test_lanes_mission_through_a_lossy_bus(lanes, drop):
    bus = Bus(lanes, drop=drop, seed=3)
    bus.run()
    result = bus.master.result()
    assert result.completed, [str(f) for f in result.failures]
    assert judge(bus, lanes) == ([], [])
    assert result.max_supervised == 1 and not bus.master.reports
    assert_protocol(bus)
    assert result.end_time == pytest.approx(lanes.makespan, abs=2.0)


def test_shared_map_mission_keeps_robots_apart_with_drops(shared):
    bus = Bus(shared, drop=0.1, seed=1)
    bus.run()
    result = bus.master.result()
    assert result.completed, [str(f) for f in result.failures]
    assert judge(bus, shared) == ([], [])
    assert_protocol(bus)
    # Cells are nodes at their centres, in the map frame (y up: rows run down).
    robot = shared.robots[0]
    first = next(m for t, m in bus.sent if t.endswith(f"/{robot.name}/order"))
    (c, r) = robot.path[0]
    assert first["nodes"][0]["nodeId"] == f"x{c}y{r}"
    assert first["nodes"][0]["nodePosition"] == {"x": c + 0.5, "y": -(r + 0.5), "mapId": "attnplan-grid"}


def test_a_stall_lasts_as_many_plan_seconds_at_any_time_scale(shared):
    """The fault model's stalls are plan seconds. r6 stalls 3 s on its third edge: at time
    scale 0.1 that once stood it 30 plan seconds, and it failed on 'no progress for 30 s'."""
    faults = FaultModel(speed_noise=0.2, stall_prob=0.05, stall_min=0.5, stall_max=3.0)
    third = {}
    for scale in (1.0, 0.1):
        bus = Bus(shared, drop=0.2, seed=1, latency=0.01, time_scale=scale, faults=faults)
        bus.run()
        result = bus.master.result()
        assert result.completed, [str(f) for f in result.failures]
        assert not bus.master.reports
        third[scale] = next(t for t, k in bus.master.agvs["r6"].arrivals if k >= 3)
    assert 5.0 < third[1.0] < 7.0 and third[0.1] == pytest.approx(third[1.0], abs=0.5)

def test_base_ends_before_a_critical_segment_until_an_operator_is_granted(lanes):
    bus = Bus(lanes, seed=2)
    granted: dict[str, list[tuple[float, int]]] = defaultdict(list)
    arbiter = bus.master.controller.arbiter
    releases = []
    while not bus.master.done:
        before = len(bus.sent)
        bus.step()
        for name, grant in arbiter.grants.items():
            if not granted[name] or granted[name][-1][1] != grant.segment:
                granted[name].append((bus.now, grant.segment))
        for topic, message in bus.sent[before:]:
            if topic.endswith("/order"):
                releases.append((bus.now, topic.split("/")[3], message))
    assert releases
    for now, name, message in releases:
        robot = next(r for r in lanes.robots if r.name == name)
        route = route_for(robot)
        last = max(int(n["nodeId"].rsplit("w", 1)[1]) for n in message["nodes"] if n["released"])
        for j, (entry, exit_) in enumerate(route.segments):
            if last > entry:  # the base drives into segment j: its operator was granted by then
                assert any(t <= now and s == j for t, s in granted[name]), (name, j, last, now)
        # and it ends at the next decision: a segment's entry, or the goal
        entries = [e for e, _ in route.segments]
        assert last in entries or last == route.last or any(e < last <= x for e, x in route.segments), (name, last)


def test_with_confirmation_a_segment_is_released_only_after_the_operator_confirms(lanes):
    """confirm_timeout set (controller --confirm): a grant is an offer; the order update that
    releases the segment comes from Vda5050Master.deliver of the confirmation, not before."""
    bus = Bus(lanes, seed=4, options=ControllerOptions(confirm_timeout=10.0))
    arbiter, confirmed, releases = bus.master.controller.arbiter, {}, []
    while not bus.master.done:
        before = len(bus.sent)
        bus.step()
        for name, grant in list(arbiter.grants.items()):
            offered = min(grant.offered_at.values())
            if not grant.confirmed and bus.master.plan_time(bus.now) >= offered + 1.0:  # the operator takes a second
                reason, outgoing = bus.master.controller.confirm(0, name, grant.segment, bus.master.plan_time(bus.now))
                assert reason is None
                confirmed[(name, grant.segment)] = bus.now
                bus.post("agv", bus.master.deliver(outgoing, bus.now))
        releases += [(bus.now, t.split("/")[3], m) for t, m in bus.sent[before:] if t.endswith("/order")]
    result = bus.master.result()
    assert result.completed and judge(bus, lanes) == ([], [])
    assert len(confirmed) == sum(len(r.critical) for r in lanes.robots)
    first_release = {}
    for now, name, message in releases:
        last = max(int(n["nodeId"].rsplit("w", 1)[1]) for n in message["nodes"] if n["released"])
        for j, (entry, _) in enumerate(route_for(next(r for r in lanes.robots if r.name == name)).segments):
            if last > entry:
                assert confirmed.get((name, j), float("inf")) <= now, (name, j, now)
                first_release.setdefault((name, j), now)
    assert first_release == confirmed  # each released at once on its confirmation
    assert_protocol(bus)
    # Waiting a second for each of 7 confirmations makes the mission longer than planned.
    assert result.end_time > lanes.makespan + 1.0


def test_an_agv_past_its_released_base_is_stopped_reported_and_failed(lanes):
    bus = Bus(lanes, seed=1)
    lied = []

    def overrun(topic, message):
        # r2 claims to stand 3 nodes beyond its base end once it has a base to be beyond
        if topic.endswith("/r2/state") and not lied and message["lastNodeId"].startswith("r2-w") and message["nodeStates"]:
            base = [n for n in message["nodeStates"] if n["released"]] or [{"sequenceId": message["lastNodeSequenceId"]}]
            seq = base[-1]["sequenceId"] + 6
            lied.append(seq)
            k = bus.master.agvs["r2"].orders[message["orderId"]].first + seq // 2
            return {**message, "lastNodeId": f"r2-w{k}", "lastNodeSequenceId": seq, "nodeStates": [], "edgeStates": []}
        return message

    bus.taps.append(overrun)
    bus.run()
    assert lied
    result = bus.master.result()
    failed = {f.robot: f for f in result.failures}
    assert set(failed) == {"r2"} and "past its released base" in failed["r2"].reason
    assert any("r2 reports waypoint" in r and "past its released base" in r for r in bus.master.reports)
    pauses = [m for t, m in bus.sent if t.endswith("/r2/instantActions") and m["actions"][0]["actionType"] == "startPause"]
    assert pauses and bus.agvs["r2"].paused
    assert set(result.finished) == {"r1", "r3"}  # the others go on (re-planned)
    assert judge(bus, lanes)[0] == []


def test_an_agv_whose_position_leaves_the_released_base_is_stopped(lanes):
    bus = Bus(lanes, seed=1)
    lied = []

    def drift(topic, message):
        # r3 stands at its base end (a segment's entry) but says it is 2 m further on
        if topic.endswith("/r3/state") and not lied and message["lastNodeId"] == "r3-w20" and not message["driving"]:
            lied.append(message)
            return {**message, "agvPosition": {**message["agvPosition"], "x": message["agvPosition"]["x"] + 2.0}}
        return message

    bus.taps.append(drift)
    bus.run()
    assert lied
    failed = {f.robot: f.reason for f in bus.master.result().failures}
    assert set(failed) == {"r3"} and "off its released base" in failed["r3"]


def test_a_stale_state_is_stopped_and_reported(lanes):
    bus = Bus(lanes, seed=1)
    seen = []

    def replay(topic, message):
        if topic.endswith("/r1/state"):
            seen.append(message)
            if len(seen) == 12:
                return seen[5]  # an old state again (headerId below the last)
        return message

    bus.taps.append(replay)
    bus.run()
    failed = {f.robot: f.reason for f in bus.master.result().failures}
    assert "stale state" in failed["r1"], failed
    assert any("r1 sent a stale state" in r for r in bus.master.reports)


def test_malformed_and_foreign_messages_are_ignored(lanes):
    bus = Bus(lanes, drop=0.05, seed=4)
    topic = "uagv/v2/attnplan/r1/state"
    header = {"headerId": 10**6, "timestamp": timestamp(EPOCH), "version": "2.1.0", "manufacturer": "attnplan", "serialNumber": "r1"}
    bad = [
        (topic, b"not json"), (topic, b"\xff\xfe"), (topic, b"[]"), (topic, b"[" * 100_000 + b"]" * 100_000),
        (topic, json.dumps({**header}).encode()),  # no state fields
        (topic, json.dumps({**header, "timestamp": "yesterday"}).encode()),
        ("uagv/v2/attnplan/nobody/state", json.dumps(header).encode()),
        ("uagv/v2/othermaker/r1/state", json.dumps(header).encode()),
        ("uagv/v2/attnplan/r1/connection", json.dumps({**header, "connectionState": "MAYBE"}).encode()),
    ]
    injected = 0
    while not bus.master.done:
        bus.step()
        if bus.master.started_at is not None and injected < len(bad):
            bus.inject("master", *bad[injected])
            injected += 1
        if injected == len(bad):  # well-formed states that are not r1's to send, or name no node of its route
            state = next(m for t, m in reversed(bus.sent) if t == topic)
            for wrong in ({"serialNumber": "r2"}, {"manufacturer": "other"}, {"lastNodeId": "elsewhere"}, {"lastNodeSequenceId": 3}):
                bus.inject("master", topic, json.dumps({**state, "headerId": state["headerId"] + 100, **wrong}).encode())
            injected += 1
    assert bus.master.result().completed
    assert bus.master.rejected >= len(bad) + 4


@pytest.mark.slow
def test_a_killed_agv_restarts_from_its_state_file(lanes, tmp_path):
    bus = Bus(lanes, drop=0.1, seed=6, state_dir=tmp_path)
    bus.run(stop=lambda: bus.agvs["r2"].last_node_id == "r2-w12")
    bus.kill("r2")
    killed_at = bus.now
    bus.run(until=killed_at + 1.0)
    assert not bus.master.agvs["r2"].online and not bus.master.controller.tracks["r2"].connected
    agv = bus.start_agv("r2", seed=9)
    assert agv.last_node_id == "r2-w12"  # from its state file
    bus.run()
    result = bus.master.result()
    assert result.completed, [str(f) for f in result.failures]
    assert judge(bus, lanes) == ([], [])
    r2_orders = {m["orderId"] for t, m in bus.sent if t.endswith("/r2/order")}
    assert len(r2_orders) == 2  # a new order from where it stood after the restart
    assert_protocol(bus)


def test_an_agv_that_drives_an_earlier_order_of_ours_is_followed_on_it(lanes):
    """The race of a restart (seen in bench/vda5050.py): the master takes a state without
    nodes for a lost order and sends a new one, while the AGV took an update of the earlier
    order that crossed it. The AGV refuses the new order while it has nodes to drive; the
    master takes the earlier order up again instead of waiting for a robot that never comes."""
    bus = Bus(lanes, seed=5)
    r2 = bus.master.agvs["r2"]
    bus.run(stop=lambda: r2.order is not None and r2.order.taken and r2.waypoint >= 3 and bus.agvs["r2"].nodes)
    earlier = r2.order.order_id

    def state(**fields) -> bytes:  # the AGV's own next state (its headerId), fields replaced
        return json.dumps({**bus.agvs["r2"].state(bus.now)[1], **fields}).encode()

    # A state with our order and nothing left to drive: the master gives r2 a new order...
    sent = bus.master.receive("uagv/v2/attnplan/r2/state", state(nodeStates=[], edgeStates=[], driving=False), bus.now)
    assert [m["orderId"] for _, m, _, _ in sent if "orderId" in m] != [earlier] and r2.order.order_id != earlier
    bus.post("agv", sent)  # ...which the AGV, driving the earlier one, refuses
    # ...and then the AGV reports the earlier order with nodes to drive: taken up again.
    bus.post("agv", bus.master.receive("uagv/v2/attnplan/r2/state", state(), bus.now))
    assert r2.order.order_id == earlier
    bus.run()
    result = bus.master.result()
    assert result.completed, [str(f) for f in result.failures]
    assert judge(bus, lanes) == ([], [])
    assert any(e["errorType"] == "orderError" for _, m in bus.sent if m.get("serialNumber") == "r2" and "errors" in m for e in m["errors"])


def test_an_order_the_agv_has_not_reported_goes_out_whole_with_each_update(lanes):
    """If the first update of a new order is lost, a later update alone would start at a base
    end the AGV never had, and it would refuse every resend (seen in bench/vda5050.py after a
    restart): until the AGV reports the order, every update carries it from its first node."""
    bus = Bus(lanes, seed=5)
    r2 = bus.master.agvs["r2"]
    bus.run(stop=lambda: r2.order is not None and r2.order.taken and r2.waypoint >= 3 and bus.agvs["r2"].nodes)
    k = r2.waypoint
    restarted = json.dumps({**bus.agvs["r2"].state(bus.now)[1], "nodeStates": [], "edgeStates": [], "driving": False}).encode()
    [first] = [m for _, m, _, _ in bus.master.receive("uagv/v2/attnplan/r2/state", restarted, bus.now) if "nodes" in m]  # to be lost
    target = r2.released + 2
    [update] = [m for _, m, _, _ in bus.master.deliver([("r2", {"type": "step", "seq": 10**6, "target": target})], bus.now) if "nodes" in m]
    assert update["orderId"] == first["orderId"] and update["orderUpdateId"] == 1
    assert update["nodes"][0] == first["nodes"][0] == {**first["nodes"][0], "sequenceId": 0, "nodeId": f"r2-w{k}"}
    assert sum(n["released"] for n in update["nodes"]) == target - k + 1
    # A fresh AGV standing at waypoint k takes it as its order.
    agv = SimulatedAgv("r2", Topics(), FaultModel(), np.random.default_rng(0), clock=bus.clock)
    agv.receive("uagv/v2/attnplan/r2/order", json.dumps(update).encode(), bus.now)
    assert agv.order_id == update["orderId"] and agv.errors == []


def test_a_lost_connection_fails_the_robot_after_the_reconnect_timeout(lanes):
    from attnplan.execution.controller import ControllerOptions

    bus = Bus(lanes, seed=2, options=ControllerOptions(reconnect_timeout=10.0))
    bus.run(stop=lambda: bus.agvs["r3"].last_node_id == "r3-w3")
    bus.kill("r3")
    bus.run()
    failed = {f.robot: f.reason for f in bus.master.result().failures}
    assert set(failed) == {"r3"} and failed["r3"].startswith("disconnected for")


def test_connection_messages_count_in_the_order_they_arrive(lanes):
    bus = Bus(lanes, seed=2)
    bus.run(stop=lambda: bus.master.started_at is not None and bus.now > 1.0)
    header = {"headerId": 0, "timestamp": timestamp(EPOCH - 60), "version": "2.1.0", "manufacturer": "attnplan", "serialNumber": "r1"}
    topic = "uagv/v2/attnplan/r1/connection"
    bus.master.receive(topic, json.dumps({**header, "connectionState": "CONNECTIONBROKEN"}).encode(), bus.now)
    assert not bus.master.agvs["r1"].online  # a will's timestamp is always old (6.14): it still counts
    assert not bus.master.controller.tracks["r1"].connected
    bus.master.receive(topic, json.dumps({**header, "connectionState": "ONLINE"}).encode(), bus.now)
    assert bus.master.agvs["r1"].online and bus.master.controller.tracks["r1"].connected
    bus.run()
    assert bus.master.result().completed


# -- the simulated AGV alone -------------------------------------------------------------------------

def _order(order_id: str, update: int, nodes: list[tuple[str, int, bool, float]], speed: float = 10.0) -> bytes:
    header = {"headerId": update, "timestamp": timestamp(), "version": "2.1.0", "manufacturer": "attnplan", "serialNumber": "a1"}
    node_list = [{"nodeId": n, "sequenceId": s, "released": r, "nodePosition": {"x": x, "y": 0.0, "mapId": "m"}, "actions": []} for n, s, r, x in nodes]
    edges = [{"edgeId": f"{a['nodeId']}-{b['nodeId']}", "sequenceId": a["sequenceId"] + 1, "released": b["released"], "startNodeId": a["nodeId"],
              "endNodeId": b["nodeId"], "maxSpeed": speed, "actions": []} for a, b in zip(node_list, node_list[1:])]
    return json.dumps({**header, "orderId": order_id, "orderUpdateId": update, "nodes": node_list, "edges": edges}).encode()


def _drive(agv: SimulatedAgv, until: float, now: float = 0.0) -> float:
    while now < until:
        now = min(until, max(now, agv.wake_at()))
        agv.advance(now)
    return now


def test_agv_drives_the_released_base_only_and_follows_the_update_rules():
    agv = SimulatedAgv("a1", Topics(), FaultModel(), np.random.default_rng(0))
    topic = "uagv/v2/attnplan/a1/order"
    nodes = [("n0", 0, True, 0.0), ("n1", 2, True, 1.0), ("n2", 4, False, 2.0), ("n3", 6, False, 3.0)]
    agv.receive(topic, _order("o", 0, nodes), 0.0)
    now = _drive(agv, 5.0)
    assert (agv.last_node_id, agv.driving(now)) == ("n1", False)  # the decision point: it waits there
    agv.receive(topic, _order("o", 0, nodes), now)  # a resend: nothing changes
    agv.receive(topic, _order("o", 1, [("n2", 4, True, 2.0), ("n3", 6, True, 3.0)]), now)  # does not stitch on n1
    assert agv.errors[-1]["errorType"] == "orderUpdateError" and agv.last_node_id == "n1"
    agv.receive(topic, _order("other", 0, [("n1", 0, True, 1.0)]), now)  # a new order while this one has a horizon
    assert agv.errors[-1]["errorType"] == "orderError" and agv.order_id == "o"
    agv.receive(topic, _order("o", 2, [("n1", 2, True, 1.0), ("n2", 4, True, 2.0), ("n3", 6, False, 3.0)]), now)
    now = _drive(agv, now + 5.0, now)
    assert agv.last_node_id == "n2" and agv.update_id == 2
    agv.receive(topic, _order("o", 1, [("n2", 4, True, 2.0), ("n3", 6, True, 3.0)]), now)  # below the current one
    assert agv.errors[-1]["errorType"] == "orderUpdateError" and agv.last_node_id == "n2"
    out = agv.receive(topic, _order("o", 3, [("n2", 4, True, 2.0), ("n3", 6, True, 3.0)]), now)
    state = next(m for t, m, q, r in out if t.endswith("/state"))
    assert state["driving"] and [n["nodeId"] for n in state["nodeStates"]] == ["n3"]
    now = _drive(agv, now + 5.0, now)
    assert agv.last_node_id == "n3" and agv.done


def test_agv_pauses_resumes_and_cancels():
    agv = SimulatedAgv("a1", Topics(), FaultModel(), np.random.default_rng(0))
    agv.receive("uagv/v2/attnplan/a1/order", _order("o", 0, [("n0", 0, True, 0.0), ("n1", 2, True, 10.0)], speed=1.0), 0.0)
    agv.advance(0.0)

    def instant(action: str, now: float):
        header = {"headerId": 0, "timestamp": timestamp(), "version": "2.1.0", "manufacturer": "attnplan", "serialNumber": "a1"}
        body = {**header, "actions": [{"actionId": action, "actionType": action, "blockingType": "HARD"}]}
        return agv.receive("uagv/v2/attnplan/a1/instantActions", json.dumps(body).encode(), now)

    instant("startPause", 4.0)
    assert agv.paused and not agv.driving(4.0) and agv.where(8.0)["x"] == pytest.approx(4.0)
    instant("stopPause", 9.0)
    assert _drive(agv, 14.0, 9.0) and agv.last_node_id == "n0"  # 5 s of pause: 6 s to go at t=9
    assert _drive(agv, 15.5, 14.0) and agv.last_node_id == "n1"
    out = instant("stateRequest", 16.0)
    assert any(t.endswith("/state") for t, *_ in out)
    assert instant("dance", 16.0) and agv.action_states[-1]["actionStatus"] == "FAILED"
    instant("cancelOrder", 17.0)
    assert agv.cancelled and agv.done


def test_models_reject_what_the_tables_forbid():
    header = {"headerId": 1, "timestamp": "2026-12-21T10:00:00.000Z", "version": "2.1.0", "manufacturer": "m", "serialNumber": "s"}
    validate("connection", {**header, "connectionState": "ONLINE"})
    for wrong, field in [({"headerId": -1}, "headerId"), ({"headerId": True}, "headerId"), ({"timestamp": "2026-12-21 10:00"}, "timestamp"),
                         ({"version": "2"}, "version"), ({"connectionState": "online"}, "connectionState")]:
        with pytest.raises(MessageInvalid, match=field):
            validate("connection", {**header, "connectionState": "ONLINE", **wrong})
    with pytest.raises(MessageInvalid, match="required field connectionState"):
        validate("connection", header)
    with pytest.raises(ValueError, match="topic level"):
        Topics(manufacturer="a/b")


def test_an_unanswered_order_update_is_sent_again_at_most_every_resend_interval(lanes):
    bus = Bus(lanes, seed=1)  # a plan second is 0.1 wall seconds: the controller resends every 25 ms
    bus.run(stop=lambda: bus.master.started_at is not None)
    bus.taps.append(lambda topic, message: None if topic.endswith("/r1/state") else message)  # r1's states are all lost
    start = bus.now
    bus.run(until=start + 2.0)
    orders = [m for t, m in bus.sent if t.endswith("/r1/order")]
    assert bus.master.resend_interval == 0.2 and 5 <= len(orders) <= 12  # not 80
    assert all(m["orderUpdateId"] == orders[0]["orderUpdateId"] for m in orders)  # resends of one update
