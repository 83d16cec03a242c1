"""The controller: executes a plan by dispatching commands to robot agents (sans-IO).

The controller never moves a robot into a critical segment without an operator: before the
step that enters a segment it asks the :class:`~attnplan.execution.arbiter.AttentionArbiter`,
and it releases the operator only once a fresh report of the robot (a ``seq`` above every
earlier one of this connection) puts it at or beyond the waypoint where the segment ends: a
replayed or delayed report from inside or before the segment never frees an operator. A robot that reaches a segment boundary earlier than planned waits there until the
planned entry time (so the plan's order is kept when everybody is on time), and then until
an operator is granted. A robot parked in a dangerous start cell (``starts_inside``) is
inside its first segment from the start: it asks for its operators before anything else,
and waits for them (before it turns, lets another pass or departs) where it stands.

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
re-planned (receding horizon) with the library's solvers.

This module has the controller's options, its result and the dispatch: reports in,
commands out, operators requested, granted and released, the plan's order of moves kept.
Its other parts: ``timers.py`` (what it does when time passes: resends, queries, stalled
and lost robots, the watchdog; when it is next due), ``replanning.py`` (the receding-horizon
re-plan), ``snapshot.py`` (what the operator console shows), ``track.py`` (what it keeps
per robot) and ``protocol.py`` (the messages it sends and accepts).
"""

from __future__ import annotations

import bisect
import itertools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ..model import Attention, Check, Plan
from ..mapf.tpg import move_order
from .arbiter import AttentionArbiter, AttentionRecord
from .protocol import MessageError, Outgoing, validate_state
from .replanning import Replan, Replanning
from .snapshot import ConsoleView
from .timers import Timers
from .track import RobotFailure, Track
from ..waypoints import route_for

logger = logging.getLogger(__name__)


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


