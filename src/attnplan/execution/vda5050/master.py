"""attnplan as VDA 5050 master control (sans-IO): the controller's steps become orders.

Each robot of the plan is an AGV (``serialNumber`` = robot name) with one order along its
route: a node per waypoint (cell centres on a map, arc lengths on a lane), an edge per step.
The :class:`~attnplan.execution.controller.Controller` runs with ``run_ahead``: each of its
steps runs to the next point that needs a decision (the entry of a critical segment without a
granted operator, a precedence not yet met, a check, the goal), and the master releases the
order's base exactly that far, with an order update (``orderUpdateId`` + 1) that stitches on
the previous base end; the rest of the route (up to ``horizon`` nodes) is the horizon. So an
AGV's released base ends before a critical segment until an operator is granted.

The AGVs' ``state`` messages become the controller's state reports: the waypoint of
``lastNodeSequenceId``, busy while driving or while released nodes remain, acknowledged when
the AGV holds the update that carried the step. Safety stays with the arbiter, and the master
believes no state that the AGV cannot have sent (anybody who can publish on the broker can
speak for an AGV). A safety fault, when a state

- puts the AGV past its released base (its last node, a released node it holds, or an
  ``agvPosition`` more than ``position_tolerance`` off the base);
- goes backwards (a last node behind one it reported, its position back along the route);
- gets further than it can have driven since its last state (at most (1 + ``speed_margin``)
  x its speed, plus ``report_latency`` wall seconds, a node and the tolerance);
- holds what the master never sent (an ``orderUpdateId`` above its last, a node not of its
  order, an order it never gave);
- has a ``headerId`` not above the last: the count restarts only after the AGV went away
  (its OFFLINE or the broker's last will, CONNECTIONBROKEN), and an ONLINE while it is online
  resets nothing; a restarted AGV's first state is held to the same rules;

or when a message the master did not publish turns up on an AGV's ``order`` or
``instantActions`` topic (it subscribes to them: only it may write there), or an AGV under a
safety stop drives, gets further on or is no longer paused with nodes to drive (the master
sends no stopPause). A fault stops the AGV (``startPause``; ``cancelOrder`` too once it moved
again), is reported (:attr:`Vda5050Master.reports`, counted as violations of the realised
run) and fails the robot, which keeps any operator it holds: the forged state never reaches
the controller, so it frees no operator. A state that is further on than the AGV can be at
its planned speed (within the tolerance), but not so far as to be a fault, is held, not
believed, until the AGV can be there: a forgery just ahead of the AGV is then contradicted by
the AGV's own next state before it frees an operator or a cell. A lost connection is a disconnection: the robot
fails if it is not back within the controller's ``reconnect_timeout``. Malformed or foreign
messages are logged and ignored. Like the controller, the master takes the time and returns
what to publish.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from ...errors import InputError
from ...model import Plan, Policy
from ..controller import Controller, ControllerOptions, ExecutionResult
from ..protocol import MessageError
from ..simulate import reported_policy
from ...waypoints import Route, route_for
from .messages import QOS, RETAIN, Publish, Topics, check_level, validate

logger = logging.getLogger(__name__)

GRID_MAP = "attnplan-grid"
ECHOES = 256  # messages per topic kept to recognise our own when the broker sends them back


def node_positions(route: Route, lane: bool) -> list[tuple[float, float]]:
    """Where each waypoint is: on a lane at (arc length, 0); on a map a cell (c, r) at its
    centre (c + 0.5, -(r + 0.5)) in a right-handed frame whose origin is the map's top-left
    corner (VDA 5050 maps: x right, y up; map rows run down), a point on the line between
    cells where it lies."""
    if lane:
        return [(x, 0.0) for x in route.positions]
    points: list[tuple[float, float] | None] = [None if c is None else (c[0] + 0.5, -(c[1] + 0.5)) for c in route.cells]
    for k, point in enumerate(points):
        if point is None:
            a = max(i for i in range(k) if route.cells[i] is not None)
            b = min(i for i in range(k + 1, len(points)) if route.cells[i] is not None)
            pa, pb = points[a], points[b]
            assert pa is not None and pb is not None
            f = (route.positions[k] - route.positions[a]) / (route.positions[b] - route.positions[a])
            points[k] = (pa[0] + f * (pb[0] - pa[0]), pa[1] + f * (pb[1] - pa[1]))
    return [p for p in points if p is not None]


@dataclass
class _Order:
    """The order the master has given an AGV: its id, the waypoint of sequenceId 0, the
    latest update, and the base of that update (stitch .. released)."""

    order_id: str
    first: int
    update_id: int = 0
    stitch: int = 0
    released: int = 0
    taken: bool = False  # seen in a state of the AGV


@dataclass
class _Agv:
    """The master's view of one AGV."""

    name: str
    route: Route
    speed: float
    node_ids: list[str]
    points: list[tuple[float, float]]
    map_id: str
    online: bool = False
    reported: bool = False  # a state since it came online
    header: int | None = None  # headerId of its last state on this connection
    order: _Order | None = None
    orders: dict[str, _Order] = field(default_factory=dict)  # every order we gave it, by orderId
    released: int = 0  # the last waypoint ever released to it
    waypoint: int = 0  # the last one it reported
    last_order: tuple[tuple[str, int], float] | None = None  # (orderId, orderUpdateId) last sent, and when (plan time)
    step_seq: int | None = None  # the controller's step the latest order update carries
    query_seq: int | None = None
    seq: int = 0
    stopped: str | None = None  # why the master stopped it
    step: float = 0.0  # its route's longest edge: a report may always be one node on (a burst of states)
    seen_at: float | None = None  # plan time of its last accepted state (after the start)
    seen_x: float = 0.0  # the furthest arc length an accepted state put it at
    pos_x: float | None = None  # the arc length of its last agvPosition (None: none yet on this process)
    pause_seen: bool = False  # under a safety stop: a state has shown it paused
    pause_x: float = 0.0  # where it stood then
    moving: bool = False  # under a safety stop, seen moving again (one fault per such episode)
    paused_at: float | None = None  # wall time of the last startPause of a safety stop
    stopped_wall: float | None = None  # wall time of the safety stop
    held: tuple[float, int, float | None, dict[str, Any]] | None = None  # a state not believed yet: (plan time it can be, waypoint, arc, state)
    arrivals: list[tuple[float, int]] = field(default_factory=list)  # (plan time, waypoint) first reported
    releases: list[tuple[float, int]] = field(default_factory=list)  # (plan time, waypoint) released up to


