"""The attention arbiter: operators are granted to robots before a critical segment, released after.

At most ``operators`` grants exist at any time, whatever the timing: this is the run-time
form of the plan's capacity constraint, and the one place that enforces it. Waiting
requests are served in plan order (the planned start of the stay, then the robot's index),
but the arbiter is work-conserving: a robot that is late loses its turn to a waiting robot
rather than holding up an idle operator. An operator handed from one robot to another is
free again only ``switch_time`` after its release.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..model import Attention

_EPS = 1e-9


@dataclass
class Grant:
    robot: str
    segment: int
    operator: int
    since: float


class AttentionArbiter:
    """Grants up to ``operators`` operators to robots waiting at critical segments.

    Examples
    --------
    >>> arbiter = AttentionArbiter(1)
    >>> arbiter.request("a", 0, priority=(5.0, 0), now=0.0)
    >>> arbiter.request("b", 0, priority=(1.0, 1), now=0.0)
    >>> [(g.robot, g.operator) for g in arbiter.grant_ready(0.0)]
    [('b', 0)]
    >>> arbiter.release("b", 3.0)
    >>> [(g.robot, g.operator) for g in arbiter.grant_ready(3.0)]
    [('a', 0)]
    >>> arbiter.max_supervised
    1
    """

    def __init__(self, operators: int, switch_time: float = 0.0) -> None:
        self.operators, self.switch_time = operators, switch_time
        self.grants: dict[str, Grant] = {}
        self.waiting: dict[str, tuple[tuple, int, float]] = {}  # robot -> (priority, segment, since)
        self.free_at = [0.0] * operators  # when each operator's last grant ended
        self.last_robot: list[str | None] = [None] * operators
        self.busy = [False] * operators
        self.attention: list[Attention] = []
        self.max_supervised = 0
        # Per robot, the time its requests waited for an operator: without the arbiter it
        # would have entered its segment then, one robot more than there are operators.
        self.held: dict[str, float] = {}

    def request(self, robot: str, segment: int, *, priority: tuple, now: float) -> None:
        """Robot ``robot`` waits at the start of its critical segment ``segment``."""
        if robot in self.grants:
            return
        if robot not in self.waiting or self.waiting[robot][1] != segment:
            self.waiting[robot] = (priority, segment, now)

    def reprioritise(self, robot: str, priority: tuple) -> None:
        if robot in self.waiting:
            _, segment, since = self.waiting[robot]
            self.waiting[robot] = (priority, segment, since)

    def withdraw(self, robot: str) -> None:
        self.waiting.pop(robot, None)

    def _operator_for(self, robot: str, now: float) -> int | None:
        best = None
        for op in range(self.operators):
            if self.busy[op]:
                continue
            need = 0.0 if self.last_robot[op] in (None, robot) else self.switch_time
            if now + _EPS < self.free_at[op] + need:
                continue
            # Prefer the operator who last watched this robot (no switch), then the longest free.
            key = (self.last_robot[op] != robot, self.free_at[op], op)
            if best is None or key < best[0]:
                best = (key, op)
        return None if best is None else best[1]

    def grant_ready(self, now: float) -> list[Grant]:
        """Grant free operators to waiting robots in priority order; returns the new grants."""
        granted = []
        for robot in sorted(self.waiting, key=lambda r: self.waiting[r][0]):
            if len(self.grants) >= self.operators:
                break
            op = self._operator_for(robot, now)
            if op is None:
                continue
            _, segment, since = self.waiting.pop(robot)
            if now > since + _EPS:
                self.held[robot] = self.held.get(robot, 0.0) + (now - since)
            grant = Grant(robot, segment, op, now)
            self.grants[robot] = grant
            self.busy[op] = True
            granted.append(grant)
        self.max_supervised = max(self.max_supervised, len(self.grants))
        assert len(self.grants) <= self.operators  # the invariant, by construction
        return granted

    def next_free_time(self, now: float) -> float | None:
        """The next time a switching operator becomes free, when robots are waiting."""
        if not self.waiting:
            return None
        times = [self.free_at[op] + self.switch_time for op in range(self.operators) if not self.busy[op]]
        later = [t for t in times if t > now + _EPS]
        return min(later) if later and len(later) == len(times) else None

    def release(self, robot: str, now: float) -> None:
        """Robot ``robot`` has left its critical segment (or the mission)."""
        grant = self.grants.pop(robot, None)
        if grant is None:
            return
        self.busy[grant.operator] = False
        self.free_at[grant.operator] = now
        self.last_robot[grant.operator] = robot
        self.attention.append(Attention(grant.operator, robot, grant.since, now))

    def close(self, now: float) -> None:
        """End of the run: grants still held (a failed robot's) are recorded up to ``now``."""
        for robot in list(self.grants):
            grant = self.grants[robot]
            self.attention.append(Attention(grant.operator, robot, grant.since, now))
        self.waiting.clear()
