"""The controller: executes a plan by dispatching commands to robot agents (sans-IO).

The controller never moves a robot into a critical segment without an operator: before the
step that enters a segment it asks the :class:`~attnplan.execution.arbiter.AttentionArbiter`,
and it releases the operator only once a fresh report of the robot (a ``seq`` above every
earlier one of this connection) puts it at or beyond the waypoint where the segment ends: a
replayed or delayed report from inside or before the segment never frees an operator. A robot that reaches a segment boundary earlier than planned waits there until the
planned entry time (so the plan's order is kept when everybody is on time), and then until
an operator is granted.

Robots that share a map keep the plan's order of moves (:func:`attnplan.mapf.tpg.move_order`),
which no delay can turn into a collision; a robot that would wait inside a segment for a
robot still to be granted an operator waits outside instead (holding an operator there could
starve that robot: a deadlock), and a robot with a speed profile stops where the plan stops
it (at the waypoint before a stop that lies between two).

It is sans-IO: ``start``, ``on_message``, ``on_timer``, ``on_connect`` and ``on_disconnect``
take the time (in plan seconds) and return the messages to send as ``(robot, message)``
pairs; ``next_deadline`` says when ``on_timer`` is due. The discrete-event simulation and the
TCP and serial drivers only move messages and keep the clock.

Commands are idempotent and acknowledged: every command carries a sequence number that the
robot's ``state`` answer repeats in ``ack``; a command without answer after ``ack_timeout``
is sent again, a robot busy for longer than expected is queried. A robot without progress for
``stall_timeout`` (or disconnected for ``reconnect_timeout``) is declared failed, and the
report says where. When a robot runs late on the plan by more than ``replan_threshold`` (at a
new waypoint, or still moving or waiting, seen on the timer), the remaining mission is
re-planned (receding horizon) with the library's solvers; see :meth:`Controller._replan`.
"""

from __future__ import annotations

import bisect
import heapq
import itertools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from ..errors import AttnplanError
from ..model import TOLERANCE, Attention, Check, Distribution, Operator, Plan, Policy, Problem, Robot, merge_segments
from ..mapf.tpg import move_order
from .arbiter import AttentionArbiter, AttentionRecord
from ..waypoints import Route, route_for

logger = logging.getLogger(__name__)

Outgoing = list[tuple[str, dict[str, Any]]]


class MessageError(ValueError):
    """A message from a robot that the controller cannot use (malformed or unknown type)."""


@dataclass(frozen=True)
class ControllerOptions:
    """How the controller reacts to the real world (times in plan seconds).

    replan_threshold: re-plan when a robot runs this much later than planned (None: never);
    replan_solver / replan_time_limit: the solver of the receding-horizon re-plan;
    hold_to_plan: robots early at a segment wait for its planned entry time;
    ack_timeout: resend or query after this long without answer;
    query_interval: a robot still busy past its expected end is queried again after
    ack_timeout, then twice as long each time, up to this (a stalled robot is not polled
    four times a second);
    stall_timeout: a robot without progress this long is declared failed;
    reconnect_timeout: a disconnected robot is declared failed after this long;
    watchdog: the run is stopped at this time, whatever happens (None: 20 x planned + 100);
    confirm_timeout: a granted operator must confirm within this long, or another is offered
    (None: no confirmation; a robot enters once granted);
    shift_grace: an operator may take a stay whose planned end is at most this long after the
    end of its shift (a robot a little late on a plan that ends a stay as the shift ends would
    otherwise wait the whole break);
    run_ahead: a step runs on to the next point that needs a decision (the entry of a segment
    not yet granted, a precedence not yet met, a check, the goal), and the robot turns by itself
    on the way: a VDA 5050 order's released base (execution/vda5050).
    """

    replan_threshold: float | None = 5.0
    replan_solver: str = "greedy"
    replan_time_limit: float = 0.05
    hold_to_plan: bool = True
    ack_timeout: float = 0.25
    query_interval: float = 2.0
    stall_timeout: float = 30.0
    reconnect_timeout: float = 300.0
    watchdog: float | None = None
    seed: int = 0
    confirm_timeout: float | None = None  # operators confirm before a robot enters (None: granted is watching)
    shift_grace: float = 5.0  # a stay may be granted if it would end at most this long after the shift
    run_ahead: bool = False  # steps run on to the next point that needs a decision; robots turn by themselves (VDA 5050 orders)


@dataclass(frozen=True)
class RobotFailure:
    """A robot that did not reach its goal, where it was, and why."""

    robot: str
    time: float
    waypoint: int
    where: str
    reason: str

    def __str__(self) -> str:
        return f"robot {self.robot} failed at t={self.time:.3f} {self.where}: {self.reason}"


@dataclass(frozen=True)
class ExecutionResult:
    """What the controller saw: finish times, failures, waiting, re-plans, supervision."""

    finished: dict[str, float]
    failures: tuple[RobotFailure, ...]
    blocked: tuple[str, ...]
    waiting: dict[str, float]
    replans: int
    max_supervised: int
    attention: tuple[Attention, ...]
    end_time: float
    aborted: str | None = None
    held: dict[str, float] = field(default_factory=dict)  # time each robot's requests waited for an operator
    log: tuple[AttentionRecord, ...] = ()  # request, offer, confirmation, entry, exit per operator and stay

    @property
    def completed(self) -> bool:
        return not self.failures and not self.blocked and self.aborted is None


@dataclass(frozen=True)
class Replan:
    """One re-planning attempt: when, why, the remaining problem, and whether it was adopted.

    ``positions``: each planned robot's arc length when the problem was built; ``note``:
    why a solved re-plan was not adopted (None if it was).
    """

    time: float
    reason: str
    problem: Problem
    positions: dict[str, float]
    adopted: bool
    note: str | None = None