class Vda5050Master:
    """Master control of ``plan``'s robots over VDA 5050 (see the module docstring).

    Times: ``wall`` (seconds, monotonic) in and out; plan time = (wall - start) / ``time_scale``.
    ``clock`` gives the unix time of the messages' timestamps.
    """

    def __init__(
        self,
        plan: Plan,
        topics: Topics = Topics(),
        *,
        options: ControllerOptions = ControllerOptions(),
        time_scale: float = 1.0,
        horizon: int = 20,
        position_tolerance: float = 0.5,
        resend_interval: float = 0.2,
        speed_margin: float = 1.0,
        report_latency: float = 0.2,
        on_event: Callable[[float, str], None] | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        for robot in plan.robots:
            try:
                check_level(robot.name, "robot name")
            except ValueError as exc:
                raise InputError(f"{exc} (it is the AGV's serial number)") from None
        self.plan, self.topics, self.time_scale, self.horizon, self.on_event = plan, topics, time_scale, horizon, on_event
        self.position_tolerance = position_tolerance  # metres an agvPosition may lie off the released base
        self.resend_interval = resend_interval  # wall seconds between two sendings of one order update
        # A report further on than the AGV can have driven since its last one is a fault: at
        # most (1 + speed_margin) x its speed (a noisy drive is faster than planned), plus what
        # report_latency wall seconds of delay to its last report, a node and the position
        # tolerance allow (states that arrive in a burst).
        self.speed_margin, self.report_latency = speed_margin, report_latency
        self.clock = clock or time.time
        self.controller = Controller(plan, replace(options, run_ahead=True), on_event=on_event)
        self.agvs: dict[str, _Agv] = {}
        for robot in plan.robots:
            route = route_for(robot)
            lane = not robot.path  # waypoints.route_for: a robot without a grid path drives a lane
            ids = [f"{robot.name}-w{k}" if lane or c is None else f"x{c[0]}y{c[1]}" for k, c in enumerate(route.cells)]
            self.agvs[robot.name] = _Agv(robot.name, route, robot.speed, ids, node_positions(route, lane), f"lane-{robot.name}" if lane else GRID_MAP,
                                         step=max((b - a for a, b in zip(route.positions, route.positions[1:])), default=0.0))
        self.run_id = secrets.token_hex(4)  # orderIds of this master differ from any earlier one's
        self.order_numbers = itertools.count(1)
        self.headers: dict[tuple[str, str], int] = {}
        # What it published on each AGV's order and instantActions topics, by headerId (the
        # latest ECHOES of each): the broker sends them back; anything else there is not ours.
        self.published: dict[tuple[str, str], dict[int, dict[str, Any]]] = {}
        self.started_at: float | None = None
        self.now = 0.0
        self.rejected = 0  # malformed or foreign messages ignored
        self.farewell_sent = False
        self.reports: list[str] = []  # safety faults: what no honest AGV reports, the AGV stopped for it (a violation of the run)

    # -- the interface of a driver ----------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.controller.done

    @property
    def waiting_for(self) -> list[str]:
        return [a.name for a in self.agvs.values() if not (a.online and a.reported)]

    def subscriptions(self) -> list[tuple[str, int]]:
        """The AGVs' state and connection; and the topics only the master may write (order,
        instantActions): a message there that it did not publish is a forgery. (A broker whose
        ACL does not let the master read them just sends nothing back.)"""
        return [(self.topics.pattern(kind), QOS[kind]) for kind in ("state", "connection", "order", "instantActions")]

    def plan_time(self, wall: float) -> float:
        return 0.0 if self.started_at is None else (wall - self.started_at) / self.time_scale

    def deadline(self) -> float | None:
        """Wall time of the next timer (the controller's, or when a held state can be true), if any."""
        if self.started_at is None:
            return None
        due = self.controller.next_deadline()
        if due is None:
            return None
        held = [a.held[0] for a in self.agvs.values() if a.held is not None and a.stopped is None]
        return self.started_at + min([due, *held]) * self.time_scale

    def receive(self, topic: str, payload: bytes, wall: float) -> list[Publish]:
        """One MQTT message; returns what to publish. Never raises on a bad message."""
        parsed = self.topics.parse(topic)
        agv = self.agvs.get(parsed[0]) if parsed else None
        if parsed is None or agv is None:
            return self._ignore(f"a message on a foreign topic {topic!r}")
        kind = parsed[1]
        try:
            message = validate(kind, json.loads(payload.decode("utf-8")))
        except (ValueError, RecursionError) as exc:  # MessageInvalid, JSON or UTF-8 errors
            return self._ignore(f"a malformed {kind} message of {agv.name}: {exc}")
        if message["serialNumber"] != agv.name or message["manufacturer"] != self.topics.manufacturer:
            return self._ignore(f"a {kind} message on {agv.name}'s topic from {message['manufacturer']}/{message['serialNumber']}")
        self.now = self.plan_time(wall)
        if kind == "connection":
            out = self._connection(agv, message, wall)
        elif kind == "state":
            out = self._state(agv, message, wall)
        elif kind in ("order", "instantActions"):
            out = self._heard(agv, kind, message)
        else:
            out = []
        return out + self.farewell()

    def timer(self, wall: float) -> list[Publish]:
        if self.started_at is None:
            return []
        self.now = self.plan_time(wall)
        out: list[Publish] = []
        for agv in self.agvs.values():
            if agv.held is not None and agv.held[0] <= self.now + 1e-9:
                _, k, arc, message = agv.held
                agv.held = None
                if agv.stopped is None and not self.done:
                    out += self._believe(agv, message, k, arc)
        return out + self._translate(self.controller.on_timer(self.now)) + self.farewell()

    def result(self) -> ExecutionResult:
        return self.controller.result()

    def deliver(self, outgoing, wall: float) -> list[Publish]:
        """What to publish for messages the controller gave outside :meth:`receive` and
        :meth:`timer` (an operator's confirmation at the console: the order update that
        releases the segment)."""
        if self.started_at is not None:
            self.now = self.plan_time(wall)
        return self._translate(outgoing) + self.farewell()

    # -- connection and state ---------------------------------------------------------------
    def _ignore(self, why: str) -> list[Publish]:
        self.rejected += 1
        logger.warning("ignored %s", why)
        return []

    def _connection(self, agv: _Agv, message: dict[str, Any], wall: float) -> list[Publish]:
        # In the order they arrive: a broker publishes an old connection's last will before it
        # admits a new connection of the same client (it closes the old one first). Timestamps
        # cannot order them: a will's is that of its connection's start (6.14).
        # The headerIds of states restart (a new process numbers from 0) only after the AGV went
        # away: its OFFLINE or the broker's last will. An ONLINE while it is online (the retained
        # one again, the same process back after a broker restart, or anybody's forgery)
        # resets nothing: else a forged ONLINE would let a forged state through.
        state = message["connectionState"]
        if state == "ONLINE":
            if not agv.online:
                agv.header, agv.pos_x = None, None  # maybe a new process: numbers from 0, stands at its last node
                agv.online, agv.reported = True, False
                self._event(lambda: f"{agv.name} online")
                if self.started_at is not None:
                    return self._translate(self.controller.on_connect(agv.name, self.now))
            return []
        if agv.online:
            agv.online, agv.header, agv.pos_x = False, None, None  # a new connection may be a new process, numbering from 0
            self._event(lambda: f"{agv.name} {'went offline' if state == 'OFFLINE' else 'lost its connection (last will)'}")
            if self.started_at is not None:
                return self._translate(self.controller.on_disconnect(agv.name, self.now))
        return []

    def _state(self, agv: _Agv, message: dict[str, Any], wall: float) -> list[Publish]:
        if agv.stopped is not None:
            return self._watch_stopped(agv, message, wall)
        if self.started_at is not None and not self.done and message["orderId"] not in agv.orders and (message["nodeStates"] or message["driving"]):
            # No order of ours: nobody may have given it one (an order of an earlier master
            # run, kept over a restart, has no nodes left: it is not driven).
            return self._stop(agv, f"drives order {message['orderId']!r}, which the master never sent")
        # Only a state that names a node of the AGV's route counts, also for its headerId: a
        # foreign one must not make the AGV's own next states look stale.
        k = self._waypoint(agv, message) if self.started_at is not None else None
        if k is False:
            return []
        header = message["headerId"]
        if agv.header is not None and header <= agv.header:
            return self._stop(agv, f"sent a stale state (headerId {header}, not above {agv.header})")
        agv.header = header
        if not agv.online:
            # A state is the surest sign of a connection: its ONLINE may be lost or overtaken.
            logger.info("%s: a state before its ONLINE: online", agv.name)
            self._connection(agv, {"connectionState": "ONLINE"}, wall)
            agv.header = header
        if self.started_at is None:
            if message["lastNodeId"] not in ("", agv.node_ids[0]):
                self._event(lambda: f"{agv.name} reports node {message['lastNodeId']!r}, but the mission has not started: waiting for it at its start")
                return []
            agv.reported = True
            return self._start(wall) if not self.waiting_for else []
        if k is None:  # no order taken yet; or it lost its pose (restarted without a state file): where it was seen
            if agv.order is not None and agv.order.taken:
                logger.warning("%s reports no last node; taken to be at waypoint %d", agv.name, agv.waypoint)
            k = agv.waypoint
        if k > agv.released:
            return self._stop(agv, f"reports waypoint {k} past its released base (waypoint {agv.released})")
        off = self._off_base(agv, k, message.get("agvPosition"))
        if off is not None:
            return self._stop(agv, off)
        # Where on the edge from its last node it is (that is where an AGV is): a projection on
        # the whole base could pick a later pass of the same place, and look like a jump.
        arc = self._arc(agv, k, min(k + 1, agv.released), message.get("agvPosition"))
        fault = None if self.done else self._contradiction(agv, k, arc, message)
        if fault is not None:
            return self._stop(agv, fault)
        agv.held = None  # a later state that agrees with it: this one says more
        x = max(agv.route.positions[k], arc if arc is not None else -math.inf)
        if agv.seen_at is not None and not self.done and x > agv.seen_x + self.position_tolerance + 1e-9:
            # What it reports frees operators and cells: believed only once the AGV can be there
            # at its planned speed (its orders' maxSpeed), within the position tolerance. A
            # report that came sooner (a drive faster than planned, a burst of states; or a
            # forgery ahead of the AGV, which its next state then contradicts: a fault that
            # frees nothing) waits until then. No other client can hurry that time.
            can_be = agv.seen_at + (x - agv.seen_x - self.position_tolerance) / agv.speed
            if can_be > self.now + 1e-9:
                logger.debug("%s: state %d at waypoint %d held until t=%.3f", agv.name, header, k, can_be)
                agv.held = (can_be, k, arc, message)
                return []
        return self._believe(agv, message, k, arc)

    def _believe(self, agv: _Agv, message: dict[str, Any], k: int, arc: float | None) -> list[Publish]:
        """A state found true: what the AGV did becomes the controller's report."""
        header = message["headerId"]
        agv.seen_at, agv.seen_x = self.now, max(agv.seen_x, agv.route.positions[k], arc if arc is not None else -math.inf)
        if arc is not None:
            agv.pos_x = arc if agv.pos_x is None else max(agv.pos_x, arc)
        out: list[Publish] = []
        earlier = agv.orders.get(message["orderId"])
        if earlier is not None and earlier is not agv.order and message["nodeStates"]:
            # It drives an earlier order of ours: a restarted AGV that kept its order in its state
            # file took an update of it that crossed the new order we sent, and refuses the new
            # one while it has nodes to drive. Take the earlier order up again and release on it
            # what the new one was to release.
            logger.warning("%s drives our earlier order %s: taking it up again", agv.name, earlier.order_id)
            agv.order = earlier
            out += self._update(agv)
        order = agv.order
        ours = order is not None and message["orderId"] == order.order_id
        holds = ours and (bool(message["nodeStates"]) or k >= order.released)  # type: ignore[union-attr]
        if order is not None and not holds and not message["nodeStates"]:
            if ours or order.taken or order.first != k:
                out += self._new_order(agv, k)  # it had ours and lost it (a restart): a new one from where it stands
            else:
                out += self._send_order(agv)  # not taken yet: lost on the way
        elif order is not None and not holds:
            logger.warning("%s drives an order that is not ours (%s)", agv.name, message["orderId"])
        if ours:
            order.taken = True  # type: ignore[union-attr]
        if k > agv.waypoint:
            agv.arrivals.append((self.now, k))
            agv.waypoint = k
        first = agv.orders[message["orderId"]].first if message["orderId"] in agv.orders else 0
        ahead = any(n["released"] and first + n["sequenceId"] // 2 > k for n in message["nodeStates"]) if holds else False
        ack = None
        if holds and agv.step_seq is not None and message["orderUpdateId"] >= order.update_id:  # type: ignore[union-attr]
            ack = agv.step_seq
        elif agv.query_seq is not None:
            ack, agv.query_seq = agv.query_seq, None
        fatal = [e for e in message["errors"] if e["errorLevel"] == "FATAL"]
        route = agv.route
        agv.seq += 1
        report = {
            "type": "state", "seq": agv.seq, "robot": agv.name, "ack": ack, "waypoint": k,
            "cell": None if route.cells[k] is None else list(route.cells[k]), "heading": route.headings[k], "position": route.positions[k],
            "sensor": "unknown" if fatal else "centred", "busy": bool(message["driving"]) or ahead,
        }
        if fatal:
            self._event(lambda: f"{agv.name} reports a fatal error: " + "; ".join(f"{e['errorType']} {e.get('errorDescription', '')}".strip() for e in fatal))
        logger.debug("t=%.3f %s: state %d at waypoint %d (update %d of %s; ours %s, holds %s), busy %s, ack %s", self.now, agv.name, header, k,
                     message["orderUpdateId"], message["orderId"], ours, holds, report["busy"], ack)
        try:
            out += self._translate(self.controller.on_message(agv.name, report, self.now))
        except MessageError as exc:  # pragma: no cover - the report is ours
            logger.warning("%s: %s", agv.name, exc)
        return out

    def _heard(self, agv: _Agv, kind: str, message: dict[str, Any]) -> list[Publish]:
        """A message on the AGV's order or instantActions topic: ours back from the broker, or
        somebody else's, a safety fault (the AGV may act on it). An AGV already stopped is
        watched by its states instead (a forged stopPause that resumes it shows there; else
        each startPause of the master answered by one would be a fault without end)."""
        if self.published.get((agv.name, kind), {}).get(message["headerId"]) == message:
            return []
        if kind == "order":
            what = f"order {message['orderId']} update {message['orderUpdateId']}"
        else:
            what = "instant actions " + ", ".join(a["actionType"] for a in message["actions"])
        if agv.stopped is not None or self.done:
            logger.warning("%s was sent %s that the master never published", agv.name, what)
            return []
        return self._stop(agv, f"was sent {what} that the master never published (somebody else writes its {kind} topic)")

    def _contradiction(self, agv: _Agv, k: int, arc: float | None, message: dict[str, Any]) -> str | None:
        """Why the state (at waypoint ``k``, its agvPosition at arc length ``arc``) cannot be
        the AGV's own: what it holds the master never sent, it went backwards, or it got
        further than it can have driven since its last state. None when it can be."""
        order = agv.orders.get(message["orderId"])
        if order is not None and message["orderUpdateId"] > order.update_id:
            return (f"reports update {message['orderUpdateId']} of order {order.order_id}, which the master never sent "
                    f"(its last is {order.update_id})")
        if order is not None:
            for node in message["nodeStates"]:
                w = order.first + node["sequenceId"] // 2
                if node["sequenceId"] % 2 or w >= len(agv.node_ids) or agv.node_ids[w] != node["nodeId"]:
                    return f"holds node {node['nodeId']!r} (sequenceId {node['sequenceId']}) of order {order.order_id}, which the master never sent"
                if node["released"] and w > agv.released:
                    return f"holds node {node['nodeId']!r} released, past its released base (waypoint {agv.released}): the master never released it"
        if k < agv.waypoint:
            return f"reports waypoint {k}, behind waypoint {agv.waypoint} it reported before (an AGV only drives forward)"
        if agv.held is not None and k < agv.held[1]:
            return f"reports waypoint {k}, behind waypoint {agv.held[1]} of its state just before (headerId {agv.held[3]['headerId']}): one of them is not the AGV's"
        tolerance = self.position_tolerance
        before = [x for x in (agv.pos_x, None if agv.held is None else agv.held[2]) if x is not None]
        if arc is not None and before and arc < max(before) - tolerance:
            return f"reports its position {max(before) - arc:.3f} m back along its route (an AGV only drives forward)"
        if agv.seen_at is not None:
            x = max(agv.route.positions[k], arc if arc is not None else -math.inf)
            dt = max(0.0, self.now - agv.seen_at)
            limit = agv.seen_x + tolerance + agv.step + agv.speed * ((1.0 + self.speed_margin) * dt + self.report_latency / self.time_scale)
            if x > limit + 1e-9:
                return (f"reports arc length {x:.3f}, {x - agv.seen_x:.3f} further on than {dt:.3f} s before: "
                        f"more than it can have driven (at most to {limit:.3f})")
        return None

    def _arc(self, agv: _Agv, k: int, end: int, position: dict[str, Any] | None) -> float | None:
        """The arc length of ``position`` (an agvPosition) along the route between waypoints
        ``k`` and ``end``: of the nearest point of that stretch (the first of equals); None
        without a usable position."""
        if position is None or not position["positionInitialized"] or position["mapId"] != agv.map_id:
            return None
        p, route = (position["x"], position["y"]), agv.route
        best, arc = math.dist(p, agv.points[k]), route.positions[k]
        for j in range(k, min(end, route.last)):
            (ax, ay), (bx, by) = agv.points[j], agv.points[j + 1]
            dx, dy = bx - ax, by - ay
            length2 = dx * dx + dy * dy
            f = 0.0 if length2 == 0 else max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / length2))
            gap = math.hypot(p[0] - ax - f * dx, p[1] - ay - f * dy)
            if gap < best - 1e-9:
                best, arc = gap, route.positions[j] + f * (route.positions[j + 1] - route.positions[j])
        return arc

    def _watch_stopped(self, agv: _Agv, message: dict[str, Any], wall: float) -> list[Publish]:
        """A state of an AGV under the master's safety stop: until it shows itself paused, the
        startPause again (it may be lost); once paused, an AGV that drives, gets further on or
        is no longer paused with nodes to drive was resumed by a message the master never sent
        (it sends no stopPause): a fault, and startPause with cancelOrder (nothing left to
        resume)."""
        if self.done or self.started_at is None:
            return []
        order = agv.orders.get(message["orderId"])
        sequence = message["lastNodeSequenceId"]
        k = None if order is None or sequence % 2 else order.first + sequence // 2
        if k is not None and not (k < len(agv.node_ids) and agv.node_ids[k] == message["lastNodeId"]):
            k = None
        arc = self._arc(agv, agv.waypoint, agv.route.last, message.get("agvPosition"))
        known = [v for v in (None if k is None else agv.route.positions[k], arc) if v is not None]
        x = max(known) if known else None  # how far on it is, if it says so
        # Still: not driving, and paused or with nothing left to drive (cancelled: a stopPause
        # then resumes nothing, only a new order would, and that shows).
        still = not message["driving"] and (message["paused"] or not message["nodeStates"])
        due = agv.paused_at is None or wall - agv.paused_at >= self.resend_interval
        if not agv.pause_seen:
            if still:
                agv.pause_seen, agv.pause_x = True, agv.seen_x if x is None else x
                return []
            # Not paused a second after the stop: an AGV that does not pause, or whose every
            # startPause somebody answers. cancelOrder too: then it has nothing left to drive.
            late = agv.stopped_wall is not None and wall - agv.stopped_wall >= 1.0
            return self._pause(agv, wall, cancel=late) if due else []
        moved = x is not None and x > agv.pause_x + self.position_tolerance
        if still and not moved:
            agv.moving = False
            return []
        if not agv.moving:
            agv.moving = True
            what = "drives" if message["driving"] else "got further on" if moved else "is no longer paused"
            self._report(agv, f"{what} under the master's safety stop (resumed by a message the master never sent)")
            due = True
        return self._pause(agv, wall, cancel=True) if due else []

    def _off_base(self, agv: _Agv, k: int, position: dict[str, Any] | None) -> str | None:
        """Why ``position`` (the state's agvPosition) is not on the released base from
        waypoint ``k`` on, within ``position_tolerance``; None when it is (or none is given)."""
        if position is None or not position["positionInitialized"] or position["mapId"] != agv.map_id:
            return None
        p = (position["x"], position["y"])
        points = agv.points[k: agv.released + 1]
        gap = min([math.dist(p, points[0])] + [_to_segment(p, a, b) for a, b in zip(points, points[1:])])
        if gap <= self.position_tolerance:
            return None
        return f"reports position ({p[0]:.3f}, {p[1]:.3f}), {gap:.3f} off its released base (waypoints {k}..{agv.released})"

    def _waypoint(self, agv: _Agv, message: dict[str, Any]) -> int | None | bool:
        """The waypoint of the AGV's last node; None when it has none; False (and logged)
        when it names a node that is not on its route."""
        node, sequence = message["lastNodeId"], message["lastNodeSequenceId"]
        if node == "" and sequence == 0:
            return None
        order = agv.orders.get(message["orderId"])
        k = None if order is None or sequence % 2 else order.first + sequence // 2
        if k is None or k >= len(agv.node_ids) or agv.node_ids[k] != node:
            self._ignore(f"a state of {agv.name} at node {node!r} (sequenceId {sequence}) of order {message['orderId']!r}: not a node of its route")
            return False
        return k

    def _start(self, wall: float) -> list[Publish]:
        self.started_at = wall
        self.now = 0.0
        for agv in self.agvs.values():  # each stands at its start now: how far it gets is bounded from here on
            agv.seen_at, agv.seen_x = 0.0, agv.route.positions[0]
        self._event(lambda: f"all {len(self.agvs)} AGVs online: mission starts")
        return self._translate(self.controller.start(0.0))

    def _report(self, agv: _Agv, why: str) -> None:
        report = f"{agv.name} {why}: stopped"
        self.reports.append(report)
        logger.error("%s", report)
        self._event(lambda: f"safety fault: {report}")

    def _pause(self, agv: _Agv, wall: float, cancel: bool = False) -> list[Publish]:
        agv.paused_at = wall
        out = [self._instant(agv, "startPause", "HARD")]
        return out + [self._instant(agv, "cancelOrder", "HARD")] if cancel else out

    def _stop(self, agv: _Agv, why: str) -> list[Publish]:
        """A safety fault: stop the AGV (instant action startPause), report it and fail its
        robot, which keeps any operator it holds. What it reports from now on is not believed;
        it is watched for moving again (:meth:`_watch_stopped`)."""
        self._report(agv, why)
        agv.held = None  # nothing it said is believed now
        out = [self._instant(agv, "startPause", "HARD")]
        if agv.stopped is None and self.started_at is not None:
            agv.paused_at = agv.stopped_wall = self.started_at + self.now * self.time_scale  # wall time: resent no sooner than resend_interval
        if agv.stopped is None and self.started_at is not None and not self.done:
            agv.stopped = why
            out += self._translate(self.controller.fail(agv.name, self.now, f"VDA 5050: {why}; stopped with startPause"))
        return out

    # -- what the master sends ----------------------------------------------------------------
    def _translate(self, outgoing) -> list[Publish]:
        out: list[Publish] = []
        for name, command in outgoing:
            agv = self.agvs[name]
            kind = command["type"]
            if kind == "step":
                agv.step_seq = command["seq"]
                if command["target"] > agv.released:
                    agv.released = command["target"]
                    agv.releases.append((self.now, agv.released))
                out += self._update(agv)
                logger.debug("%s: step %d to %d at t=%.3f: update %d released to %d", name, command["seq"], command["target"], self.now,
                             agv.order.update_id, agv.order.released)  # type: ignore[union-attr]
            elif kind == "query":
                agv.query_seq = command["seq"]
                out.append(self._instant(agv, "stateRequest", "NONE"))
            # wait: the base ends where the AGV stands; turn: never with run_ahead
        return out

    def _new_order(self, agv: _Agv, k: int) -> list[Publish]:
        order_id = f"{agv.name}-{self.run_id}-{next(self.order_numbers)}"
        agv.order = agv.orders[order_id] = _Order(order_id, k, 0, k, max(k, agv.released))
        return self._send_order(agv)

    def _update(self, agv: _Agv) -> list[Publish]:
        """The order update that releases up to ``agv.released`` (or, when it is out already,
        the same update again: a resend the AGV ignores if it has it)."""
        order = agv.order
        if order is None:
            return self._new_order(agv, agv.waypoint)
        if agv.released > order.released:
            order.update_id += 1
            order.stitch, order.released = order.released, agv.released
        return self._send_order(agv)

    def _send_order(self, agv: _Agv) -> list[Publish]:
        """The AGV's order as it stands; the same update again only ``resend_interval`` wall
        seconds after its last sending. The controller resends after ``ack_timeout`` plan
        seconds, which at a small time scale is milliseconds: twenty AGVs resending that
        often would flood the broker, delay every message and cause more resends."""
        order = agv.order
        assert order is not None
        key = (order.order_id, order.update_id)
        if agv.last_order is not None and agv.last_order[0] == key and (self.now - agv.last_order[1]) * self.time_scale < self.resend_interval:
            return []
        agv.last_order = (key, self.now)
        return [self._order_message(agv)]

    def _order_message(self, agv: _Agv) -> Publish:
        order = agv.order
        assert order is not None
        route, last = agv.route, agv.route.last
        end = min(last, order.released + self.horizon)
        speed = agv.speed / self.time_scale  # metres per wall second

        def seq(k: int) -> int:
            return 2 * (k - order.first)

        # An order the AGV has not reported yet goes out whole, from its first node: if the
        # first update was lost, a later one alone would start at a base end the AGV never had,
        # and it would refuse every resend. An AGV that has the order refuses the whole one
        # (it does not stitch); its next state shows the order taken, and the resend stitches.
        start = order.stitch if order.taken else order.first

        nodes = [
            {"nodeId": agv.node_ids[k], "sequenceId": seq(k), "released": k <= order.released,
             "nodePosition": {"x": agv.points[k][0], "y": agv.points[k][1], "mapId": agv.map_id}, "actions": []}
            for k in range(start, end + 1)
        ]
        edges = [
            {"edgeId": f"{agv.node_ids[k]}-{agv.node_ids[k + 1]}", "sequenceId": seq(k) + 1, "released": k + 1 <= order.released,
             "startNodeId": agv.node_ids[k], "endNodeId": agv.node_ids[k + 1], "maxSpeed": speed,
             "length": route.positions[k + 1] - route.positions[k], "actions": []}
            for k in range(start, end)
        ]
        return self._publish(agv, "order", {"orderId": order.order_id, "orderUpdateId": order.update_id, "nodes": nodes, "edges": edges})

    def _instant(self, agv: _Agv, action: str, blocking: str) -> Publish:
        action_id = f"{action}-{self.run_id}-{next(self.order_numbers)}"
        return self._publish(agv, "instantActions", {"actions": [{"actionType": action, "actionId": action_id, "blockingType": blocking}]})

    def _publish(self, agv: _Agv, kind: str, body: dict[str, Any]) -> Publish:
        header_id = self.headers.get((agv.name, kind), 0)
        self.headers[(agv.name, kind)] = header_id + 1
        message = validate(kind, {**self.topics.header(agv.name, header_id, self.clock()), **body})
        sent = self.published.setdefault((agv.name, kind), {})
        sent[header_id] = message
        sent.pop(header_id - ECHOES, None)
        return (self.topics.topic(agv.name, kind), message, QOS[kind], RETAIN.get(kind, False))

    def farewell(self) -> list[Publish]:
        """At the end: AGVs that did not reach their goal get cancelOrder (once)."""
        if not self.done or self.farewell_sent:
            return []
        self.farewell_sent = True
        finished = self.controller.result().finished
        return [self._instant(a, "cancelOrder", "HARD") for a in self.agvs.values() if a.name not in finished]

    def _event(self, text: Callable[[], str]) -> None:
        if self.on_event is not None:
            self.on_event(self.now, text())

    # -- the realised run ------------------------------------------------------------------------
    def realised_policies(self) -> tuple[Policy, ...]:
        """Each robot's motion as the AGVs reported it: at a waypoint from its report until
        the base beyond it was released (it cannot have left before), then straight on to the
        next waypoint it reported (simulate.reported_policy). Supervision is judged on these
        (simulate.realised_violations)."""
        end = self.controller.result().end_time
        return tuple(reported_policy(agv.route.positions, agv.arrivals, agv.releases, end) for agv in self.agvs.values())


def _to_segment(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    """Distance from point p to segment ab."""
    (px, py), (ax, ay), (bx, by) = p, a, b
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    f = 0.0 if length2 == 0 else max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / length2))
    return math.hypot(px - ax - f * dx, py - ay - f * dy)
