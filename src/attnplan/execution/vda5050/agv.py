"""A simulated VDA 5050 AGV (sans-IO): the line-sensor robot, driven by orders.

It accepts orders and order updates as the spec's Figure 8 says (a new order only when idle
and starting where it stands; an update only when it stitches on the current base end; equal
``orderUpdateId``: a resend, ignored; lower: rejected with an orderUpdateError), drives the
released base only, edge by edge (each edge one step of :class:`~attnplan.execution.robot.
SimulatedDrive`: speed noise, stalls, losing the line), and publishes ``state`` on every
event and at least every ``state_interval`` seconds, ``visualization`` while driving,
``connection`` (retained, with the last will) and a ``factsheet``. Instant actions:
startPause, stopPause, cancelOrder, stateRequest, factsheetRequest. A fresh AGV stands where
its first order starts (a simulation's convenience); with a state file it keeps its last node
and position over restarts. Times are wall seconds; speeds are the edges' ``maxSpeed``; the
fault model's stalls are plan seconds (as in ``simulate``), ``time_scale`` wall seconds each.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...files import load_state_file, save_state_file
from ..robot import FaultModel, SimulatedDrive
from .messages import QOS, RETAIN, Publish, Topics, check_level, validate

logger = logging.getLogger(__name__)

INSTANT = ("startPause", "stopPause", "cancelOrder", "stateRequest", "factsheetRequest")


@dataclass
class _Leg:
    """The edge being driven: from ``start`` to ``end`` (positions), moving from ``moving_at``
    (after any stall) until ``finish`` (inf: the robot lost the line on it)."""

    edge: dict[str, Any]
    node: dict[str, Any]
    start: tuple[float, float]
    end: tuple[float, float]
    moving_at: float
    finish: float
    paused_at: float | None = None


class SimulatedAgv:
    """One AGV (see the module docstring); ``serial`` is its serial number (the robot's name)."""

    def __init__(
        self, serial: str, topics: Topics, faults: FaultModel, rng: np.random.Generator, *,
        state_file: str | None = None, state_interval: float = 1.0, visualization_interval: float = 0.5, clock=None,
        time_scale: float = 1.0,
    ) -> None:
        self.serial = check_level(serial, "serial number")
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"time_scale must be a positive number, not {time_scale!r}")
        self.time_scale = time_scale  # wall seconds per plan second: what a stall of the fault model lasts
        self.topics, self.state_interval, self.visualization_interval = topics, state_interval, visualization_interval
        self.clock = clock or time.time
        self.drive = SimulatedDrive(faults, rng)
        self.state_file = state_file
        self.headers: dict[str, int] = {}
        self.order_id, self.update_id = "", 0
        self.nodes: list[dict[str, Any]] = []  # nodes still to traverse (base and horizon), by sequenceId
        self.edges: list[dict[str, Any]] = []
        self.last_node_id, self.last_sequence = "", 0
        self.position: tuple[float, float, float, str] | None = None  # x, y, theta, mapId
        self.leg: _Leg | None = None
        self.paused = False
        self.errors: list[dict[str, Any]] = []  # the active ones: every FATAL, the latest warning
        self.error_count = 0
        self.action_states: list[dict[str, Any]] = []
        self.lost_line = False
        self.cancelled = False
        self.complete = False  # its order is driven to the end, with no horizon left
        self.factsheet_requested = False
        self.next_state = 0.0
        self.next_visualization = math.inf
        if state_file is not None:
            self._load()

    # -- files --------------------------------------------------------------------------------
    def _load(self) -> None:
        assert self.state_file is not None
        saved = load_state_file(self.state_file, "AGV state file", self._parse_state)
        if saved is not None:
            self.position, self.last_node_id, self.last_sequence, self.order_id, self.update_id = saved

    def _parse_state(self, data: Any) -> tuple:
        """Position, last node, its sequence id, order and update id from a state file's JSON."""
        if data.get("serialNumber") != self.serial:
            raise ValueError(f"it is the state of {data.get('serialNumber')!r}, not of {self.serial!r}")
        x, y, theta, map_id = data["x"], data["y"], data["theta"], data["mapId"]
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in (x, y, theta)) or not isinstance(map_id, str):
            raise ValueError("x, y, theta must be numbers and mapId a string")
        if not isinstance(data["lastNodeId"], str) or type(data["lastNodeSequenceId"]) is not int or not isinstance(data["orderId"], str):
            raise ValueError("lastNodeId, orderId must be strings and lastNodeSequenceId a whole number")
        if type(data["orderUpdateId"]) is not int:
            raise ValueError("orderUpdateId must be a whole number")
        return (float(x), float(y), float(theta), map_id), data["lastNodeId"], data["lastNodeSequenceId"], data["orderId"], data["orderUpdateId"]

    def _save(self) -> None:
        if self.state_file is None or self.position is None:
            return
        x, y, theta, map_id = self.position
        save_state_file(self.state_file, {"serialNumber": self.serial, "orderId": self.order_id, "orderUpdateId": self.update_id, "lastNodeId": self.last_node_id,
                                          "lastNodeSequenceId": self.last_sequence, "x": x, "y": y, "theta": theta, "mapId": map_id})

    # -- messages out --------------------------------------------------------------------------
    def _publish(self, kind: str, body: dict[str, Any]) -> Publish:
        header_id = self.headers.get(kind, 0)
        self.headers[kind] = header_id + 1
        message = validate(kind, {**self.topics.header(self.serial, header_id, self.clock()), **body})
        return (self.topics.topic(self.serial, kind), message, QOS[kind], RETAIN.get(kind, False))

    def will(self) -> Publish:
        """The last will, set when connecting: CONNECTIONBROKEN (its header is of that moment)."""
        return self._publish("connection", {"connectionState": "CONNECTIONBROKEN"})

    def online(self, wall: float) -> list[Publish]:
        """Just connected: ONLINE, the factsheet, a state."""
        return [self._publish("connection", {"connectionState": "ONLINE"}), self.factsheet(), self.state(wall)]

    def offline(self) -> Publish:
        return self._publish("connection", {"connectionState": "OFFLINE"})

    def state(self, wall: float) -> Publish:
        self.next_state = wall + self.state_interval
        body: dict[str, Any] = {
            "orderId": self.order_id, "orderUpdateId": self.update_id, "lastNodeId": self.last_node_id, "lastNodeSequenceId": self.last_sequence,
            "nodeStates": [{"nodeId": n["nodeId"], "sequenceId": n["sequenceId"], "released": n["released"]} for n in self.nodes],
            "edgeStates": [{"edgeId": e["edgeId"], "sequenceId": e["sequenceId"], "released": e["released"]} for e in self.edges],
            "driving": self.driving(wall), "paused": self.paused, "actionStates": self.action_states,
            "batteryState": {"batteryCharge": 80.0, "charging": False}, "operatingMode": "AUTOMATIC", "errors": self.errors,
            "safetyState": {"eStop": "NONE", "fieldViolation": False},
        }
        if logger.isEnabledFor(logging.DEBUG):  # its arguments cost, on every state
            logger.debug("%s: state at %s/%d, update %d, driving %s, leg %s, next %s", self.serial, self.last_node_id, self.last_sequence, self.update_id,
                         body["driving"], None if self.leg is None else (self.leg.node["sequenceId"], self.leg.paused_at, self.leg.finish - wall),
                         [(n["sequenceId"], n["released"]) for n in self.nodes[:3]])
        position = self.where(wall)
        if position is not None:
            body["agvPosition"] = position
            body["velocity"] = self._velocity(wall)
        return self._publish("state", body)

    def factsheet(self) -> Publish:
        return self._publish("factsheet", {
            "typeSpecification": {"seriesName": "attnplan simulated line follower", "agvKinematic": "DIFF", "agvClass": "CARRIER",
                                  "maxLoadMass": 0.0, "localizationTypes": ["GRID"], "navigationTypes": ["PHYSICAL_LINE_GUIDED"]},
            "physicalParameters": {"speedMin": 0.0, "speedMax": 1000.0, "accelerationMax": 1000.0, "decelerationMax": 1000.0,
                                   "heightMin": 0.1, "heightMax": 0.1, "width": 0.2, "length": 0.2},
            "protocolLimits": {"maxStringLens": {}, "maxArrayLens": {}, "timing": {"minOrderInterval": 0.0, "minStateInterval": 0.0}},
            "protocolFeatures": {"optionalParameters": [],
                                 "agvActions": [{"actionType": a, "actionScopes": ["INSTANT"]} for a in INSTANT]},
            "agvGeometry": {}, "loadSpecification": {},
        })

    # -- where it is ---------------------------------------------------------------------------
    def driving(self, wall: float) -> bool:
        leg = self.leg
        return leg is not None and leg.paused_at is None and not math.isinf(leg.finish) and wall >= leg.moving_at - 1e-9

    def where(self, wall: float) -> dict[str, Any] | None:
        if self.position is None:
            return None
        x, y, theta, map_id = self.position
        leg = self.leg
        if leg is not None and not math.isinf(leg.finish):
            now = leg.paused_at if leg.paused_at is not None else wall
            f = 0.0 if leg.finish <= leg.moving_at else min(1.0, max(0.0, (now - leg.moving_at) / (leg.finish - leg.moving_at)))
            x, y = leg.start[0] + f * (leg.end[0] - leg.start[0]), leg.start[1] + f * (leg.end[1] - leg.start[1])
        return {"x": x, "y": y, "theta": theta, "mapId": map_id, "positionInitialized": True}

    def _velocity(self, wall: float) -> dict[str, float]:
        leg = self.leg
        if leg is None or not self.driving(wall) or leg.finish <= leg.moving_at:
            return {"vx": 0.0, "vy": 0.0, "omega": 0.0}
        return {"vx": math.dist(leg.start, leg.end) / (leg.finish - leg.moving_at), "vy": 0.0, "omega": 0.0}

    # -- messages in ---------------------------------------------------------------------------
    def receive(self, topic: str, payload: bytes, wall: float) -> list[Publish]:
        wall = float(wall)  # positions and speeds computed from it go out as JSON numbers
        parsed = self.topics.parse(topic)
        if parsed is None or parsed[0] != self.serial or parsed[1] not in ("order", "instantActions"):
            # info, not warning: a broker without ACLs (or amqtt 0.12 unpatched) may send a new
            # client the retained messages of other clients' subscriptions
            logger.info("%s: ignored a message on %s", self.serial, topic)
            return []
        kind = parsed[1]
        out = self.advance(wall)
        try:
            message = validate(kind, json.loads(payload.decode("utf-8")))
        except (ValueError, RecursionError) as exc:
            logger.warning("%s: ignored a malformed %s: %s", self.serial, kind, exc)
            self._error("validationError", f"malformed {kind}: {exc}", "WARNING")
            return out + [self.state(wall)]
        if kind == "order":
            before = (self.order_id, self.update_id, self.error_count)
            self._order(message, wall)
            after = (self.order_id, self.update_id, self.error_count)
            verdict = ("refused: " + self.errors[-1]["errorDescription"] if after[2] > before[2]
                       else "taken" if after[:2] != before[:2] else "ignored (a resend)")
            logger.info("%s: order %s update %d %s", self.serial, message["orderId"], message["orderUpdateId"], verdict)
        else:
            self._instant_actions(message, wall)
        return out + self.advance(wall, force=True)

    def _error(self, kind: str, text: str, level: str, **refs: str) -> None:
        self.error_count += 1
        self.errors = [e for e in self.errors if e["errorLevel"] == "FATAL"][-8:] + [{
            "errorType": kind, "errorDescription": text, "errorLevel": level,
            "errorReferences": [{"referenceKey": k, "referenceValue": v} for k, v in refs.items()],
        }]

    def _order(self, order: dict[str, Any], wall: float) -> None:
        nodes, edges = order["nodes"], order["edges"]
        if not nodes or len(edges) != len(nodes) - 1 or any(n.get("nodePosition") is None for n in nodes):
            self._error("orderError", "an order needs nodes with positions and an edge between each two", "WARNING", orderId=order["orderId"])
            return
        first = nodes[0]
        busy = bool(self.nodes) or self.leg is not None
        if order["orderId"] != self.order_id:
            if busy:
                self._error("orderError", "a new order while the current one runs", "WARNING", orderId=order["orderId"])
                return
            if self.position is not None and self.last_node_id and first["nodeId"] != self.last_node_id:
                self._error("noRouteError", f"the order starts at {first['nodeId']}, not where the AGV stands ({self.last_node_id})", "WARNING",
                            orderId=order["orderId"])
                return
            self.order_id, self.update_id = order["orderId"], order["orderUpdateId"]
            self.nodes, self.edges = [dict(n) for n in nodes[1:]], [dict(e) for e in edges]
            self._reach(first)
            return
        if order["orderUpdateId"] < self.update_id:
            self._error("orderUpdateError", f"orderUpdateId {order['orderUpdateId']} is below {self.update_id}", "WARNING",
                        orderId=order["orderId"], orderUpdateId=str(order["orderUpdateId"]))
            return
        if order["orderUpdateId"] == self.update_id:
            return  # a resend of the update it holds
        base = [n for n in self.nodes if n["released"]]
        end = (base[-1]["nodeId"], base[-1]["sequenceId"]) if base else (self.last_node_id, self.last_sequence)
        if (first["nodeId"], first["sequenceId"]) != end:
            self._error("orderUpdateError", f"the update starts at {first['nodeId']}/{first['sequenceId']}, not at the base end {end[0]}/{end[1]}",
                        "WARNING", orderId=order["orderId"])
            return
        keep = first["sequenceId"]  # the stitching node stays as it was (6.6.2); the rest is replaced
        self.update_id = order["orderUpdateId"]
        self.nodes = [n for n in self.nodes if n["sequenceId"] <= keep] + [dict(n) for n in nodes[1:]]
        self.edges = [e for e in self.edges if e["sequenceId"] < keep] + [dict(e) for e in edges]
        self.complete = not self.nodes

    def _instant_actions(self, message: dict[str, Any], wall: float) -> None:
        for action in message["actions"]:
            kind, status = action["actionType"], "FINISHED"
            if kind == "startPause":
                self._pause(wall)
            elif kind == "stopPause":
                self._resume(wall)
            elif kind == "cancelOrder":
                self.leg, self.nodes, self.edges, self.cancelled = None, [], [], True
            elif kind == "factsheetRequest":
                self.factsheet_requested = True
            elif kind != "stateRequest":
                status = "FAILED"
                self._error("unknownAction", f"action {kind} is not supported", "WARNING", actionId=action["actionId"])
            self.action_states = self.action_states[-15:] + [{"actionId": action["actionId"], "actionType": kind, "actionStatus": status}]

    def _pause(self, wall: float) -> None:
        self.paused = True
        if self.leg is not None and self.leg.paused_at is None:
            self.leg.paused_at = wall

    def _resume(self, wall: float) -> None:
        self.paused = False
        leg = self.leg
        if leg is not None and leg.paused_at is not None:
            shift = wall - leg.paused_at
            leg.moving_at, leg.finish = leg.moving_at + shift, leg.finish + shift
            leg.paused_at = None

    # -- driving -------------------------------------------------------------------------------
    def _reach(self, node: dict[str, Any]) -> None:
        position = node["nodePosition"]
        theta = self.position[2] if self.position is not None else 0.0
        if self.leg is not None:
            theta = math.atan2(self.leg.end[1] - self.leg.start[1], self.leg.end[0] - self.leg.start[0])
        self.position = (float(position["x"]), float(position["y"]), theta, position["mapId"])
        self.last_node_id, self.last_sequence = node["nodeId"], node["sequenceId"]
        self.nodes = [n for n in self.nodes if n["sequenceId"] > node["sequenceId"]]
        self.edges = [e for e in self.edges if e["sequenceId"] > node["sequenceId"]]
        self.complete = not self.nodes
        self._save()

    def _start_leg(self, wall: float) -> None:
        if self.leg is not None or self.paused or self.lost_line or self.position is None or not self.edges or not self.nodes:
            return
        edge, node = self.edges[0], self.nodes[0]
        if not (edge["released"] and node["released"]) or edge["sequenceId"] != self.last_sequence + 1 or node["sequenceId"] != self.last_sequence + 2:
            return
        start = (self.position[0], self.position[1])
        end = (float(node["nodePosition"]["x"]), float(node["nodePosition"]["y"]))
        length = edge.get("length", math.dist(start, end))
        speed = edge.get("maxSpeed") or 1.0
        outcome = self.drive.step(length, speed, True)
        if outcome.fails:
            self.lost_line = True
            self.leg = _Leg(edge, node, start, end, wall, math.inf)
            self._error("lineLost", "the line sensors lost the line", "FATAL", edgeId=edge["edgeId"])
            return
        # The drive's duration is in wall seconds already (maxSpeed is per wall second); its stall
        # is in plan seconds: unscaled, a 3 s stall at time scale 0.1 stood the AGV for 30 plan
        # seconds, the controller's stall timeout.
        stall = outcome.stall * self.time_scale
        self.leg = _Leg(edge, node, start, end, wall + stall, wall + stall + outcome.duration)
        self.next_visualization = wall

    def advance(self, wall: float, *, force: bool = False) -> list[Publish]:
        """Everything due by ``wall``: edges completed, the next edge started, messages."""
        wall = float(wall)
        out: list[Publish] = []
        changed = force
        was_driving = self.driving(wall)
        # Edges driven by now, each next one started where the last ended (no stop between).
        while (leg := self.leg) is not None and leg.paused_at is None and leg.finish <= wall + 1e-9:
            self.leg = None
            self._reach(leg.node)
            changed = True
            self._start_leg(leg.finish)
        if self.leg is None:
            self._start_leg(wall)
            changed = changed or self.leg is not None
        if self.driving(wall) != was_driving:
            changed = True
        if self.factsheet_requested:
            self.factsheet_requested = False
            out.append(self.factsheet())
        if changed or wall >= self.next_state - 1e-9:
            out.append(self.state(wall))
        if self.driving(wall) and wall >= self.next_visualization - 1e-9:
            self.next_visualization = wall + self.visualization_interval
            body: dict[str, Any] = {"agvPosition": self.where(wall), "velocity": self._velocity(wall)}
            out.append(self._publish("visualization", body))
        return out

    def wake_at(self) -> float:
        """Wall time of the next thing to do."""
        due = self.next_state
        leg = self.leg
        if leg is not None and leg.paused_at is None and not math.isinf(leg.finish):
            due = min(due, leg.finish, max(leg.moving_at, self.next_visualization))
        return due

    @property
    def done(self) -> bool:
        """Cancelled, or its order is driven to the end with no horizon left."""
        return self.cancelled or (self.complete and self.leg is None and bool(self.order_id))