@dataclass
class _Track:
    robot: Robot
    index: int
    route: Route
    waypoint: int = 0
    heading: int = 0
    connected: bool = True
    pending: dict[str, Any] | None = None
    query_seq: int | None = None
    acked: bool = False
    polls: int = 0  # busy answers past the expected end since the command: the query interval doubles
    deadline: float = math.inf
    expected_end: float = 0.0
    progress_at: float = 0.0
    lost_since: float | None = None
    hold_until: float | None = None
    waiting_since: float | None = None
    waiting_total: float = 0.0
    told_wait: bool = False
    last_seq: int | None = None  # the robot's last report: older ones are stale (replays, reordering)
    cell_waypoints: tuple[int, ...] = ()  # the waypoint of each cell of the path
    blocked_by: str | None = None  # the robot that must pass first (the plan's order of cells)
    finished_at: float | None = None
    failure: RobotFailure | None = None
    # The plan this robot follows now: policy shifted to start at (time, arc length).
    plan_time: float = 0.0
    plan_position: float = 0.0
    policy: Policy = field(default_factory=lambda: Policy(((0.0, 0.0),)))
    checks: dict[int, Check] = field(default_factory=dict)  # waypoint -> check still to do there
    check_until: float | None = None  # standing for a check (the operator still on it)
    # This track's entries in the controller's deadline heaps: (due, stamp) of the current
    # one (due None: none); entries with another stamp are stale.
    timer_entry: tuple[float | None, int] = (None, -1)
    stuck_entry: tuple[float | None, int] = (None, -1)
    flags: tuple[bool, bool, bool, bool] = (False, False, False, False)  # its part in the controller's counts (_flags)

    @property
    def active(self) -> bool:
        return self.finished_at is None and self.failure is None

    departures: dict[float, float] = field(default_factory=dict)  # planned_departure, per waypoint position

    def planned_departure(self, position: float) -> float:
        """The latest planned time at ``position``: when the plan has the robot move on.

        Cached per position (the route's waypoints): the drift checks ask on every event."""
        cached = self.departures.get(position)
        if cached is None:
            cached = self.departures[position] = self.plan_time + self.policy.departure(position - self.plan_position)
        return cached

    standing: dict[tuple[float, float], float] = field(default_factory=dict)  # planned_standing, per step

    def planned_standing(self, a: float, b: float) -> float:
        """How long the plan has the robot stand still strictly between positions ``a`` and
        ``b`` (a step of its route): a profiled plan's run-up stop before a stay, or a stop
        where a precedence points, need not lie on a waypoint. Cached per step."""
        cached = self.standing.get((a, b))
        if cached is None:
            lo, hi = a - self.plan_position + 1e-9, b - self.plan_position - 1e-9
            points = self.policy.breakpoints
            cached = self.standing[a, b] = sum(
                tb - ta for (ta, xa), (tb, xb) in zip(points, points[1:]) if tb > ta and xb - xa <= 1e-12 and lo < xa < hi
            )
        return cached

    def follow(self, time: float, position: float, policy: Policy) -> None:
        """From ``time`` on, at ``position``, the robot follows ``policy`` (a re-plan)."""
        self.plan_time, self.plan_position, self.policy = time, position, policy
        self.departures.clear()
        self.standing.clear()


