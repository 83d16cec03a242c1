"""The attention arbiter: operators are granted to robots before a critical segment, released after.

At most ``operators`` operators are granted at any time, whatever the timing: this is the
run-time form of the plan's capacity constraint, and the one place that enforces it. A
request names who may take it (the operators with the segment's skills) and how many it
needs; an operator is granted only while on shift for the stay's expected duration (up to a
grace at the shift's end).
Waiting requests are served in plan order (the planned start of the stay, then the robot's
index), but the arbiter is work-conserving: a robot that is late loses its turn to a waiting
robot rather than holding up an idle operator. An operator handed from one robot to another
is free again only ``switch_time`` after its release.

With ``confirm_timeout`` set, a grant is an offer until every operator of it has confirmed
("I'm watching"): the robot may enter only then (:attr:`Grant.confirmed`). An operator who
does not confirm within the timeout is taken off the offer and another free able operator
is offered instead; with none, the robot waits outside. The :attr:`log` records request,
offer, confirmation, entry and exit times of every operator's part in every stay.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from ..model import TOLERANCE, Attention, Operator


@dataclass
class _Request:
    """A robot waiting at a segment: its turn, since when, who may watch it, how many, how long."""

    priority: tuple
    segment: int
    since: float
    able: tuple[int, ...] | None
    count: int
    duration: float


@dataclass
class Grant:
    """Operators given to ``robot`` for its critical segment ``segment`` (some may still
    have to confirm)."""

    robot: str
    segment: int
    operators: list[int]
    since: float
    request: _Request  # what was asked: who may watch, how many, how long (asked again when every offer lapsed)
    confirmed_at: dict[int, float] = field(default_factory=dict)  # operator -> when it confirmed
    offered_at: dict[int, float] = field(default_factory=dict)
    lapsed: set[int] = field(default_factory=set)  # operators who let their offer of it lapse

    @property
    def count(self) -> int:
        return self.request.count

    @property
    def operator(self) -> int:
        """The first operator (the only one for segments that need one)."""
        return self.operators[0]

    @property
    def confirmed(self) -> bool:
        """Every operator of the grant has confirmed, and the grant is complete."""
        return len(self.operators) >= self.count and all(o in self.confirmed_at for o in self.operators)


@dataclass
class AttentionRecord:
    """One operator's part in one stay: when the robot asked, the offer, the confirmation,
    when the robot entered and when it left (None: did not happen; ``dropped``: the operator
    was taken off the offer for not confirming in time)."""

    robot: str
    segment: int
    operator: int
    requested: float
    offered: float
    confirmed: float | None = None
    entered: float | None = None
    exited: float | None = None
    dropped: bool = False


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

    def __init__(
        self, operators: int, switch_time: float = 0.0, *, team: Sequence[Operator] = (), confirm_timeout: float | None = None,
        shift_grace: float = 0.0,
    ) -> None:
        self.operators, self.switch_time = operators, switch_time
        self.shift_grace = shift_grace  # a stay may end this long after the shift
        self.team = tuple(team) or tuple(Operator(f"operator {k + 1}") for k in range(operators))
        self.confirm_timeout = confirm_timeout
        self.grants: dict[str, Grant] = {}
        self.waiting: dict[str, _Request] = {}
        self.free_at = [0.0] * operators  # when each operator's last grant ended
        self.last_robot: list[str | None] = [None] * operators
        self.busy = [False] * operators
        self.in_use = 0  # operators granted now (offered or watching): at most ``operators``
        self._free_times: list[float] | None = None  # when free operators' switch times end, sorted (None: to recompute)
        # grant_ready found nothing to grant at this version of the state; until the time
        # below (an operator's switch ends, a shift starts) nothing can change that but a
        # new version: a request, an offer, a release, a lapse, a new plan. Time alone only
        # takes operators away (shifts end, planned stays come due).
        self._version = 0
        self._nothing_until: tuple[int, float] = (-1, -math.inf)
        self._shift_starts = sorted(a for o in self.team if o.available for a, _ in o.available)
        self.attention: list[Attention] = []
        self.log: list[AttentionRecord] = []
        self._open: dict[tuple[str, int], AttentionRecord] = {}  # (robot, operator) -> its record now
        self.max_supervised = 0
        # Named operators: who the plan has watch each stay, and each operator's planned
        # stays (start, robot, segment) not yet granted. An operator is not taken from a
        # stay it is planned for soon: a versatile operator would be used up by whoever
        # comes first, and the robot it was planned for would wait.
        self.planned: dict[tuple[str, int], tuple[int, ...]] = {}
        self.served: set[tuple[str, int]] = set()
        self.prefer = False
        self.due: list[list[tuple[float, str, int]]] = [[] for _ in range(operators)]
        # Per robot, the time its requests waited for an operator: without the arbiter it
        # would have entered its segment then, one robot more than there are operators.
        self.held: dict[str, float] = {}
        # Robots that cannot come to their planned stays now (the controller's: behind another
        # robot, failed): their stays keep no operator from others. Call changed() when it does.
        self.held_back: Callable[[str], bool] = lambda robot: False

    # -- requests ---------------------------------------------------------------------------
    def request(
        self, robot: str, segment: int, *, priority: tuple, now: float,
        able: tuple[int, ...] | None = None, count: int = 1, duration: float = 0.0,
    ) -> None:
        """Robot ``robot`` waits at the start of its critical segment ``segment``; ``able``
        operators may watch it (None: any), ``count`` of them at once, for about ``duration``."""
        if robot in self.grants:
            return
        if robot not in self.waiting or self.waiting[robot].segment != segment:
            self.waiting[robot] = _Request(priority, segment, now, able, count, duration)
            self._version += 1

    def reprioritise(self, robot: str, priority: tuple) -> None:
        if robot in self.waiting:
            self.waiting[robot].priority = priority

    def withdraw(self, robot: str) -> None:
        """Robot ``robot`` asks no more (at its goal, failed, or held back before a segment)."""
        self.waiting.pop(robot, None)
        self._version += 1  # its planned stays may keep operators no more (held_back)

    def changed(self) -> None:
        """Something the arbiter cannot see changed (:attr:`held_back`): search again."""
        self._version += 1

    def _usable(self, op: int, robot: str, now: float, duration: float) -> bool:
        if self.busy[op]:
            return False
        need = 0.0 if self.last_robot[op] in (None, robot) else self.switch_time
        if now + TOLERANCE < self.free_at[op] + need:
            return False
        return self.team[op].window_of(now, max(now, now + duration - self.shift_grace), 1e-9) is not None

    def set_plan(self, planned: dict[tuple[str, int], tuple[int, ...]], starts: dict[tuple[str, int], float], *, prefer: bool = True) -> None:
        """The plan's operators per (robot, segment) and the stays' planned starts (mission
        time); ``prefer``: grant by them (named operators), else only to tell who is next."""
        self.prefer = prefer
        self.planned = dict(planned)
        self._version += 1
        self.due = [[] for _ in range(self.operators)]
        for key, ops in planned.items():
            for op in ops:
                self.due[op].append((starts[key], *key))
        for row in self.due:
            row.sort()

    def _due_elsewhere(self, op: int, robot: str, segment: int, until: float) -> bool:
        """Whether ``op`` is planned for another robot's stay that starts before ``until``.

        Not for a robot that cannot come to that stay now: one held back (behind another
        robot, failed: :attr:`held_back`) or waiting for an earlier stay of its own. Keeping
        an operator for it could keep it for ever: the robot it waits for may be the one
        asking (a late robot's planned stay stays due)."""
        for start, r, k in self.due[op]:
            if start >= until - TOLERANCE:
                return False  # sorted by start
            if (r, k) == (robot, segment) or (r, k) in self.served:
                continue
            waiting = self.waiting.get(r)
            if (waiting is not None and waiting.segment != k) or self.held_back(r):
                continue
            return True
        return False

    def _pick(self, robot: str, able: tuple[int, ...] | None, count: int, now: float, duration: float, exclude=(), segment: int = -1) -> list[int]:
        """Up to ``count`` usable operators: the plan's for this stay first, then who last
        watched this robot (no switch), then the fewest skills (keep the versatile free),
        then the longest free; with a plan, not one due soon for another robot's stay."""
        pool = range(self.operators) if able is None else able
        usable = [op for op in pool if op not in exclude and self._usable(op, robot, now, duration)]
        mine = self.planned.get((robot, segment), ()) if self.prefer else ()
        if self.planned and self.prefer:
            usable = [op for op in usable if op in mine or not self._due_elsewhere(op, robot, segment, now + duration)]
        usable.sort(key=lambda op: (op not in mine, self.last_robot[op] != robot, len(self.team[op].skills), self.free_at[op], op))
        return usable[:count]

    def grant_ready(self, now: float) -> list[Grant]:
        """Grant free operators to waiting robots in priority order; returns the new grants.

        A request is granted only whole: all ``count`` operators at once."""
        granted: list[Grant] = []
        if self.confirm_timeout is not None:  # only lapsed offers leave a grant short
            for grant in self.grants.values():
                if len(grant.operators) < grant.count:
                    self._refill(grant, now)
        in_use = self.in_use
        version, until = self._nothing_until
        if self.waiting and in_use < self.operators and not (version == self._version and now < until - TOLERANCE):
            for robot in sorted(self.waiting, key=lambda r: self.waiting[r].priority):
                request = self.waiting[robot]
                if in_use + request.count > self.operators:
                    continue
                ops = self._pick(robot, request.able, request.count, now, request.duration, segment=request.segment)
                if len(ops) < request.count:
                    continue
                del self.waiting[robot]
                if now > request.since + TOLERANCE:
                    self.held[robot] = self.held.get(robot, 0.0) + (now - request.since)
                grant = Grant(robot, request.segment, ops, now, request)
                self.served.add((robot, request.segment))
                for op in ops:
                    self._offer(grant, op, now, request.since)
                self.grants[robot] = grant
                granted.append(grant)
                in_use += len(ops)
                if in_use >= self.operators:
                    break
            if not granted:
                soonest = self.next_free_time(now)
                self._nothing_until = (self._version, math.inf if soonest is None else soonest)
        self.max_supervised = max(self.max_supervised, self.in_use)
        assert self.in_use == in_use <= self.operators  # the invariant, by construction
        return granted

    def _offer(self, grant: Grant, op: int, now: float, requested: float) -> None:
        self.busy[op] = True
        self.in_use += 1
        self._free_times = None
        self._version += 1
        grant.offered_at[op] = now
        if self.confirm_timeout is None:
            grant.confirmed_at[op] = now  # no confirmation asked: granted is watching
        record = AttentionRecord(grant.robot, grant.segment, op, requested, now, grant.confirmed_at.get(op))
        self.log.append(record)
        self._open[grant.robot, op] = record

    # -- confirmations ----------------------------------------------------------------------
    def confirm(self, operator: int, robot: str, segment: int, now: float) -> str | None:
        """Operator ``operator`` says it is watching ``robot``; None when accepted, else why not."""
        grant = self.grants.get(robot)
        if grant is None or grant.segment != segment or operator not in grant.operators:
            return f"{self.team[operator].name} has no offer to watch {robot} in segment {segment + 1} (it may have gone to someone else)"
        if operator in grant.confirmed_at:
            return None  # a repeated click: already confirmed
        grant.confirmed_at[operator] = now
        self._open[robot, operator].confirmed = now
        return None

    def expire_offers(self, now: float) -> list[Grant]:
        """Take operators who did not confirm in time off their offers and offer others;
        returns the grants that changed."""
        if self.confirm_timeout is None:
            return []
        changed = []
        for grant in list(self.grants.values()):
            late = [op for op in grant.operators if op not in grant.confirmed_at and now >= grant.offered_at[op] + self.confirm_timeout - TOLERANCE]
            if not late:
                continue
            for op in late:
                grant.operators.remove(op)
                record = self._open.pop((grant.robot, op))
                record.dropped = True
                grant.lapsed.add(op)
                self.busy[op] = False  # free, with no switch: it never watched
                self.in_use -= 1
                self._free_times = None
                self._version += 1
            changed.append(grant)
        for grant in changed:
            self._refill(grant, now)
            if not grant.operators:  # nobody to offer it to: the robot asks again, in its turn
                del self.grants[grant.robot]
                self.waiting[grant.robot] = grant.request
                self._version += 1
        return changed

    def _refill(self, grant: Grant, now: float) -> None:
        """Offer a grant short of operators to other free able ones (not to those who just
        let it lapse, while others exist)."""
        able, duration = grant.request.able, grant.request.duration
        missing = grant.count - len(grant.operators)
        ops = self._pick(grant.robot, able, missing, now, duration, exclude=set(grant.operators) | grant.lapsed, segment=grant.segment)
        if len(ops) < missing:  # nobody else: the ones who lapsed may still come back
            ops += self._pick(grant.robot, able, missing - len(ops), now, duration, exclude=set(grant.operators) | set(ops), segment=grant.segment)
        for op in ops:
            grant.operators.append(op)
            self._offer(grant, op, now, grant.since)

    def next_offer_deadline(self) -> float | None:
        """When the next unconfirmed offer lapses."""
        if self.confirm_timeout is None:
            return None
        times = [g.offered_at[op] + self.confirm_timeout for g in self.grants.values() for op in g.operators if op not in g.confirmed_at]
        return min(times, default=None)

    def entered(self, robot: str, now: float) -> None:
        """The robot is let into its segment (every operator of its grant has confirmed)."""
        grant = self.grants.get(robot)
        if grant is None:
            return
        for op in grant.operators:
            record = self._open.get((robot, op))
            if record is not None and record.entered is None:
                record.entered = now

    # -- releases ---------------------------------------------------------------------------
    def next_free_time(self, now: float) -> float | None:
        """When robots are waiting, the next time an operator could become usable: a free
        operator's switch time ends, or a shift starts (None: neither will happen)."""
        if not self.waiting:
            return None
        if self._free_times is None:  # recomputed only after an offer, a release or a lapse
            self._free_times = sorted(self.free_at[op] + self.switch_time for op in range(self.operators) if not self.busy[op])
        soonest = math.inf
        for times in (self._free_times, self._shift_starts):
            k = bisect.bisect_right(times, now + TOLERANCE)
            if k < len(times):
                soonest = min(soonest, times[k])
        return None if soonest == math.inf else soonest

    def release(self, robot: str, now: float) -> None:
        """Robot ``robot`` has left its critical segment (or the mission)."""
        grant = self.grants.pop(robot, None)
        if grant is None:
            return
        self.in_use -= len(grant.operators)
        self._free_times = None
        self._version += 1
        for op in grant.operators:
            self.busy[op] = False
            record = self._open.pop((robot, op), None)
            start = grant.confirmed_at.get(op)
            if record is not None:
                record.exited = now
            if start is None:
                continue  # offered, never confirmed: it watched nothing
            self.free_at[op] = now
            self.last_robot[op] = robot
            self.attention.append(Attention(op, robot, start, now))

    def close(self, now: float) -> None:
        """End of the run: grants still held (a failed robot's) are recorded up to ``now``."""
        for robot in list(self.grants):
            grant = self.grants[robot]
            for op in grant.operators:
                if op in grant.confirmed_at:
                    self.attention.append(Attention(op, robot, grant.confirmed_at[op], now))
        self.waiting.clear()

    def on_shift(self, op: int, now: float) -> bool:
        return self.team[op].window_of(now, now) is not None
