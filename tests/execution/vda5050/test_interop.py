"""VDA 5050 interoperation: attnplan's master control drives AGVs that are not attnplan's code.

The AGV below is written from the VDA 5050 2.0.0 text alone (topics 6.3, header 6.4, orders
and order updates 6.6 with Figure 8, instant actions 6.8-6.9, state 6.10, connection 6.14) on
plain paho-mqtt; it imports nothing of attnplan. One AGV per robot of the Figure 4 plan runs
in a thread of the test while ``attnplan broker`` and ``attnplan controller --mqtt`` run as
subprocesses; the mission must end with every AGV at the end of its route, none ever past what
was released to it, and well-formed order streams. A fast test checks the AGV by itself
against an in-process amqtt broker, so the AGV is known to be right before the master is
blamed. Everything stays on 127.0.0.1; every subprocess is ended in a ``finally``.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import paho.mqtt.client as mqtt  # a dependency of aiomqtt, so installed with attnplan: never a skip
import pytest

import attnplan  # only to find the code under test for the subprocesses
from attnplan.cli import main  # solve only: the AGV uses nothing of attnplan

pytestmark = pytest.mark.slow  # real processes, sockets or a browser (pyproject.toml: markers)

ROOT = Path(__file__).resolve().parents[3]
SRC = Path(attnplan.__file__).resolve().parent.parent
FIGURE4 = ROOT / "examples" / "figure4.yaml"

Json = dict[str, Any]

# -- an independent AGV, from the VDA 5050 2.0.0 text ------------------------------------------

VERSION = "2.0.0"
STEP = 0.02  # s between two driving steps
STATE_PERIOD = 1.0  # s: the longest time between two states
DEFAULT_SPEED = 1.0  # m/s on an edge without maxSpeed
TOLERANCE = 0.05  # m: "the normal tolerance of the AGV manufacturer" for a node's position


def utc_now() -> str:
    """ISO 8601 UTC with milliseconds, e.g. 2026-12-21T10:00:00.000Z."""
    now = datetime.now(UTC)
    return now.strftime("%Y-%m-%dT%H:%M:%S.") + f"{now.microsecond // 1000:03d}Z"


def order_problem(order: Any) -> str | None:
    """Why ``order`` is malformed (6.6.1, 6.7), or None."""
    if not isinstance(order, dict) or not isinstance(order.get("orderId"), str) or not isinstance(order.get("orderUpdateId"), int):
        return "orderId or orderUpdateId missing"
    nodes, edges = order.get("nodes"), order.get("edges")
    if not isinstance(nodes, list) or not isinstance(edges, list) or not nodes or len(edges) != len(nodes) - 1:
        return "an order has n >= 1 nodes and n - 1 edges"
    try:
        for node in nodes:
            float(node["nodePosition"]["x"] + node["nodePosition"]["y"])  # both numbers
        first = nodes[0]["sequenceId"]
        chain = []  # node, edge, node, ... in driving order
        for i, node in enumerate(nodes):
            if node["sequenceId"] != first + 2 * i or not isinstance(node["nodeId"], str):
                return f"node {i}: sequenceId {node['sequenceId']}, expected {first + 2 * i}"
            chain.append(node)
            if i < len(edges):
                edge = edges[i]
                if edge["sequenceId"] != first + 2 * i + 1 or (edge["startNodeId"], edge["endNodeId"]) != (node["nodeId"], nodes[i + 1]["nodeId"]):
                    return f"edge {i} does not join node {i} to node {i + 1}"
                chain.append(edge)
        released = [item["released"] for item in chain]
    except (KeyError, TypeError, ValueError) as exc:
        return f"field missing or mistyped: {exc}"
    if not all(isinstance(r, bool) for r in released) or released != sorted(released, reverse=True):
        return "released nodes and edges come first, then only unreleased ones (the horizon)"
    return None


class Agv:
    """A minimal VDA 5050 2.0.0 AGV: drives the released base of its orders in straight lines.

    It also records, for the test, every order and instant action received, every node it
    reached (wall time, sequenceId), the headerIds of the master's messages and every error it
    reported. The paho network thread handles messages; a driver thread moves the AGV.
    """

    def __init__(self, serial: str, host: str, port: int, manufacturer: str = "attnplan", interface: str = "uagv",
                 login: tuple[str, str] | None = None) -> None:
        self.serial, self.manufacturer = serial, manufacturer
        self.prefix = f"{interface}/v2/{manufacturer}/{serial}/"
        self.lock = threading.Lock()  # all state below; publishing too, so headerIds go out in order
        self.header_ids: dict[str, int] = defaultdict(int)
        self.order_id, self.update_id = "", 0
        self.nodes: list[Json] = []  # the order as merged from its updates: traversed, base, horizon
        self.edges: list[Json] = []  # edges[i] joins nodes[i] to nodes[i + 1]
        self.next = 0  # index in nodes of the next node to reach
        self.last_node_id, self.last_sequence_id = "", 0
        self.pose: tuple[float, float, float] | None = None  # x, y, theta; None until the first order
        self.map_id = ""
        self.speed, self.driving, self.paused = 0.0, False, False
        self.action_states: dict[str, Json] = {}
        self.errors: list[Json] = []
        self.last_state = 0.0
        # Records for the test (times: time.monotonic()).
        self.orders: list[tuple[float, Any]] = []
        self.instant_actions: list[tuple[float, Any]] = []
        self.reached: list[tuple[float, str, int]] = []  # (time, orderId, sequenceId)
        self.master_header_ids: dict[str, list[int]] = defaultdict(list)
        self.error_log: list[Json] = []
        self.crashes: list[str] = []
        self.stopping = threading.Event()
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"agv-{serial}-{os.getpid()}", protocol=mqtt.MQTTv311)
        if login is not None:  # the broker's user name and password of this AGV
            self.client.username_pw_set(*login)
        self._set_will()
        self.client.on_connect, self.client.on_message, self.client.on_disconnect = self._on_connect, self._on_message, self._on_disconnect
        self.client.reconnect_delay_set(0.1, 1.0)
        self.client.connect(host, port, keepalive=15)
        self.client.loop_start()
        self.driver = threading.Thread(target=self._drive, name=f"agv-{serial}", daemon=True)
        self.driver.start()

    def stop(self) -> None:
        """Go offline the coordinated way (6.14): OFFLINE, then an MQTT disconnect."""
        self.stopping.set()
        self.driver.join(timeout=5)
        with self.lock:
            info = self.client.publish(self.prefix + "connection", self._connection("OFFLINE"), qos=1, retain=True)
        with suppress(RuntimeError, ValueError):  # the broker may be gone already
            info.wait_for_publish(timeout=2)
        self.client.disconnect()
        self.client.loop_stop()

    # -- messages out (call with the lock held) --

    def _header(self, topic: str) -> Json:
        header = {"headerId": self.header_ids[topic], "timestamp": utc_now(), "version": VERSION,
                  "manufacturer": self.manufacturer, "serialNumber": self.serial}
        self.header_ids[topic] += 1
        return header

    def _connection(self, state: str) -> str:
        return json.dumps({**self._header("connection"), "connectionState": state})

    def _publish_state(self) -> None:
        x, y, theta = self.pose or (0.0, 0.0, 0.0)
        state = {
            **self._header("state"), "orderId": self.order_id, "orderUpdateId": self.update_id,
            "lastNodeId": self.last_node_id, "lastNodeSequenceId": self.last_sequence_id,
            "nodeStates": [{"nodeId": n["nodeId"], "sequenceId": n["sequenceId"], "released": n["released"]} for n in self.nodes[self.next:]],
            "edgeStates": [{"edgeId": e["edgeId"], "sequenceId": e["sequenceId"], "released": e["released"]}
                           for e in self.edges[max(self.next - 1, 0):]],
            "driving": self.driving, "paused": self.paused,
            "agvPosition": {"x": x, "y": y, "theta": theta, "mapId": self.map_id, "positionInitialized": self.pose is not None},
            "velocity": {"vx": self.speed if self.driving else 0.0, "vy": 0.0, "omega": 0.0},
            "actionStates": list(self.action_states.values()),
            "batteryState": {"batteryCharge": 100.0, "charging": False},
            "operatingMode": "AUTOMATIC", "errors": list(self.errors),
            "safetyState": {"eStop": "NONE", "fieldViolation": False},
        }
        self.client.publish(self.prefix + "state", json.dumps(state), qos=0)
        self.last_state = time.monotonic()

    def _error(self, kind: str, description: str, **references: Any) -> None:
        error = {"errorType": kind, "errorLevel": "WARNING", "errorDescription": description,
                 "errorReferences": [{"referenceKey": k, "referenceValue": str(v)} for k, v in references.items()]}
        self.errors.append(error)
        self.error_log.append(error)

    def _set_will(self) -> None:
        """The last will of the next connection (6.14): CONNECTIONBROKEN, QoS 1, retained."""
        self.client.will_set(self.prefix + "connection", self._connection("CONNECTIONBROKEN"), qos=1, retain=True)

    # -- messages in --

    def _on_connect(self, client: Any, userdata: Any, flags: Any, reason: Any, properties: Any) -> None:
        if reason.is_failure:
            return
        client.subscribe([(self.prefix + "order", 0), (self.prefix + "instantActions", 0)])
        with self.lock:
            client.publish(self.prefix + "connection", self._connection("ONLINE"), qos=1, retain=True)
            self._publish_state()

    def _on_disconnect(self, client: Any, userdata: Any, flags: Any, reason: Any, properties: Any) -> None:
        with self.lock:
            self._set_will()  # paho reconnects by itself: each connection is set up anew, with a will of its own time

    def _on_message(self, client: Any, userdata: Any, message: Any) -> None:
        topic = message.topic.rsplit("/", 1)[-1]
        with self.lock:
            try:
                now = time.monotonic()
                try:
                    data = json.loads(message.payload)
                except ValueError:
                    data = None
                if isinstance(data, dict) and isinstance(data.get("headerId"), int):
                    self.master_header_ids[topic].append(data["headerId"])
                if topic == "order":
                    self.orders.append((now, data))
                    self._order(data, now)
                elif topic == "instantActions":
                    self.instant_actions.append((now, data))
                    self._instant_actions(data)
                self._publish_state()
            except Exception as exc:  # recorded for the test: a raise would end paho's thread
                self.crashes.append(f"{topic}: {exc!r}")

    def _order(self, order: Any, now: float) -> None:
        """Accept, stitch or reject an order (6.6.2, 6.6.4 and Figure 8)."""
        problem = order_problem(order)
        if problem is not None:
            self._error("validationError", problem, headerId=order.get("headerId") if isinstance(order, dict) else None)
            return
        order_id, update_id, nodes, edges = order["orderId"], order["orderUpdateId"], order["nodes"], order["edges"]
        busy = self.next < len(self.nodes)
        if order_id != self.order_id:
            if busy:
                self._error("orderUpdateError", "a new order while the current one runs", orderId=order_id, orderUpdateId=update_id)
                return
            if not self._stands_on(nodes[0]):
                self._error("noRouteError", "the first node is not where the AGV stands", nodeId=nodes[0]["nodeId"])
                return
            self.nodes, self.edges, self.next = list(nodes), list(edges), 0
            self.action_states = {}
        elif update_id < self.update_id:
            self._error("orderUpdateError", f"orderUpdateId {update_id} < {self.update_id}", orderId=order_id, orderUpdateId=update_id)
            return
        elif update_id == self.update_id:
            return  # a resend: ignored (but a state goes out)
        else:
            # The stitching node: the last base node known, or the last node reached if the base is done.
            end = max(i for i, node in enumerate(self.nodes) if node["released"] or i < self.next)
            stitch = self.nodes[end]
            if (nodes[0]["nodeId"], nodes[0]["sequenceId"]) != (stitch["nodeId"], stitch["sequenceId"]):
                self._error("orderUpdateError", f"update starts at {nodes[0]['nodeId']}/{nodes[0]['sequenceId']}, "
                            f"the base ends at {stitch['nodeId']}/{stitch['sequenceId']}", orderId=order_id, orderUpdateId=update_id)
                return
            self.nodes, self.edges = self.nodes[:end + 1] + nodes[1:], self.edges[:end] + edges  # stitching node kept as first sent
        self.order_id, self.update_id, self.errors = order_id, update_id, []
        new = nodes + edges if self.next == 0 else nodes[1:] + edges  # the stitching node's actions came with it first
        for action in (action for item in new for action in item.get("actions", [])):
            self._action_state(action, "WAITING")
        if self.next == 0:
            self._reach(now)  # a fresh AGV stands on its first node; later first nodes are trivially reachable

    def _instant_actions(self, message: Any) -> None:
        """startPause, stopPause, cancelOrder, stateRequest (6.8.1); any other fails."""
        for action in message.get("actions", []) if isinstance(message, dict) else []:
            kind, status = action.get("actionType"), "FINISHED"
            if kind == "startPause":
                self.paused, self.driving = True, False
            elif kind == "stopPause":
                self.paused = False
            elif kind == "cancelOrder":
                if self.next < len(self.nodes):  # stop where it is; orderId and orderUpdateId stay
                    self.nodes, self.edges, self.driving = self.nodes[:self.next], self.edges[:max(self.next - 1, 0)], False
                    for state in self.action_states.values():
                        if state["actionStatus"] == "WAITING":
                            state["actionStatus"] = "FAILED"
                else:
                    status = "FAILED"
                    self._error("noOrderToCancel", "no order to cancel", actionId=action.get("actionId"))
            elif kind != "stateRequest":
                status = "FAILED"
            self._action_state(action, status)

    def _action_state(self, action: Json, status: str) -> None:
        action_id = action.get("actionId", "")
        self.action_states[action_id] = {"actionId": action_id, "actionType": action.get("actionType", ""), "actionStatus": status}

    # -- driving --

    @staticmethod
    def _xy(node: Json) -> tuple[float, float]:
        return float(node["nodePosition"]["x"]), float(node["nodePosition"]["y"])

    def _stands_on(self, node: Json) -> bool:
        """Whether ``node`` is trivially reachable (6.6.1): within its deviation range; a fresh AGV is on any node."""
        reach = max(float(node["nodePosition"].get("allowedDeviationXY") or 0.0), TOLERANCE)
        return self.pose is None or math.dist(self.pose[:2], self._xy(node)) <= reach

    def _can_drive(self) -> bool:
        """Not paused, and the next edge and node are released (never past the base)."""
        return (not self.paused and 0 < self.next < len(self.nodes)
                and self.edges[self.next - 1]["released"] and self.nodes[self.next]["released"])

    def _reach(self, now: float) -> None:
        """Traverse nodes[next] (6.10.2): it becomes the last node; its actions are done at once."""
        node = self.nodes[self.next]
        theta = self.pose[2] if self.pose is not None else 0.0
        self.pose = (*self._xy(node), node["nodePosition"].get("theta", theta))
        self.map_id = node["nodePosition"].get("mapId", "")
        self.last_node_id, self.last_sequence_id = node["nodeId"], node["sequenceId"]
        self.reached.append((now, self.order_id, node["sequenceId"]))
        for item in [node] + ([self.edges[self.next - 1]] if self.next else []):
            for action in item.get("actions", []):
                self._action_state(action, "FINISHED")
        self.next += 1

    def _advance(self, dt: float, now: float) -> bool:
        """Drive ``dt`` seconds along the released base; whether a node was reached."""
        reached, moved = False, False
        while dt > 1e-9 and self._can_drive() and self.pose is not None:
            edge, (tx, ty) = self.edges[self.next - 1], self._xy(self.nodes[self.next])
            x, y, theta = self.pose
            self.speed = float(edge.get("maxSpeed") or DEFAULT_SPEED)
            distance = math.hypot(tx - x, ty - y)
            step = min(distance, self.speed * dt)
            if distance > 0:
                theta = math.atan2(ty - y, tx - x)
                self.pose = (x + (tx - x) * step / distance, y + (ty - y) * step / distance, theta)
            dt -= step / self.speed
            moved = True
            if step >= distance:
                self._reach(now)
                reached = True
        self.driving = moved and self._can_drive()
        return reached

    def _drive(self) -> None:
        """The driver thread: a step every STEP seconds; a state on each node, driving change and period."""
        last = time.monotonic()
        while not self.stopping.wait(STEP):
            with self.lock:
                now = time.monotonic()
                was_driving = self.driving
                try:
                    reached = self._advance(now - last, now)
                    if reached or self.driving != was_driving or now - self.last_state >= STATE_PERIOD:
                        self._publish_state()
                except Exception as exc:
                    self.crashes.append(f"driving: {exc!r}")
                last = now


# -- checks of an AGV's records ---------------------------------------------------------------


def problems_of(agv: Agv) -> list[str]:
    """What went wrong for this AGV, from its own records (empty: all well)."""
    with agv.lock:
        out = [f"crash: {c}" for c in agv.crashes] + [f"reported {e['errorType']}: {e['errorDescription']}" for e in agv.error_log]
        orders = [(t, o) for t, o in agv.orders if isinstance(o, dict)]
        if not orders:
            return out + ["received no order"]
        # orderUpdateIds per orderId never go down (equal ones are resends).
        updates: dict[str, list[int]] = defaultdict(list)
        for _, order in orders:
            updates[order.get("orderId")].append(order.get("orderUpdateId"))
        out += [f"orderUpdateIds of {oid} go down: {ids}" for oid, ids in updates.items() if any(b < a for a, b in itertools.pairwise(ids))]
        # headerIds of the master's messages strictly increase per topic.
        out += [f"headerIds on {topic} do not increase: {ids}" for topic, ids in agv.master_header_ids.items()
                if any(b <= a for a, b in itertools.pairwise(ids))]
        # No node reached before an order received released it.
        for when, order_id, sequence_id in agv.reached:
            released = {n.get("sequenceId") for t, o in orders if t <= when and o.get("orderId") == order_id
                        for n in o.get("nodes", []) if n.get("released")}
            if sequence_id not in released:
                out.append(f"reached node {sequence_id} of {order_id} {when - orders[0][0]:.3f} s after the first order, "
                           f"before it was released (released: {sorted(released)})")
        # At the end of its route: the last node of the order, nothing left.
        last = max((n.get("sequenceId", -1) for _, o in orders if o.get("orderId") == agv.order_id for n in o.get("nodes", [])), default=-1)
        if agv.last_sequence_id != last or agv.next != len(agv.nodes):
            out.append(f"stopped at node {agv.last_sequence_id} ({len(agv.nodes) - agv.next} nodes left), the route ends at {last}")
    return out


# -- the AGV by itself, on an in-process amqtt broker -----------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def amqtt_broker(port: int) -> Iterator[None]:
    """An amqtt broker on its own event loop in a thread, for as long as the block runs."""
    import amqtt.broker as broker_module  # a dependency of attnplan (attnplan broker)
    config = {"listeners": {"default": {"type": "tcp", "bind": f"127.0.0.1:{port}"}},
              "plugins": {"amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}}}
    loop = asyncio.new_event_loop()
    started, failed = threading.Event(), []
    done: asyncio.Event | None = None

    async def serve() -> None:
        nonlocal done
        done = asyncio.Event()
        broker = broker_module.Broker(config)
        try:
            await broker.start()
        except Exception as exc:
            failed.append(exc)
            return
        finally:
            started.set()
        await done.wait()
        await broker.shutdown()

    thread = threading.Thread(target=loop.run_until_complete, args=(serve(),), daemon=True)
    thread.start()
    assert started.wait(10) and not failed, failed
    try:
        yield
    finally:
        loop.call_soon_threadsafe(done.set)
        thread.join(timeout=10)
        loop.close()


class Master:
    """A hand-driven master control for one AGV: publishes orders and actions, keeps what comes back."""

    def __init__(self, serial: str, port: int) -> None:
        self.serial, self.prefix = serial, f"uagv/v2/attnplan/{serial}/"
        self.states: list[Json] = []
        self.connection: list[str] = []
        self.header_ids: dict[str, int] = defaultdict(int)
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"master-{os.getpid()}", protocol=mqtt.MQTTv311)
        self.client.on_message = self._on_message
        subscribed = threading.Event()
        self.client.on_subscribe = lambda *args: subscribed.set()
        self.client.connect("127.0.0.1", port)
        self.client.subscribe([(self.prefix + "state", 0), (self.prefix + "connection", 1)])
        self.client.loop_start()
        assert subscribed.wait(5), "the broker did not acknowledge the subscription"

    def _on_message(self, client: Any, userdata: Any, message: Any) -> None:
        data = json.loads(message.payload)
        topic = message.topic.rsplit("/", 1)[-1]
        if topic == "state":
            self.states.append(data)
        else:
            self.connection.append(data["connectionState"])

    def send(self, topic: str, body: Json) -> None:
        header = {"headerId": self.header_ids[topic], "timestamp": utc_now(), "version": VERSION,
                  "manufacturer": "attnplan", "serialNumber": self.serial}
        self.header_ids[topic] += 1
        self.client.publish(self.prefix + topic, json.dumps({**header, **body}), qos=0).wait_for_publish(2)

    def wait_for(self, what: str, condition: Callable[[Json], bool], timeout: float = 5.0) -> Json:
        """The first state from now on that meets ``condition``."""
        seen, deadline = len(self.states), time.monotonic() + timeout
        while time.monotonic() < deadline:
            for state in self.states[seen:]:
                if condition(state):
                    return state
            time.sleep(0.01)
        raise AssertionError(f"no state with {what}; last: {self.states[-1] if self.states else None}")

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


def lane(n: int, released: int, first: int = 0, speed: float = 10.0) -> tuple[list[Json], list[Json]]:
    """Nodes first..n-1 of a lane along x (1 m apart) and their edges; the first ``released`` nodes released."""
    nodes = [{"nodeId": f"n{i}", "sequenceId": 2 * i, "released": i < released, "actions": [],
              "nodePosition": {"x": float(i), "y": 0.0, "mapId": "lanes"}} for i in range(first, n)]
    edges = [{"edgeId": f"e{i}", "sequenceId": 2 * i + 1, "released": i + 1 < released, "startNodeId": f"n{i}", "endNodeId": f"n{i + 1}",
              "maxSpeed": speed, "actions": []} for i in range(first, n - 1)]
    return nodes, edges


def test_the_agv_drives_the_released_base_only_and_stitches_updates():
    port = free_port()
    with amqtt_broker(port):
        master = Master("r1", port)
        agv = Agv("r1", "127.0.0.1", port)
        try:
            fresh = master.wait_for("a fresh AGV", lambda s: True)
            assert [fresh[k] for k in ("orderId", "lastNodeId", "lastNodeSequenceId", "nodeStates", "edgeStates", "driving")] == ["", "", 0, [], [], False]
            deadline = time.monotonic() + 5
            while "ONLINE" not in master.connection and time.monotonic() < deadline:
                time.sleep(0.01)
            assert master.connection[-1] == "ONLINE"

            nodes, edges = lane(3, released=2)  # n0 -e0- n1 released; e1, n2 horizon
            master.send("order", {"orderId": "o1", "orderUpdateId": 0, "nodes": nodes, "edges": edges})
            at_n1 = master.wait_for("n1 reached and standing", lambda s: s["lastNodeSequenceId"] == 2 and not s["driving"])
            assert [n["sequenceId"] for n in at_n1["nodeStates"]] == [4] and [e["sequenceId"] for e in at_n1["edgeStates"]] == [3]
            assert at_n1["agvPosition"]["x"] == 1.0 and at_n1["agvPosition"]["positionInitialized"]
            master.send("order", {"orderId": "o1", "orderUpdateId": 0, "nodes": nodes, "edges": edges})  # a resend: ignored
            master.wait_for("a state after the resend", lambda s: True)
            time.sleep(0.2)
            assert agv.last_sequence_id == 2 and agv.pose[0] == 1.0 and not agv.driving  # never past the base

            nodes, edges = lane(4, released=4, first=1, speed=2.0)  # stitching node n1, then n2 and n3 released
            master.send("order", {"orderId": "o1", "orderUpdateId": 1, "nodes": nodes, "edges": edges})
            master.wait_for("driving again", lambda s: s["driving"])
            master.send("instantActions", {"actions": [{"actionId": "p1", "actionType": "startPause", "blockingType": "HARD"}]})
            paused = master.wait_for("paused", lambda s: s["paused"] and not s["driving"])
            time.sleep(0.1)
            assert agv.pose[0] == paused["agvPosition"]["x"] < 3.0
            master.send("order", {"orderId": "o1", "orderUpdateId": 0, "nodes": nodes, "edges": edges})  # stale
            master.wait_for("the stale update refused", lambda s: [e["errorType"] for e in s["errors"]] == ["orderUpdateError"])
            master.send("instantActions", {"actions": [{"actionId": "p2", "actionType": "stopPause", "blockingType": "HARD"}]})
            end = master.wait_for("the end of the lane", lambda s: s["lastNodeSequenceId"] == 6 and not s["driving"])
            assert end["nodeStates"] == [] and end["edgeStates"] == [] and end["agvPosition"]["x"] == 3.0 and end["orderUpdateId"] == 1
            assert {a["actionId"]: a["actionStatus"] for a in end["actionStates"]} == {"p1": "FINISHED", "p2": "FINISHED"}
            master.send("instantActions", {"actions": [{"actionId": "c1", "actionType": "cancelOrder", "blockingType": "HARD"}]})
            master.wait_for("nothing to cancel", lambda s: "noOrderToCancel" in [e["errorType"] for e in s["errors"]])
        finally:
            agv.stop()
            time.sleep(0.1)
            master.close()
    assert [sequence_id for _, _, sequence_id in agv.reached] == [0, 2, 4, 6]
    assert [s["headerId"] for s in master.states] == list(range(len(master.states)))
    assert master.connection[-1] == "OFFLINE"
    # What problems_of makes of it: exactly the faults this test put in.
    assert problems_of(agv) == ["reported orderUpdateError: orderUpdateId 0 < 1", "reported noOrderToCancel: no order to cancel",
                                "orderUpdateIds of o1 go down: [0, 0, 1, 0]"]


# -- attnplan's master control and broker with the independent AGVs ---------------------------


class Spawned:
    """An ``attnplan`` subprocess whose output is read in threads (no full pipe ever blocks it)."""

    def __init__(self, *args: str) -> None:
        env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.process = subprocess.Popen([sys.executable, "-m", "attnplan", *args], cwd=ROOT, env=env, text=True,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.stdout: queue.Queue[str] = queue.Queue()
        self.lines: list[str] = []
        self.err: list[str] = []
        threading.Thread(target=self._read, args=(self.process.stdout, self.stdout), daemon=True).start()
        threading.Thread(target=self._read, args=(self.process.stderr, None), daemon=True).start()

    def _read(self, stream: Any, lines: queue.Queue[str] | None) -> None:
        for line in stream:
            (self.lines if lines is not None else self.err).append(line)
            if lines is not None:
                lines.put(line)

    def wait_line(self, start: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self.stdout.get(timeout=left)
            except queue.Empty:
                break
            if line.startswith(start):
                return line.strip()
        raise AssertionError(f"no line {start!r} in {timeout} s: {self.output()}")

    def output(self) -> str:
        return f"exit {self.process.poll()}\nstdout:\n{''.join(self.lines)}stderr:\n{''.join(self.err)}"

    def end(self) -> None:
        """SIGTERM, then SIGKILL if it does not go within 5 s."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)


