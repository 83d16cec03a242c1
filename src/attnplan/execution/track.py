"""A robot as the controller follows it: :class:`Track`, what the controller keeps of it (where
it is, what is in flight, what it waits for, the plan it follows now), and
:class:`RobotFailure`, where and why it stopped short of its goal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ..model import Check, Policy, Robot
from ..waypoints import Route

# Times (plan seconds) this close are the same time, for the controller and its parts.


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


@dataclass
class Track:
    """What the controller keeps of one robot (``Controller.tracks``, by name)."""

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
    held_outside: int | None = None  # the segment it waits outside of, lest it wait inside
    sent_in: int | None = None  # the segment it may enter although it would wait inside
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