class Controller(Timers, Replanning, ConsoleView):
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
        self.tracks: dict[str, Track] = {}
        for k, (robot, policy) in enumerate(zip(plan.robots, plan.policies, strict=True)):
            route = route_for(robot)
            cells = tuple(w for w, c in enumerate(route.cells) if c is not None) if robot.path else ()
            checks = {min(range(len(route.positions)), key=lambda w: abs(route.positions[w] - c.position)): c for c in robot.checks}
            self.tracks[robot.name] = Track(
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
        # When the plan has each robot enter and leave each critical segment: the priority
        # of waiting inside (_waits_inside).
        # The first plan's, kept through re-plans: the move order is the first plan's too,
        # and only times it agrees with make the waits acyclic.
        self.planned_entries = {
            t.robot.name: tuple(
                (t.policy.departure(t.route.positions[entry]), t.policy.arrival(t.route.positions[exit_]))
                for entry, exit_ in t.route.segments
            )
            for t in self.tracks.values()
        }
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
        # Robots parked in danger ask first: they need their operators from the start, and a
        # robot that asks earlier for a later stay could otherwise take one of them.
        for track in sorted(self.tracks.values(), key=lambda t: not t.robot.starts_inside):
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

    def describe(self, name: str) -> str:
        track = self.tracks[name]
        return track.route.where(track.waypoint)

    # -- internals ------------------------------------------------------------------------
    def _event(self, now: float, text: Callable[[], str]) -> None:
        if self.on_event is not None:  # formatting costs: 1,000 simulated runs need none of it
            self.last_event = text()
            self.on_event(now, self.last_event)

    def _on_state(self, track: Track, state: dict[str, Any], now: float, out: Outgoing) -> None:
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

    def _arrive(self, track: Track, now: float) -> None:
        self._dirty[track.robot.name] = None
        track.finished_at = now
        track.hold_until = None
        self.arbiter.release(track.robot.name, now)
        self.arbiter.withdraw(track.robot.name)
        self._event(now, lambda: f"{track.robot.name} at its goal {track.route.where(track.waypoint)}")

    def _fail(self, track: Track, now: float, reason: str, out: Outgoing) -> None:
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

    def _send(self, track: Track, command: dict[str, Any], now: float, out: Outgoing, *, resend: bool = False) -> None:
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

    def _pump(self, track: Track, now: float, out: Outgoing) -> None:
        """Give an idle robot its next command, or make it wait for an operator."""
        self._dirty[track.robot.name] = None
        if not track.active or track.pending is not None or not track.connected or track.check_until is not None:
            return
        route, k, name = track.route, track.waypoint, track.robot.name
        if k >= route.last:
            return
        if track.robot.starts_inside and k < route.segments[0][1]:
            grant = self.arbiter.grants.get(name)
            if grant is None or grant.segment != 0 or not grant.confirmed:
                # In danger where it stands: watched before it does anything, and while it
                # waits (for the operators, or later for a robot to pass) before departing.
                self._tell_wait(track, now, out)
                if grant is None:
                    able, count = self.needs[name][0]
                    s, f = track.robot.critical[0]
                    stay = max(0.0, track.planned_departure(route.positions[k]) - now) + (f - s) / track.robot.speed
                    duration = stay + track.robot.check_time((s, f)) + self.expected_confirm_delay()
                    self.arbiter.request(name, 0, priority=(now, track.index), now=now, able=able, count=count, duration=duration)
                    for new in self.arbiter.grant_ready(now):
                        self._granted(new, now, out)
                return
            self.arbiter.entered(name, now)
        if route.cells[k] is not None and track.heading != route.headings[k] and not self.options.run_ahead:
            self._send(track, {"type": "turn", "heading": route.headings[k]}, now, out)
            return
        track.held_outside = None
        first = self._must_pass_first(track, k) if self.order else None
        if first is not None:
            if track.blocked_by is None:
                self._event(now, lambda: f"{name} waits {route.where(k)} for {first} to pass")
            self._behind(track, first)
            self._tell_wait(track, now, out)
            return
        segment = route.segment_of_step(k)
        grant = self.arbiter.grants.get(name)
        if self.order and segment is not None and (grant is None or grant.segment != segment) and track.sent_in != segment:
            # Inside, it would wait (the plan's order of cells) for a robot that has yet to
            # get an operator: holding one meanwhile could starve that robot of it.
            inside = self._waits_inside(track, segment)
            if inside is not None:
                track.held_outside = segment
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

    def _run_end(self, track: Track, k: int) -> int:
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

    def _profile_time(self, track: Track, a: float, b: float, stopped: bool) -> float:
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

    def _tell_wait(self, track: Track, now: float, out: Outgoing) -> None:
        """Start counting the robot's waiting time, and tell it to wait (once)."""
        if track.waiting_since is None:
            track.waiting_since = now
        if not track.told_wait:
            track.told_wait = True
            self.seq += 1
            out.append((track.robot.name, {"type": "wait", "seq": self.seq}))

    def _behind(self, track: Track, ahead: str | None) -> None:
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

    def _must_pass_first(self, track: Track, k: int) -> str | None:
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

    def _waits_inside(self, track: Track, segment: int) -> str | None:
        """A robot that ``track``, once inside critical segment ``segment``, would wait for
        (the plan's move order), directly or through robots it waits for in turn, while that
        robot still has to be granted an operator before it gets there, or has failed; None
        when every robot it may wait for inside can get there without a new operator.

        A robot holding operators inside a segment while it waits for a robot that needs one
        is how skills, shifts and late robots deadlock a shared map: the plan had them
        watched by different operators, the arbiter (work-conserving) may have given the
        one they both can use to the first to come. Waiting outside holds nothing.

        Only robots the first plan has enter (then leave) their segment first count
        (``planned_entries``), and of two planned in and out at once, one that would not in
        turn wait inside for ``track``. Two robots each waiting inside for the other's move in
        its own segment (the plan has both watched at once) would otherwise each wait outside
        for the other, for ever. Ordered by the plan that the move order comes from, every
        wait, for a robot to pass or to be granted, is for something planned earlier: no
        cycle, whatever the delays and re-plans (``_unblock`` is the backstop)."""
        mine = self.planned_entries[track.robot.name][segment]
        for ahead, end in self._inside_waits(track, segment):
            if ahead.failure is not None:
                return ahead.robot.name
            needed = self._needs_grant(ahead, end)
            if needed is None:
                continue
            theirs = self.planned_entries[ahead.robot.name][needed]
            if theirs[0] < mine[0] - 1e-6 or (theirs[0] <= mine[0] + 1e-6 and theirs[1] < mine[1] - 1e-6):
                return ahead.robot.name
            if abs(theirs[0] - mine[0]) <= 1e-6 and abs(theirs[1] - mine[1]) <= 1e-6:
                if all(other is not track for other, _ in self._inside_waits(ahead, needed)):
                    return ahead.robot.name
        return None

    def _inside_waits(self, track: Track, segment: int):
        """(robot, waypoint it must pass) for every move that ``track``, inside critical
        segment ``segment``, would wait for (the plan's move order), directly or through the
        moves those robots make on their way there, and that has not happened yet."""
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
                yield ahead, end
                # It may in turn wait for others on its way there: from its current move on.
                current = bisect.bisect_right(ahead.cell_waypoints, ahead.waypoint) - 1
                stack.extend((other, m) for m in range(max(current, 0), other_move + 1))

    def _needs_grant(self, track: Track, end: int) -> int | None:
        """The first critical segment robot ``track`` enters, holding no grant for it, before
        it reaches waypoint ``end``; None if there is none."""
        grant = self.arbiter.grants.get(track.robot.name)
        for j, (entry, exit_) in enumerate(track.route.segments):
            if entry < end and exit_ > track.waypoint and (grant is None or grant.segment != j):
                return j
        return None

    def _granted(self, grant: Any, now: float, out: Outgoing) -> None:
        track = self.tracks[grant.robot]
        whom = self._names(grant.operators) if self.plan.team else ", ".join(map(str, grant.operators))
        self._event(now, lambda: f"{grant.robot} granted operator {whom} for critical segment {grant.segment + 1} {track.route.where(track.waypoint)}")
        self._pump(track, now, out)

    def _adopt_operators(self, plan: Plan, tracks: dict[str, Track], now: float) -> None:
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
                # A robot parked inside its first segment is watched from the plan's start.
                enter, leave = 0.0 if robot.starts_inside and k == original[0] and s <= 1e-9 else policy.departure(s), policy.arrival(f)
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
        if self.order and behind and settled == live and (self._unblock(now, out) or self._nobody_can_move(now)):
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

    def _unblock(self, now: float, out: Outgoing) -> bool:
        """When nothing can happen any more and robots wait outside segments lest they wait
        inside (``_waits_inside``), send the first planned of them in: waiting inside for a
        robot that may yet get an operator beats waiting for ever. A backstop: the rule's
        order leaves no cycle when the plan's times are kept."""
        if self.arbiter.next_free_time(now) is not None:
            return False
        held = [t for t in self.tracks.values() if t.active and t.failure is None and t.held_outside is not None]
        if not held:
            return False
        track = min(held, key=lambda t: (self.planned_entries[t.robot.name][t.held_outside], t.index))
        track.sent_in = track.held_outside
        self._event(now, lambda: f"{track.robot.name} goes on into critical segment {track.sent_in + 1}: every robot waits")
        self._pump(track, now, out)
        return True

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