def test_attnplan_master_runs_figure4_on_independent_agvs(tmp_path: Path, monkeypatch):
    # Only the timeout below bounds a run: an AGV thread starved of CPU on a loaded machine is no
    # failure. A renamed or missing option fails the test (the controller exits 2 at once).
    patience = ["--stall-timeout", "100000"]
    plan_file = tmp_path / "figure4.plan.json"
    assert main(["solve", str(FIGURE4), "-o", str(plan_file), "-q"]) == 0
    robots = [robot["name"] for robot in json.loads(plan_file.read_text())["robots"]]
    assert len(robots) == 3
    # Each AGV and the master log in (attnplan broker refuses to start without a password file).
    passwd = tmp_path / "passwd"
    for name in ["master", *robots]:
        monkeypatch.setenv("ATTNPLAN_MQTT_PASSWORD", f"pw-{name}")
        assert main(["broker", "--add-user", name, "--password-file", str(passwd)]) == 0
    monkeypatch.delenv("ATTNPLAN_MQTT_PASSWORD")
    (tmp_path / "master.secret").write_text("pw-master\n")
    port = free_port()
    spawned: list[Spawned] = []
    agvs: list[Agv] = []
    ended = False
    try:
        broker = Spawned("broker", "--listen", f"127.0.0.1:{port}", "--password-file", str(passwd))
        spawned.append(broker)
        assert broker.wait_line("broker listening on", timeout=30) == f"broker listening on 127.0.0.1:{port}"
        for name in robots:  # online before the master: it finds them retained
            agvs.append(Agv(name, "127.0.0.1", port, login=(name, f"pw-{name}")))
        controller = Spawned("controller", str(plan_file), "--mqtt", f"127.0.0.1:{port}", "--time-scale", "0.03", "--connect-timeout", "30",
                             "--mqtt-username", "master", "--mqtt-password-file", str(tmp_path / "master.secret"),
                             *patience, "-q")
        spawned.append(controller)
        with suppress(subprocess.TimeoutExpired):
            ended = controller.process.wait(timeout=60) is not None
        time.sleep(0.1)  # the last states and messages in flight
    finally:
        for agv in agvs:
            agv.stop()
        for process in reversed(spawned):
            process.end()
    problems = {agv.serial: problems_of(agv) for agv in agvs}
    out = "".join(controller.lines)
    report = f"AGVs: {problems}\ncontroller {controller.output()}"
    assert ended, f"the controller did not end within 60 s\n{report}"
    assert controller.process.returncode == 0, report
    assert re.search(r"^mission over at t=.*: 3/3 robots at their goal", out, re.M), report
    assert re.search(r"^realised run\b.*: 0 violations", out, re.M), report
    assert not any(problems.values()), report
