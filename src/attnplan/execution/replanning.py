"""The controller's receding-horizon re-plan: when a robot runs late on the plan by more
than ``replan_threshold`` (at a new waypoint, or moving or waiting without a report, seen on
the timer) or fails, the remaining mission is planned again from where every robot is, with
the library's solvers, and adopted unless it would have a robot pause inside a critical
segment. (Not ``planning/replan.py``, which re-plans routes before a mission.)
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import Any

from ..errors import AttnplanError
from ..model import TOLERANCE, Check, Distribution, Operator, Plan, Problem, Robot, merge_segments
from .track import Track

logger = logging.getLogger(__name__)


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


class Replanning:
    """Drift detection and re-planning: a part of
    :class:`~attnplan.execution.controller.Controller`, on the controller's state (its
    ``history`` of :class:`Replan` attempts, ``replans``, ``last_replan``)."""

    def _check_drift(self, track: Track, now: float) -> None:
        """Robot ``track`` has just reached a new waypoint: re-plan if it is late there."""
        threshold = self.options.replan_threshold
        if threshold is None or track.waypoint >= track.route.last:
            return  # at its goal: its lateness changes nothing for the others
        late = now - track.planned_departure(track.route.positions[track.waypoint])
        if late > threshold and now - self.last_replan >= threshold:
            self._replan(now, f"{track.robot.name} {late:.3f} s late")

    def _stuck_position(self, track: Track) -> float | None:
        """Where a robot that makes no report is late from: the target of its step, or the
        boundary where it waits for an operator; None when it is neither moving nor waiting."""
        if not track.active or not track.connected or track.hold_until is not None or track.check_until is not None:
            return None
        if track.pending is not None and track.pending["type"] == "step":
            return track.route.positions[track.pending["target"]]
        if track.robot.name in self.arbiter.waiting:
            return track.route.positions[track.waypoint]
        return None

    def _stuck_late(self, track: Track) -> float | None:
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

    def remaining_problem(self, now: float) -> tuple[Problem, list[Track]] | None:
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
            # Still parked in its dangerous start cell: the re-plan watches it from its t = 0 too.
            parked = track.robot.starts_inside and bool(ahead) and ahead[0] == 0 and x0 <= track.robot.critical[0][0] + 1e-6
            robots.append(Robot(
                track.robot.name, max(track.robot.length - x0, 0.0), track.robot.speed, critical,
                checks=tuple(sorted(checks, key=lambda c: c.position)), type=track.robot.type, needs=needs, starts_inside=parked,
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