class Controller:
    """Executes ``plan`` (see the module docstring). Robots are addressed by name."""

    def __init__(
        self,
        plan: Plan,
        options: ControllerOptions = ControllerOptions(),
        *,
        on_event: Callable[[float, str], None] | None = None,
        check_time: Callable[[str, Check], float] | None = None,
        on_offer: Callable[[float, str, int, int], None] | None = None,
    ) -> None:
        self.plan, self.options, self.on_event = plan, options, on_event
        # Told (time, robot, segment, operator) of every offer that awaits a confirmation.
        self.on_offer = on_offer
        self.offers_told = 0
        self.last_event = ""
        # How long an operator's check really takes (the simulation draws it); else as reserved.
        self.check_time = check_time or (lambda name, check: check.supervision.reserve)
        self.tracks: dict[str, _Track] = {}
        for k, (robot, policy) in enumerate(zip(plan.robots, plan.policies, strict=True)):
            route = route_for(robot)
            cells = tuple(w for w, c in enumerate(route.cells) if c is not None) if robot.path else ()
            checks = {min(range(len(route.positions)), key=lambda w: abs(route.positions[w] - c.position)): c for c in robot.checks}
            self.tracks[robot.name] = _Track(
                robot, k, route, heading=route.headings[0], policy=policy, cell_waypoints=cells, checks=checks
            )
        # Robots that share a map keep the plan's order of cell uses and of stays per
        # operator: then no delay can make two meet, or deadlock them (see mapf.tpg).
        self.order = move_order(plan) if plan.robot_radius is not None else {}
        self.names = [r.name for r in plan.robots]
        self.followers: dict[str, set[str]] = {}  # robot -> the robots waiting for it to pass
        # Deadlines in heaps of (due, stamp, robot), re-armed only for the robots an event
        # touched (_dirty, in the order touched) and only when their due time changed: the
        # controller's work per event is O(log m) in the fleet's size m, not a scan of every
        # robot. An entry whose stamp is not its robot's current one is stale and skipped.
        self._stamps = itertools.count()
        self._timers: list[tuple[float, int, str]] = []  # resend, query, reconnect, hold and check ends
        self._stuck: list[tuple[float, int, str]] = []  # when a robot moving or waiting runs late (before the floor)
        self._dirty: dict[str, None] = dict.fromkeys(self.tracks)
        self._counts = [0, 0, 0, 0]  # robots: live, settled, blocked by a robot, waiting for an operator (see _flags)
        self.move_of_waypoint = {t.robot.name: {w: m for m, w in enumerate(t.cell_waypoints)} for t in self.tracks.values()}
        self.arbiter = AttentionArbiter(
            plan.operators, plan.switch_time, team=plan.team, confirm_timeout=options.confirm_timeout, shift_grace=options.shift_grace,
        )
        self.arbiter.held_back = self._held_back
        team = self.arbiter.team
        # Per robot and segment: who may watch it (None: anyone) and how many at once.
        self.needs = {
            r.name: [
                (tuple(o for o, op in enumerate(team) if op.can_watch(r.skills_for(k))) if plan.team else None, r.need(k).operators)
                for k in range(len(r.critical))
            ]
            for r in plan.robots
        }
        self.confirm_delays: list[float] = []  # observed: offer to confirmation
        self._adopt_operators(plan, {t.robot.name: t for t in self.tracks.values()}, 0.0)
        self.seq = 0
        self.replans = 0
        self.last_replan = self.last_drift_check = -math.inf
        self._floor = -math.inf  # no drift re-plan before this: _stuck_floor(), kept when those two change
        self.history: list[Replan] = []  # every re-plan attempt that got as far as a problem
        self.now = 0.0
        watchdog = options.watchdog if options.watchdog is not None else 20 * plan.makespan + 100.0
        self.watchdog = watchdog
        self.blocked: tuple[str, ...] = ()
        self.aborted: str | None = None
        self.end_time: float | None = None

    # -- public interface -----------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.end_time is not None

    def start(self, now: float) -> Outgoing:
        self.now = now
        out: Outgoing = []
        for track in self.tracks.values():
            track.progress_at = now
            if track.route.last == 0:  # a robot of length 0 is at its goal from the start
                self._arrive(track, now)
                continue
            self._pump(track, now, out)
        self._settle(now, out)
        return out

    def on_connect(self, name: str, now: float) -> Outgoing:
        """A (re)connected robot: forget what was in flight; its first state message follows."""
        track = self.tracks[name]
        self._dirty[name] = None
        track.connected, track.lost_since = True, None
        track.pending, track.query_seq, track.told_wait = None, None, False
        track.last_seq = None  # an authenticated (re)connection: the robot's numbering restarts
        track.progress_at = now
        return []

    def on_disconnect(self, name: str, now: float) -> Outgoing:
        track = self.tracks[name]
        if track.connected and not self.done:
            self._dirty[name] = None
            track.connected, track.lost_since = False, now
            self._event(now, lambda: f"{name} disconnected {track.route.where(track.waypoint)}")
        return []

    def on_message(self, name: str, message: Any, now: float) -> Outgoing:
        """Handle one message from robot ``name``; raises :class:`MessageError` if unusable."""
        self.now = now
        state = validate_state(message, self.tracks[name].route)
        if state["robot"] != name:
            raise MessageError(f"state of robot {state['robot']!r} sent by {name!r}")
        out: Outgoing = []
        if self.done:
            return out
        track = self.tracks[name]
        if track.last_seq is not None and state["seq"] <= track.last_seq:
            logger.warning("dropped a stale state of %s: seq %d is not above %d (replayed or reordered)", name, state["seq"], track.last_seq)
            return out
        track.last_seq = state["seq"]
        if track.active:
            self._on_state(track, state, now, out)
        self._settle(now, out)
        return out

    def on_timer(self, now: float) -> Outgoing:
        self.now = now
        out: Outgoing = []
        if self.done:
            return out
        if now >= self.watchdog - TOLERANCE:
            return self.abort(now, f"watchdog stopped the run at t={self.watchdog:.3f}", f"watchdog: mission not finished by t={self.watchdog:.3f}")
        self._flush()
        due = []
        while self._timers and self._timers[0][0] <= now + TOLERANCE:
            _, stamp, name = heapq.heappop(self._timers)
            track = self.tracks[name]
            if stamp == track.timer_entry[1]:
                track.timer_entry = (None, -1)  # spent: re-armed at the next flush
                due.append(track)
        for track in sorted(due, key=lambda t: t.index):  # in the fleet's order, as a scan would
            self._dirty[track.robot.name] = None
            if not track.active:
                continue
            if not track.connected:
                if track.lost_since is not None and now - track.lost_since >= self.options.reconnect_timeout - TOLERANCE:
                    self._fail(track, now, f"disconnected for {now - track.lost_since:.3f} s", out)
                continue
            if track.pending is not None and now >= track.deadline - TOLERANCE:
                if now - track.progress_at >= self.options.stall_timeout - TOLERANCE:
                    self._fail(track, now, f"no progress for {now - track.progress_at:.3f} s", out)
                    continue
                if not track.acked:
                    self._send(track, dict(track.pending), now, out, resend=True)
                else:
                    self.seq += 1
                    track.query_seq = self.seq
                    out.append((track.robot.name, {"type": "query", "seq": self.seq}))
                    track.deadline = now + self.options.ack_timeout
            if track.hold_until is not None and now >= track.hold_until - TOLERANCE:
                track.hold_until = None
                self._pump(track, now, out)
            if track.check_until is not None and now >= track.check_until - TOLERANCE:
                track.check_until = None
                grant = self.arbiter.grants.get(track.robot.name)
                if grant is not None and track.waypoint >= track.route.segments[grant.segment][1]:
                    self.arbiter.release(track.robot.name, now)
                    self._event(now, lambda: f"{track.robot.name} checked, releases operator {grant.operator}")
                self._pump(track, now, out)
        for grant in self.arbiter.expire_offers(now):
            self._dirty[grant.robot] = None  # it may wait for an operator again
            self._event(now, lambda grant=grant: f"an offer to watch {grant.robot} lapsed without confirmation; now offered to {self._names(grant.operators) or 'nobody yet'}")
        self._check_stuck(now)
        self._settle(now, out)
        return out

    def abort(self, now: float, reason: str, failure: str) -> Outgoing:
        """Stop the run now (the watchdog, a driver's time limit): every robot not at its goal
        fails with ``failure``, where it is, and keeps any operator it holds; no re-plan."""
        self.now = now
        out: Outgoing = []
        if self.done:
            return out
        self.aborted = reason
        for track in self.tracks.values():
            if track.active:
                self._fail(track, now, failure, out)
        self._finish(now)
        return out

    def fail(self, name: str, now: float, reason: str) -> Outgoing:
        """Declare robot ``name`` failed now (a transport's safety check stopped it): it
        keeps any operator it holds, the rest of the mission goes on (re-planned)."""
        self.now = now
        out: Outgoing = []
        track = self.tracks[name]
        if self.done or not track.active:
            return out
        self._fail(track, now, reason, out)
        self._settle(now, out)
        return out

    def _names(self, operators) -> str:
        return ", ".join(self.arbiter.team[o].name for o in operators)

    def next_deadline(self) -> float | None:
        """When ``on_timer`` is next due (None: the run is over)."""
        if self.done:
            return None
        self._flush()
        due = self.watchdog
        timer = self._top(self._timers, "timer_entry")
        if timer is not None and timer < due:
            due = timer
        stuck = self._top(self._stuck, "stuck_entry")
        if stuck is not None and max(stuck, self._floor) < due:
            due = max(stuck, self._floor)
        if self.arbiter.waiting:
            free = self.arbiter.next_free_time(self.now)
            if free is not None and free < due:
                due = free
        if self.options.confirm_timeout is not None:
            lapse = self.arbiter.next_offer_deadline()
            if lapse is not None and lapse < due:
                due = lapse
        return float(due)  # a re-plan's times are numpy's: drivers put them in messages (JSON)

    def result(self) -> ExecutionResult:
        end = self.end_time if self.end_time is not None else self.now
        return ExecutionResult(
            finished={n: t.finished_at for n, t in self.tracks.items() if t.finished_at is not None},
            failures=tuple(t.failure for t in self.tracks.values() if t.failure is not None),
            blocked=self.blocked,
            waiting={n: t.waiting_total for n, t in self.tracks.items()},
            replans=self.replans,
            max_supervised=self.arbiter.max_supervised,
            attention=tuple(self.arbiter.attention),
            end_time=end,
            aborted=self.aborted,
            held=dict(self.arbiter.held),
            log=tuple(self.arbiter.log),
        )

    def confirm(self, operator: int | str, robot: str, segment: int, now: float) -> tuple[str | None, Outgoing]:
        """Operator ``operator`` (index or name) confirms it watches ``robot`` in critical
        segment ``segment`` (0-based). Returns why it was refused (None: accepted) and the
        messages to send: the robot enters once all its operators have confirmed."""
        self.now = now
        out: Outgoing = []
        team = self.arbiter.team
        index = operator if isinstance(operator, int) else next((k for k, o in enumerate(team) if o.name == operator), None)
        if index is None or not 0 <= index < len(team) or robot not in self.tracks:
            return f"no operator {operator!r} or robot {robot!r} in this mission", out
        if self.done:
            return "the mission is over", out
        grant = self.arbiter.grants.get(robot)
        before = None if grant is None else grant.offered_at.get(index)
        reason = self.arbiter.confirm(index, robot, segment, now)
        if reason is None and before is not None and grant is not None:
            self._dirty[robot] = None
            self.confirm_delays.append(now - before)
            self._event(now, lambda: f"operator {team[index].name} confirms watching {robot} for critical segment {segment + 1}")
            if grant.confirmed:
                self._pump(self.tracks[robot], now, out)
        self._settle(now, out)
        return reason, out

    def snapshot(self, now: float) -> dict[str, Any]:
        """The mission as the operator console shows it (execution/console.py's schema): per
        robot where it is and what it does, per operator what it watches, what awaits its
        confirmation and what the plan has for it next, and the alarms."""
        team = self.arbiter.team
        robots, alarms = [], []
        stall_after = max(2.0, 0.2 * self.options.stall_timeout)
        for name, track in self.tracks.items():
            x = track.route.positions[track.waypoint]
            grant = self.arbiter.grants.get(name)
            inside = next((k for k, (s, f) in enumerate(track.robot.critical) if s - 1e-9 <= x < f - 1e-9 and (s < x or grant is not None and grant.segment == k and grant.confirmed)), None)
            if track.failure is not None:
                state = "failed"
                alarms.append({"robot": name, "kind": "failed", "text": str(track.failure)})
            elif track.finished_at is not None:
                state = "done"
            elif grant is not None and not grant.confirmed:
                state = "confirming"
            elif grant is not None:
                state = "supervised"
            elif track.pending is not None and track.pending["type"] == "step" and now > track.expected_end + stall_after:
                state = "stalled"
                alarms.append({"robot": name, "kind": "stalled", "text": f"{name} has not reached its next waypoint for {now - track.expected_end:.0f} s {track.route.where(track.waypoint)}"})
            elif track.waiting_since is not None or track.hold_until is not None:
                state = "waiting"
            else:
                state = "moving"
            if track.active and not track.connected:
                alarms.append({"robot": name, "kind": "stalled", "text": f"{name} is disconnected"})
            robots.append({
                "name": name, "length": track.robot.length, "position": x, "state": state, "type": track.robot.type,
                "segments": [[s, f] for s, f in track.robot.critical], "in_segment": inside,
            })
        operators = []
        for o, person in enumerate(team):
            watching = pending = upcoming = None
            for grant in self.arbiter.grants.values():
                if o not in grant.operators:
                    continue
                track = self.tracks[grant.robot]
                if o in grant.confirmed_at:
                    s, f = track.robot.critical[grant.segment]
                    left = max(0.0, track.planned_departure(f) - now) if track.waypoint < track.route.segments[grant.segment][1] else 0.0
                    watching = {"robot": grant.robot, "segment": grant.segment, "left": left}
                else:
                    deadline = grant.offered_at[o] + (self.options.confirm_timeout or 0.0)
                    pending = {"robot": grant.robot, "segment": grant.segment, "deadline_in": max(0.0, deadline - now)}
            for start, robot, k in self.arbiter.due[o] if self.arbiter.due else ():
                if (robot, k) not in self.arbiter.served and self.tracks[robot].active:
                    upcoming = {"robot": robot, "segment": k, "in": max(0.0, start - now)}
                    break
            operators.append({
                "name": person.name, "skills": sorted(person.skills), "on_shift": self.arbiter.on_shift(o, now),
                "watching": watching, "pending": pending, "next": upcoming,
            })
        return {"t": now, "event": self.last_event, "done": self.done, "robots": robots, "operators": operators, "alarms": alarms}

    def describe(self, name: str) -> str:
        track = self.tracks[name]
        return track.route.where(track.waypoint)

    # -- internals ------------------------------------------------------------------------
    def _event(self, now: float, text: Callable[[], str]) -> None:
        if self.on_event is not None:  # formatting costs: 1,000 simulated runs need none of it
            self.last_event = text()
            self.on_event(now, self.last_event)

    def _on_state(self, track: _Track, state: dict[str, Any], now: float, out: Outgoing) -> None:
        self._dirty[track.robot.name] = None
        k = state["waypoint"]
        if k < track.waypoint:
            # Robots only move forward along their routes: an earlier waypoint is an old report.
            logger.warning("ignored a state of %s at waypoint %d: it was already at %d", track.robot.name, k, track.waypoint)
            return
        if k != track.waypoint:
            track.waypoint = k
            track.progress_at = now
            self._check_drift(track, now)
            waiting = self.followers.get(track.robot.name)
            for name in sorted(waiting, key=lambda n: self.tracks[n].index) if waiting else ():
                if self.tracks[name].active:
                    self._pump(self.tracks[name], now, out)
        track.heading = state["heading"]
        pending = track.pending
        is_reply = pending is not None and state["ack"] is not None and state["ack"] in (pending["seq"], track.query_seq)
        if pending is not None and is_reply:
            track.acked = True
        if state["sensor"] == "unknown":
            self._fail(track, now, "lost the line (line sensors read unknown)", out)
            return
        check = track.checks.get(k)
        if check is not None and not state["busy"] and track.check_until is None:
            del track.checks[k]  # the operator checks the robot, which stands still meanwhile
            track.check_until = now + max(0.0, self.check_time(track.robot.name, check))
            self.seq += 1
            out.append((track.robot.name, {"type": "wait", "seq": self.seq}))
            self._event(now, lambda: f"{track.robot.name} stands for its check {track.route.where(k)} until t={track.check_until:.3f}")
        grant = self.arbiter.grants.get(track.robot.name)
        if grant is not None and k >= track.route.segments[grant.segment][1] and track.check_until is None:
            self.arbiter.release(track.robot.name, now)
            self._event(now, lambda: f"{track.robot.name} leaves critical segment {grant.segment + 1}, releases operator {grant.operator}")
        if pending is not None:
            if pending["type"] == "step":
                complete = k >= pending["target"] and not state["busy"]
            else:
                complete = state["heading"] == pending["heading"] and not state["busy"]
            if complete:
                track.pending = None
            elif state["busy"]:
                if is_reply:
                    wait = self.options.ack_timeout
                    if now > track.expected_end:  # late (slow or stalled), but alive: poll less often
                        track.polls += 1
                        wait = min(wait * 2 ** track.polls, max(wait, self.options.query_interval))
                    track.deadline = max(now + wait, track.expected_end + self.options.ack_timeout)
                return
            elif is_reply:
                track.pending = None  # the robot did not do it (it was elsewhere): dispatch anew
            else:
                return  # an older report, sent before our command arrived
        if k >= track.route.last and not state["busy"]:
            self._arrive(track, now)
            return
        self._pump(track, now, out)

    def _arrive(self, track: _Track, now: float) -> None:
        self._dirty[track.robot.name] = None
        track.finished_at = now
        track.hold_until = None
        self.arbiter.release(track.robot.name, now)
        self.arbiter.withdraw(track.robot.name)
        self._event(now, lambda: f"{track.robot.name} at its goal {track.route.where(track.waypoint)}")

    def _fail(self, track: _Track, now: float, reason: str, out: Outgoing) -> None:
        self._dirty[track.robot.name] = None
        track.failure = RobotFailure(track.robot.name, now, track.waypoint, track.route.where(track.waypoint), reason)
        track.pending, track.hold_until = None, None
        if track.waiting_since is not None:  # a failed robot waits no more
            track.waiting_total += now - track.waiting_since
            track.waiting_since = None
        self.arbiter.withdraw(track.robot.name)
        # A failed robot inside a critical segment keeps its operator: nobody leaves a
        # robot unsupervised in a dangerous region.
        self._event(now, lambda: str(track.failure))
        if self.options.replan_threshold is not None and self.aborted is None:
            self._replan(now, f"{track.robot.name} failed")

    def _send(self, track: _Track, command: dict[str, Any], now: float, out: Outgoing, *, resend: bool = False) -> None:
        self.seq += 1
        command["seq"] = self.seq
        track.pending, track.acked, track.query_seq = command, False, None
        if not resend:
            track.polls = 0
        track.deadline = now + self.options.ack_timeout
        if not resend:
            distance = command.get("distance", 0.0)
            track.expected_end = now + command.get("time", distance / track.robot.speed)
            track.progress_at = now
        out.append((track.robot.name, command))

    def _pump(self, track: _Track, now: float, out: Outgoing) -> None:
        """Give an idle robot its next command, or make it wait for an operator."""
        self._dirty[track.robot.name] = None
        if not track.active or track.pending is not None or not track.connected or track.check_until is not None:
            return
        route, k, name = track.route, track.waypoint, track.robot.name
        if k >= route.last:
            return
        if route.cells[k] is not None and track.heading != route.headings[k] and not self.options.run_ahead:
            self._send(track, {"type": "turn", "heading": route.headings[k]}, now, out)
            return
        first = self._must_pass_first(track, k) if self.order else None
        if first is not None:
            if track.blocked_by is None:
                self._event(now, lambda: f"{name} waits {route.where(k)} for {first} to pass")
            self._behind(track, first)
            self._tell_wait(track, now, out)
            return
        segment = route.segment_of_step(k)
        grant = self.arbiter.grants.get(name)
        if self.order and segment is not None and (grant is None or grant.segment != segment):
            # Inside, it would wait (the plan's order of cells) for a robot that has yet to
            # get an operator: holding one meanwhile could starve that robot of it.
            inside = self._waits_inside(track, segment)
            if inside is not None:
                if track.blocked_by != inside:
                    self._event(now, lambda: f"{name} waits {route.where(k)}: inside critical segment {segment + 1} it would wait for {inside}, which has no operator yet")
                self.arbiter.withdraw(name)
                self._behind(track, inside)
                self._tell_wait(track, now, out)
                return
        self._behind(track, None)
        if self.options.hold_to_plan and track.policy.velocities is not None:
            # A profiled plan stops where it stands (a run-up point before a stay): hold there
            # until it moves on, so that the robot then speeds up as planned. A stop between
            # two waypoints is held at the first of them, as long as the plan stands there:
            # the step then takes only its moving time (a step that crept for the length of
            # the stop would look stalled, and would be declared failed past stall_timeout).
            x = route.positions[k]
            leave = track.planned_departure(x)
            standing = track.planned_standing(x, route.positions[k + 1])
            if standing > 0.0:
                leave += standing
            if now < leave - 1e-7 and (standing > 0.0 or track.policy.speed(leave - track.plan_time - 1e-6) <= 1e-9):
                self._tell_wait(track, now, out)
                track.hold_until = leave
                return
        if segment is not None and (grant is None or grant.segment != segment):
            entry = track.planned_departure(route.positions[k])
            self._tell_wait(track, now, out)
            if self.options.hold_to_plan and now < entry - 1e-7:
                track.hold_until = entry
                return
            able, count = self.needs[name][segment]
            s, f = track.robot.critical[segment]
            # The operator is bound from the offer: the shift must hold the confirmation too.
            # A profiled plan's crossing takes longer than at full speed (it may start from rest).
            crossing = max((f - s) / track.robot.speed, track.plan_time + track.policy.arrival(f - track.plan_position) - entry)
            duration = crossing + track.robot.check_time((s, f)) + self.expected_confirm_delay()
            self.arbiter.request(name, segment, priority=(entry, track.index), now=now, able=able, count=count, duration=duration)
            for new in self.arbiter.grant_ready(now):
                self._granted(new, now, out)
            return
        if segment is not None and not grant.confirmed:
            self._tell_wait(track, now, out)  # outside, until every operator says it is watching
            return
        if segment is not None and route.positions[k] <= track.robot.critical[segment][0] + 1e-9:
            self.arbiter.entered(name, now)
        if track.waiting_since is not None:
            track.waiting_total += now - track.waiting_since
            track.waiting_since = None
        # It stood still at k if it waited there at all since reporting it (or it just started).
        stopped, track.told_wait = k == 0 or now > track.progress_at + 1e-9, False
        target = self._run_end(track, k) if self.options.run_ahead else k + 1
        cell = route.cells[target]
        command = {"type": "step", "target": target, "distance": route.positions[target] - route.positions[k], "cell": None if cell is None else list(cell)}
        if track.policy.velocities is not None and track.robot.acceleration is not None:
            command["time"] = self._profile_time(track, route.positions[k], route.positions[target], stopped)
        self._send(track, command, now, out)

    def _run_end(self, track: _Track, k: int) -> int:
        """The last waypoint of a run from ``k`` that needs no decision on the way (run_ahead).

        It stops before a segment the robot holds no confirmed grant for, at a precedence not
        yet met (met ones stay met: the robot ahead only moves on), at a check and at the goal.
        A profiled plan runs step by step: it holds at its own stop points."""
        route, j = track.route, k + 1
        if track.policy.velocities is not None:
            return j
        grant = self.arbiter.grants.get(track.robot.name)
        while j < route.last and j not in track.checks:
            segment = route.segment_of_step(j)
            if segment is not None and (grant is None or grant.segment != segment or not grant.confirmed or j == route.segments[segment][0]):
                break
            if self.order and self._must_pass_first(track, j) is not None:
                break
            j += 1
        return j

    def _profile_time(self, track: _Track, a: float, b: float, stopped: bool) -> float:
        """The step's time on the plan's speed profile, less any stop the plan makes inside it
        (held at ``a``: see _pump); a robot standing where the plan has it moving at speed u
        first loses the time to brake from u and start again, u/2A + u/2D (not when the plan
        itself stops inside the step: it brakes and speeds up there anyway)."""
        policy, shift = track.policy, track.plan_position
        leave = policy.departure(a - shift)
        standing = track.planned_standing(a, b)
        moving = max(0.0, policy.arrival(b - shift) - leave - standing)
        u = policy.speed(leave + 1e-9)
        if stopped and u > 1e-9 and standing <= 0.0:
            moving += u / (2 * track.robot.acceleration) + u / (2 * (track.robot.braking or track.robot.acceleration))
        return moving if moving > 0 else (b - a) / track.robot.speed

    def _tell_wait(self, track: _Track, now: float, out: Outgoing) -> None:
        """Start counting the robot's waiting time, and tell it to wait (once)."""
        if track.waiting_since is None:
            track.waiting_since = now
        if not track.told_wait:
            track.told_wait = True
            self.seq += 1
            out.append((track.robot.name, {"type": "wait", "seq": self.seq}))

    def _behind(self, track: _Track, ahead: str | None) -> None:
        """The robot ``track`` now waits for to pass (None: none); kept in ``followers``."""
        if track.blocked_by == ahead:
            return
        if (track.blocked_by is None) != (ahead is None):
            self.arbiter.changed()  # held back, or no more: its planned stays keep operators or not
        if track.blocked_by is not None:
            self.followers[track.blocked_by].discard(track.robot.name)
        if ahead is not None:
            self.followers.setdefault(ahead, set()).add(track.robot.name)
        track.blocked_by = ahead

    def _must_pass_first(self, track: _Track, k: int) -> str | None:
        """The robot whose move must end before ``track`` leaves waypoint ``k``, if any."""
        move = self.move_of_waypoint[track.robot.name].get(k)
        if move is None:
            return None  # mid-move: its cells were taken when the move began
        for other, other_move in self.order.get((track.index, move), ()):
            ahead = self.tracks[self.names[other]]
            if ahead.waypoint < ahead.cell_waypoints[other_move + 1]:
                return ahead.robot.name
        return None

    def _held_back(self, name: str) -> bool:
        """Whether robot ``name`` cannot come to its planned stays now (behind another robot,
        or failed): the arbiter keeps no operator for them (AttentionArbiter.held_back)."""
        track = self.tracks[name]
        return track.blocked_by is not None or track.failure is not None

    def _waits_inside(self, track: _Track, segment: int) -> str | None:
        """A robot that ``track``, once inside critical segment ``segment``, would wait for
        (the plan's move order), directly or through robots it waits for in turn, while that
        robot still has to be granted an operator before it gets there, or has failed; None
        when every robot it may wait for inside can get there without a new operator.

        A robot holding operators inside a segment while it waits for a robot that needs one
        is how skills, shifts and late robots deadlock a shared map: the plan had them
        watched by different operators, the arbiter (work-conserving) may have given the
        one they both can use to the first to come. Waiting outside holds nothing."""
        entry, exit_ = track.route.segments[segment]
        moves = self.move_of_waypoint[track.robot.name]
        stack = [(track.index, moves[w]) for w in track.cell_waypoints if entry <= w < exit_]
        seen: set[tuple[int, int]] = set()
        while stack:
            for other, other_move in self.order.get(stack.pop(), ()):
                if (other, other_move) in seen:
                    continue
                seen.add((other, other_move))
                ahead = self.tracks[self.names[other]]
                end = ahead.cell_waypoints[other_move + 1]
                if ahead.waypoint >= end:
                    continue  # it has passed
                if ahead.failure is not None or self._needs_grant(ahead, end):
                    return ahead.robot.name
                # It may in turn wait for others on its way there: from its current move on.
                current = bisect.bisect_right(ahead.cell_waypoints, ahead.waypoint) - 1
                stack.extend((other, m) for m in range(max(current, 0), other_move + 1))
        return None

    def _needs_grant(self, track: _Track, end: int) -> bool:
        """Whether robot ``track`` enters a critical segment it holds no grant for before it
        reaches waypoint ``end``."""
        grant = self.arbiter.grants.get(track.robot.name)
        for j, (entry, exit_) in enumerate(track.route.segments):
            if entry < end and exit_ > track.waypoint and (grant is None or grant.segment != j):
                return True
        return False

    def _granted(self, grant: Any, now: float, out: Outgoing) -> None:
        track = self.tracks[grant.robot]
        whom = self._names(grant.operators) if self.plan.team else ", ".join(map(str, grant.operators))
        self._event(now, lambda: f"{grant.robot} granted operator {whom} for critical segment {grant.segment + 1} {track.route.where(track.waypoint)}")
        self._pump(track, now, out)

    def _adopt_operators(self, plan: Plan, tracks: dict[str, _Track], now: float) -> None:
        """Tell the arbiter whom ``plan`` (starting at ``now``) has watch which stay."""
        planned, starts = {}, {}
        entries: dict[str, list[Attention]] = {}
        for a in plan.attention:
            entries.setdefault(a.robot, []).append(a)
        for robot, policy in zip(plan.robots, plan.policies, strict=True):
            track = tracks[robot.name]
            shift = track.plan_position
            original = [k for k, (s, f) in enumerate(track.robot.critical) if f > shift + 1e-6]
            for k, (s, f) in zip(original, robot.critical):
                enter, leave = policy.departure(s), policy.arrival(f)
                ops = tuple(sorted({a.operator for a in entries.get(robot.name, ()) if a.start <= enter + 1e-6 and a.end >= leave - 1e-6}))
                planned[robot.name, k] = ops
                starts[robot.name, k] = now + enter
        self.arbiter.set_plan(planned, starts, prefer=bool(self.plan.team))

    def _tell_offers(self, now: float) -> None:
        """Tell ``on_offer`` of every offer made since the last call that awaits confirmation."""
        log = self.arbiter.log
        while self.offers_told < len(log):
            record = log[self.offers_told]
            self.offers_told += 1
            if record.confirmed is None and self.on_offer is not None:
                self.on_offer(now, record.robot, record.segment, record.operator)

    def _settle(self, now: float, out: Outgoing) -> None:
        """Serve operators freed by releases; end the run when nothing can happen any more."""
        if self.arbiter.waiting or self.options.confirm_timeout is not None:
            for new in self.arbiter.grant_ready(now):
                self._granted(new, now, out)
        self._tell_offers(now)
        self._flush()
        live, settled, behind, waits = self._counts
        if not live:
            self._finish(now)
            return
        if self.order and behind and settled == live and self._nobody_can_move(now):
            return
        if waits < live:
            return
        # Deadlock: every live robot waits for an operator that a failed robot holds.
        held_by_failed = [g for g in self.arbiter.grants.values() if self.tracks[g.robot].failure is not None]
        if sum(len(g.operators) for g in held_by_failed) == self.plan.operators:
            active = [t for t in self.tracks.values() if t.active]
            holders = ", ".join(sorted(g.robot for g in held_by_failed))
            self.blocked = tuple(
                f"robot {t.robot.name} blocked {t.route.where(t.waypoint)}: waits for an operator, "
                f"all {self.plan.operators} held by failed robot(s) {holders}"
                for t in active
            )
            for line in self.blocked:
                self._event(now, lambda line=line: line)
            self._finish(now)

    def _nobody_can_move(self, now: float) -> bool:
        """End the run when every live robot waits for another robot to pass (or for an
        operator none can give): it happens only behind a failed robot. Called when the
        counts say every live robot is settled (idle, connected, waiting) and one is behind
        another robot."""
        if self.arbiter.next_free_time(now) is not None:
            return False
        lines = []
        for t in (t for t in self.tracks.values() if t.active):
            if t.blocked_by is not None:
                ahead = self.tracks[t.blocked_by]
                why = f"failed {ahead.route.where(ahead.waypoint)}" if ahead.failure is not None else "waiting itself"
                lines.append(f"robot {t.robot.name} blocked {t.route.where(t.waypoint)}: waits for robot {t.blocked_by} to pass ({why})")
            else:
                lines.append(f"robot {t.robot.name} blocked {t.route.where(t.waypoint)}: waits for an operator")
        self.blocked = tuple(lines)
        for line in self.blocked:
            self._event(now, lambda line=line: line)
        self._finish(now)
        return True

    def _finish(self, now: float) -> None:
        if self.end_time is None:
            self.end_time = now
            for track in self.tracks.values():
                if track.waiting_since is not None:
                    track.waiting_total += now - track.waiting_since
                    track.waiting_since = None
            self.arbiter.close(now)

    def _check_drift(self, track: _Track, now: float) -> None:
        """Robot ``track`` has just reached a new waypoint: re-plan if it is late there."""
        threshold = self.options.replan_threshold
        if threshold is None or track.waypoint >= track.route.last:
            return  # at its goal: its lateness changes nothing for the others
        late = now - track.planned_departure(track.route.positions[track.waypoint])
        if late > threshold and now - self.last_replan >= threshold:
            self._replan(now, f"{track.robot.name} {late:.3f} s late")

    def _stuck_position(self, track: _Track) -> float | None:
        """Where a robot that makes no report is late from: the target of its step, or the
        boundary where it waits for an operator; None when it is neither moving nor waiting."""
        if not track.active or not track.connected or track.hold_until is not None or track.check_until is not None:
            return None
        if track.pending is not None and track.pending["type"] == "step":
            return track.route.positions[track.pending["target"]]
        if track.robot.name in self.arbiter.waiting:
            return track.route.positions[track.waypoint]
        return None

    def _stuck_late(self, track: _Track) -> float | None:
        """When a robot that is moving or waiting (and makes no report) runs
        ``replan_threshold`` late; None when it is neither, or re-plans are off."""
        threshold = self.options.replan_threshold
        if threshold is None:
            return None
        position = self._stuck_position(track)
        return None if position is None else track.planned_departure(position) + threshold

    def _stuck_floor(self) -> float:
        """No drift re-plan before this: one drift check per threshold, one re-plan per threshold."""
        threshold = self.options.replan_threshold or 0.0
        return max(self.last_drift_check + max(threshold, self.options.ack_timeout), self.last_replan + threshold)

    def _check_stuck(self, now: float) -> None:
        """Drift without a report: a robot moving or waiting past its planned departure
        (the latest of them names the re-plan)."""
        due = self._top(self._stuck, "stuck_entry")
        if due is None or now < max(due, self._floor) - TOLERANCE:
            return
        track = self.tracks[self._stuck[0][2]]
        self.last_drift_check = now
        self._floor = self._stuck_floor()
        late = now - track.planned_departure(self._stuck_position(track) or 0.0)
        self._replan(now, f"{track.robot.name} {late:.3f} s late, {'moving' if track.pending else 'waiting'}")

    # -- the deadline heaps and counts ------------------------------------------------------
    def _timer_due(self, track: _Track) -> float:
        """The earliest of a live robot's own timeouts (resend or query, reconnection, end of
        a hold or a check); a disconnected robot has only its reconnection's."""
        if not track.connected:
            return math.inf if track.lost_since is None else track.lost_since + self.options.reconnect_timeout
        due = track.deadline if track.pending is not None else math.inf
        if track.hold_until is not None and track.hold_until < due:
            due = track.hold_until
        if track.check_until is not None and track.check_until < due:
            due = track.check_until
        return due

    def _flags(self, track: _Track) -> tuple[bool, bool, bool, bool]:
        """Whether the robot is live; settled (idle, connected, waiting for a robot or an
        operator); idle behind another robot; idle waiting for an operator."""
        if not track.active:
            return (False, False, False, False)
        idle = track.pending is None and track.hold_until is None
        waits = idle and track.robot.name in self.arbiter.waiting
        behind = idle and track.connected and track.blocked_by is not None
        return (True, behind or (waits and track.connected), behind, waits)

    def _flush(self) -> None:
        """Re-arm the deadlines and recount the robots that events have touched since."""
        if not self._dirty:
            return
        counts = self._counts
        for name in self._dirty:
            track = self.tracks[name]
            flags = self._flags(track)
            due = self._timer_due(track) if flags[0] else math.inf
            if due != track.timer_entry[0]:
                track.timer_entry = (None, -1) if due == math.inf else (due, next(self._stamps))
                if due < math.inf:
                    heapq.heappush(self._timers, (due, track.timer_entry[1], name))
            late = self._stuck_late(track) if flags[0] else None
            if late != track.stuck_entry[0]:
                track.stuck_entry = (late, -1 if late is None else next(self._stamps))
                if late is not None:
                    heapq.heappush(self._stuck, (late, track.stuck_entry[1], name))
            if flags != track.flags:
                for k in range(4):
                    counts[k] += flags[k] - track.flags[k]
                track.flags = flags
        self._dirty.clear()

    def _top(self, heap: list[tuple[float, int, str]], entry: str) -> float | None:
        """The earliest current entry of ``heap`` (stale ones dropped: their stamp is not the
        track's ``entry``'s), or None."""
        while heap and heap[0][1] != getattr(self.tracks[heap[0][2]], entry)[1]:
            heapq.heappop(heap)
        return heap[0][0] if heap else None

    def remaining_problem(self, now: float) -> tuple[Problem, list[_Track]] | None:
        """The problem of the remaining mission, from where every live robot is now, and the
        live robots in its order; None when nothing is worth re-planning.

        Per live robot: the length still to go, its critical segments still ahead shifted by
        its position (a segment it is inside, holding an operator, starts at 0). Operators:
        the plan's less those that failed robots hold for good. Nothing to re-plan when at
        most one robot has critical work left (no contention), or when no operator is left.
        """
        active = [t for t in self.tracks.values() if t.active]
        delay = self.expected_confirm_delay()
        robots = []
        for track in active:
            x0 = track.route.positions[track.waypoint]
            ahead = [k for k, (s, f) in enumerate(track.robot.critical) if f > x0 + 1e-6]
            remaining = [(max(track.robot.critical[k][0] - x0, 0.0), track.robot.critical[k][1] - x0) for k in ahead]
            checks = [replace(c, position=c.position - x0) for w, c in sorted(track.checks.items()) if c.position > x0 + 1e-6]
            grant = self.arbiter.grants.get(track.robot.name)
            if delay > 0:
                # The observed confirmation delay, reserved like a check: the operator is held
                # and the robot stands that long at every stay still to be confirmed.
                for k, (s, f) in zip(ahead, remaining):
                    if not (grant is not None and grant.segment == k and grant.confirmed) and f < track.robot.length - x0 - 1e-6:
                        checks = _with_time_at(checks, f, delay)
            needs = tuple(track.robot.need(k) for k in ahead) if track.robot.needs else ()
            critical = tuple(remaining) if needs else merge_segments(remaining)
            robots.append(Robot(
                track.robot.name, max(track.robot.length - x0, 0.0), track.robot.speed, critical,
                checks=tuple(sorted(checks, key=lambda c: c.position)), type=track.robot.type, needs=needs,
            ))
        if sum(1 for r in robots if r.critical) <= 1:
            return None
        failed = {o for g in self.arbiter.grants.values() if self.tracks[g.robot].failure is not None for o in g.operators}
        operators = self.plan.operators - len(failed)
        if operators <= 0:
            return None  # every live robot will wait for good: _settle reports them blocked
        team = tuple(_shifted(o, now) for k, o in enumerate(self.plan.team) if k not in failed)
        if self.plan.team and any(not any(o.can_watch(r.skills_for(k)) for o in team) for r in robots for k in range(len(r.critical))):
            return None  # a skill only failed robots' operators have: those robots wait for good
        return Problem(operators, tuple(robots), self.plan.switch_time, team=team), active

    def expected_confirm_delay(self) -> float:
        """What re-plans reserve for a confirmation: the median of the observed delays (0
        without confirmation or before the first)."""
        if not self.confirm_delays:
            return 0.0
        ordered = sorted(self.confirm_delays)
        return ordered[len(ordered) // 2]

    def warm_up(self) -> None:
        """Load (and compile) the re-planner now, before the mission: a cold solver takes a
        second or more, and a live mission's loop would stand still meanwhile (robots then
        look stalled). Plans the whole mission once and keeps nothing."""
        if self.options.replan_threshold is None:
            return
        from ..planning.planner import solve

        built = self.remaining_problem(self.now)
        if built is not None:
            try:
                solve(built[0], self.options.replan_solver, time_limit=self.options.replan_time_limit, seed=self.options.seed)
            except AttnplanError:
                pass  # the mission's re-plans will say so

    def _replan(self, now: float, reason: str) -> None:
        """Receding horizon: plan the remaining mission from where every robot is now.

        A robot inside a critical segment holds an operator and cannot pause there: a
        re-plan that has such a robot wait before its (cut) segment's end is discarded, and
        the current plan kept (the next drift check tries again).
        """
        from ..planning.planner import solve  # here, not at import: robots' processes never plan

        built = self.remaining_problem(now)
        if built is None:
            return
        problem, active = built
        positions = {t.robot.name: t.route.positions[t.waypoint] for t in active}
        options: dict[str, Any] = {"time_limit": self.options.replan_time_limit, "seed": self.options.seed}
        if self.options.replan_solver == "greedy":
            options["passes"] = 8
        robust = _robust_noise(self.plan)
        if robust is not None:  # a robust plan stays robust: the rest of the mission too
            options["robust"] = robust
        self.last_replan = now
        self._floor = self._stuck_floor()
        try:
            new = solve(problem, self.options.replan_solver, **options)
        except AttnplanError as exc:
            logger.warning("re-plan at t=%.3f failed (%s); keeping the current plan", now, exc)
            return
        for track, robot, policy in zip(active, problem.robots, new.policies, strict=True):
            grant = self.arbiter.grants.get(robot.name)
            if grant is not None and robot.critical and robot.critical[0][0] <= TOLERANCE:
                end = robot.critical[0][1]
                if policy.departure(end) > end / robot.speed + robot.check_time((0.0, end)) + 1e-6:
                    note = f"it would have {robot.name} pause inside critical segment {grant.segment + 1}"
                    self.history.append(Replan(now, reason, problem, positions, False, note))
                    self._event(now, lambda: f"re-plan discarded ({reason}): {note}; keeping the current plan")
                    return
        self.history.append(Replan(now, reason, problem, positions, True))
        self.replans += 1
        for track, policy in zip(active, new.policies, strict=True):
            self._dirty[track.robot.name] = None  # its planned departures, and so when it runs late, change
            track.follow(now, track.route.positions[track.waypoint], policy)
            waiting = self.arbiter.waiting.get(track.robot.name)
            if waiting is not None:
                self.arbiter.reprioritise(track.robot.name, (track.planned_departure(track.plan_position), track.index))
            if track.hold_until is not None:
                track.hold_until = min(track.hold_until, max(now, track.planned_departure(track.plan_position)))
        attention = new.attention
        if self.plan.team:
            # The re-plan's operators are the remaining team's: map them back to the plan's.
            index = {o.name: k for k, o in enumerate(self.plan.team)}
            attention = tuple(replace(a, operator=index[new.team[a.operator].name]) for a in new.attention)
        self._adopt_operators(replace(new, attention=attention), {t.robot.name: t for t in active}, now)
        self._event(now, lambda: f"re-planned the remaining mission ({reason}): {new.makespan:.3f} s to go, makespan about {now + new.makespan:.3f}")


def _with_time_at(checks: list[Check], position: float, extra: float) -> list[Check]:
    """``checks`` with ``extra`` seconds more standing at ``position``: added to a check
    already there (a checked zone's exit), else a check of its own. Two checks at one point
    would be planned as one, and the plan refused by the checker."""
    for k, check in enumerate(checks):
        if abs(check.position - position) <= 1e-6:
            total = check.supervision.reserve + extra
            checks[k] = replace(check, supervision=Distribution("uniform", total, total))
            return checks
    return [*checks, Check(position, Distribution("uniform", extra, extra))]


def _shifted(operator: Operator, now: float) -> Operator:
    """The operator's shifts from ``now`` on, in the remaining mission's clock."""
    if operator.available is None:
        return operator
    windows = tuple((max(0.0, a - now), b - now) for a, b in operator.available if b > now + 1e-9)
    return replace(operator, available=windows or ((0.0, 0.0),))


def _robust_noise(plan: Plan):
    """What a robust plan was made for (None for a nominal plan); re-plans of the rest of
    the mission keep its quantile level and sample fewer scenarios, to stay fast."""
    if plan.robust is None or plan.robust.level is None:
        return None
    return replace(plan.robust, scenarios=200, level=min(1.0, max(0.5, plan.robust.level)))


_REQUIRED = ("seq", "robot", "waypoint", "heading", "sensor", "busy")
_SENSORS = {"centred", "left_of_line", "right_of_line", "intersection", "unknown"}


def validate_state(message: Any, route: Route) -> dict[str, Any]:
    """The robot's ``state`` message, checked field by field; :class:`MessageError` if not."""
    if not isinstance(message, dict):
        raise MessageError(f"a message must be a JSON object, not {type(message).__name__}")
    kind = message.get("type")
    if kind != "state":
        raise MessageError(f"unknown message type {kind!r}")
    try:
        seq, robot, k, h, sensor, busy = (message[key] for key in _REQUIRED)
    except KeyError:
        missing = set(_REQUIRED) - set(message)
        raise MessageError(f"state message without {', '.join(sorted(missing))}") from None
    # type() is int, not isinstance: JSON's true and false are no numbers here.
    if not isinstance(robot, str):
        raise MessageError("state message: robot must be a name")
    if type(k) is not int or not 0 <= k < len(route.positions):
        raise MessageError(f"state message: waypoint {k!r} is not in 0..{route.last}")
    if type(h) is not int or not 0 <= h < 8:
        raise MessageError(f"state message: heading {h!r} is not in 0..7")
    if sensor not in _SENSORS:
        raise MessageError(f"state message: unknown sensor state {sensor!r}")
    if busy is not True and busy is not False:
        raise MessageError("state message: busy must be true or false")
    if type(seq) is not int:
        raise MessageError(f"state message: seq {seq!r} is not a whole number")
    ack = message.get("ack")
    if ack is not None and type(ack) is not int:
        raise MessageError("state message: ack must be a sequence number or null")
    return {
        "type": kind, "seq": seq, "robot": robot, "ack": ack, "waypoint": k, "cell": message.get("cell"), "heading": h,
        "position": message.get("position"), "sensor": sensor, "busy": busy, "activity": message.get("activity"),
    }
