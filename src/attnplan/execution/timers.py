"""What the controller does when time passes without a message, and when it is next due.

On the timer (:meth:`Timers.on_timer`) the controller sends a command again that got no
answer within ``ack_timeout``, queries a robot still busy past its expected end, declares
failed a robot without progress for ``stall_timeout`` or disconnected for
``reconnect_timeout``, ends holds and checks, lets unconfirmed offers lapse, looks for
robots running late without a report (``replanning.py``), and stops the whole run at the
watchdog time (``ControllerOptions.watchdog``). :meth:`Timers.next_deadline` says when the
timer is next due: the drivers keep the clock and call it then.
"""

from __future__ import annotations

import heapq
import math

from .protocol import Outgoing
from ..model import TOLERANCE
from .track import Track


class Timers:
    """The controller's timer and its deadline heaps: a part of
    :class:`~attnplan.execution.controller.Controller`, on the controller's state."""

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

    # -- the deadline heaps and counts ------------------------------------------------------
    def _timer_due(self, track: Track) -> float:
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

    def _flags(self, track: Track) -> tuple[bool, bool, bool, bool]:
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
