"""What the operator console shows of a mission: the controller's snapshot (the schema is
in ``console.py``), published by ``live.ConsoleBridge``."""

from __future__ import annotations

from typing import Any


class ConsoleView:
    """The controller's snapshot for the console: a part of
    :class:`~attnplan.execution.controller.Controller`, on the controller's state."""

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
