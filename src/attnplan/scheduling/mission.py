"""The planning core: one model that every feature maps into (ARCHITECTURE.md, "The core").

A mission is, per robot, a chain of legs: drives between the places where it may wait (the
start, a segment's start, a run-up point, a cell of a shared map), each of a fixed duration
that its motion model gives (full speed, a velocity-continuous run, a margin, a reservation of
a robust plan). Stays lie on the legs: robot i needs ``count`` operators among ``able`` from an
entry (a leg and an offset after its departure) to an exit, which may lie on a later leg (a
robot held inside a segment by the plan graph of a shared map keeps its operators). Robots
are tied by precedences between legs (a shared map's plan graph: who passes first), and the
operators are resources: named people with shifts, one stay at a time, a switch time between
two robots. A schedule gives every leg a departure and every stay its operators.

Every solver works on this one model: the serial schedule (stays placed one by one in a
priority order, as early as the precedences and ``count`` free, able operators on shift allow;
the greedy, and the re-timing of RRT* and lattice paths), CP-SAT over it (exact, with the
chains a robot may choose among), and the bounds. Builders map problems into it: lanes here
(instant or velocity-continuous robots, checks, skills, counts), shared maps in
planning/shared_map.py.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from ortools.sat.python import cp_model

from ..errors import InfeasibleError
from ..model import TOLERANCE, Operator, Plan, Policy, Problem, Robot
from .jobs import StayNeed, ceil_scaled, crew, floor_scaled, stay_needs
from .kinematics import free_run, limits
from .plans import plan_from_policies

Node = tuple[int, int]  # (robot, leg)


@dataclass(frozen=True)
class Leg:
    """A drive of ``duration`` seconds from one place of waiting to the next: its motion as
    (offset after departure, arc length) breakpoints and, for velocity-continuous legs, the
    speed at each (from rest to rest; None: constant speed between breakpoints)."""

    duration: float
    points: tuple[tuple[float, float], ...]
    speeds: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Stay:
    """Robot ``robot`` is in its critical segment ``segment`` from ``entry`` to ``exit``, each
    (leg, offset after that leg's departure), watched by ``count`` of the operators ``able``
    (indices into the mission's team)."""

    robot: int
    segment: int
    entry: tuple[int, float]
    exit: tuple[int, float]
    able: tuple[int, ...]
    count: int = 1
    release: float = 0.0  # entered no earlier (a robust plan's planned entry)
    # Of the exit's offset, what only clears the checker's tolerance of a check: left out of
    # the exact clock (a relaxation of a few nanoseconds; the real timing keeps it).
    clearance: float = 0.0
    # The robot is inside from t = 0 (parked in a dangerous start cell: Robot.starts_inside),
    # so the stay begins then, not at ``entry``: its wait before departing is watched too.
    from_start: bool = False


@dataclass(frozen=True)
class Chain:
    """One robot's legs and its stays on them, in order; ``model`` says which motion it is
    (e.g. "full speed", "stops at run-up 2")."""

    legs: tuple[Leg, ...]
    stays: tuple[Stay, ...]
    model: str = ""


@dataclass(frozen=True)
class Precedence:
    """Leg ``after`` (robot, leg) departs at least ``lag`` seconds after leg ``before`` does."""

    before: Node
    after: Node
    lag: float


@dataclass(frozen=True)
class Mission:
    """Every robot's chain, the precedences between them, and the operators.

    ``alternatives`` (per robot; empty: none) are the chains the exact solver may choose
    among instead (the stop choices of a robot with acceleration limits); precedences only
    tie robots without alternatives.
    """

    chains: tuple[Chain, ...]
    team: tuple[Operator, ...]
    switch_time: float = 0.0
    precedences: tuple[Precedence, ...] = ()
    alternatives: tuple[tuple[Chain, ...], ...] = ()

    @property
    def stays(self) -> tuple[Stay, ...]:
        """Every stay, robot by robot, in chain order."""
        return tuple(s for c in self.chains for s in c.stays)


@dataclass(frozen=True)
class Schedule:
    """A timed mission: the chain each robot drives, the departure of each of its legs, the
    operators of each of its stays (chain order), and the makespan."""

    chains: tuple[Chain, ...]
    departures: tuple[tuple[float, ...], ...]
    operators: tuple[tuple[tuple[int, ...], ...], ...]
    makespan: float

    def stay_times(self, robot: int) -> list[tuple[float, float]]:
        """(entry, exit) of each of the robot's stays (entry 0 for a stay ``from_start``)."""
        d = self.departures[robot]
        return [(0.0 if s.from_start else d[s.entry[0]] + s.entry[1], d[s.exit[0]] + s.exit[1]) for s in self.chains[robot].stays]


# --- Timing: the earliest departures under the chains and the precedences. ---


def _tol(x: float) -> float:
    return TOLERANCE * max(1.0, abs(x))


class _Timing:
    """Every leg's earliest departure, kept as the longest paths of a graph of difference
    constraints (a robot's legs in order, the precedences, the edges the operators' order
    adds); raising a departure propagates forward, and a journal undoes a trial.

    The mission's own graph (its edges, a topological rank of its legs and the departures
    before any stay is placed) is built once and shared by :meth:`fresh` copies: a search
    that tries many orders of one mission pays for it once."""

    def __init__(self, mission: Mission) -> None:
        self.durations = [[leg.duration for leg in c.legs] for c in mission.chains]
        self.out: dict[Node, list[tuple[Node, float]]] = {}
        for p in mission.precedences:
            self.out.setdefault(p.before, []).append((p.after, p.lag))
        # Precedences in order of the graph (Kahn, on legs numbered robot by robot): a cycle
        # with a positive lag has no timing.
        rows = self.durations
        base, n = [], 0
        for row in rows:
            base.append(n)
            n += len(row)
        t: list[float] = []
        for row in rows:
            clock = 0.0
            for d in row:
                t.append(clock)
                clock += d
        succ: list[list[tuple[int, float]]] = [[] for _ in range(n)]
        indegree = [0] * n
        for i, row in enumerate(rows):
            b = base[i]
            for k in range(len(row) - 1):
                succ[b + k].append((b + k + 1, row[k]))
                indegree[b + k + 1] += 1
        for p in mission.precedences:
            u, v = base[p.before[0]] + p.before[1], base[p.after[0]] + p.after[1]
            succ[u].append((v, p.lag))
            indegree[v] += 1
        ready = [base[i] for i, row in enumerate(rows) if row and indegree[base[i]] == 0]
        rank = [0] * n
        seen = 0
        while ready:
            u = ready.pop()
            rank[u] = seen
            seen += 1
            tu = t[u]
            for v, lag in succ[u]:
                if tu + lag > t[v]:
                    t[v] = tu + lag
                indegree[v] -= 1
                if indegree[v] == 0:
                    ready.append(v)
        if seen != n:
            raise InfeasibleError("infeasible: the robots' precedences form a cycle (each waits for another to pass first)")
        self.t = [t[base[i] : base[i] + len(row)] for i, row in enumerate(rows)]
        self.rank = [rank[base[i] : base[i] + len(row)] for i, row in enumerate(rows)]
        self.added: dict[Node, list[tuple[Node, float]]] = {}  # the operators' order (add_edge)

    def fresh(self) -> _Timing:
        """A copy as built (no edge added, no departure raised), sharing the mission's graph."""
        copy = object.__new__(_Timing)
        copy.durations, copy.out, copy.rank = self.durations, self.out, self.rank
        copy.t = [row[:] for row in self.t]
        copy.added = {}
        return copy

    def _successors(self, i: int, k: int):
        if k + 1 < len(self.durations[i]):
            yield (i, k + 1), self.durations[i][k]
        yield from self.out.get((i, k), ())

    def raise_to(self, node: Node, value: float, journal: list, guard: Node | None = None) -> bool:
        """Depart ``node`` at ``value`` or later, and everything after it accordingly; False
        (a positive cycle) when that would move ``guard``.

        Legs are raised in topological order of the mission's graph (a heap on their rank),
        so a leg reached along many paths is raised once, to its final value, not once per
        path (a depth-first walk raised legs of a 200-robot map dozens of times each). An
        edge the operators' order added may point back in that order; the leg it reaches is
        then raised again, as any label-correcting walk does, and the values are the same."""
        t, rank, durations, out, added = self.t, self.rank, self.durations, self.out, self.added
        pending = {node: value}
        heap = [(rank[node[0]][node[1]], node)]
        empty: tuple = ()
        while heap:
            n = heapq.heappop(heap)[1]
            v = pending.pop(n)
            i, k = n
            current = t[i][k]
            # Not later beyond rounding (1e-12 relative): float noise must not ripple on.
            if v <= current + 1e-12 * (v if v > 1.0 else 1.0):
                continue
            if n == guard:
                return False
            journal.append((n, current))
            t[i][k] = v
            row = durations[i]
            nexts = out.get(n, empty)
            if k + 1 < len(row):
                nexts = [((i, k + 1), row[k]), *nexts]
            more = added.get(n)
            if more:
                nexts = [*nexts, *more]
            for m, lag in nexts:
                w = v + lag
                waiting = pending.get(m)
                if waiting is None:
                    if w <= t[m[0]][m[1]] + 1e-12 * (w if w > 1.0 else 1.0):
                        continue
                    pending[m] = w
                    heapq.heappush(heap, (rank[m[0]][m[1]], m))
                elif w > waiting:
                    pending[m] = w
        return True

    def add_edge(self, before: Node, after: Node, lag: float, journal: list) -> bool:
        """``after`` departs at least ``lag`` after ``before``; False when that closes a cycle."""
        self.added.setdefault(before, []).append((after, lag))
        journal.append((None, before))
        return self.raise_to(after, self.t[before[0]][before[1]] + lag, journal, guard=before)

    def undo(self, journal: list) -> None:
        for node, value in reversed(journal):
            if node is None:
                self.added[value].pop()
            else:
                self.t[node[0]][node[1]] = value
        journal.clear()

    def at(self, point: tuple[int, float], robot: int) -> float:
        return self.t[robot][point[0]] + point[1]

    def entered(self, stay: Stay) -> float:
        """When the stay begins: at its entry, or at t = 0 for a robot inside from the start."""
        return 0.0 if stay.from_start else self.at(stay.entry, stay.robot)

    def finish(self) -> float:
        return max((row[-1] + d[-1] for row, d in zip(self.t, self.durations) if row), default=0.0)


# --- The serial schedule: stays placed one by one in a priority order. ---

def _windows(team: Sequence[Operator]) -> list[tuple[tuple[float, float], ...]]:
    return [op.available if op.available is not None else ((0.0, math.inf),) for op in team]


def _earliest(t: float, d: float, busy: Sequence[tuple[float, float, int]], windows, robot: int, switch: float) -> float:
    """The first start >= t of an interval of ``d`` inside a window and clear of ``busy``
    (entry, exit, robot) by the switch time (none after the same robot); inf: never."""
    spans = sorted((a - switch, b + switch) if r != robot else (a, b) for a, b, r in busy)
    for lo, hi in windows:
        c = max(t, lo)
        tol = TOLERANCE * max(1.0, abs(c) + d)  # one magnitude: the times of one mission
        for a, b in spans:
            if b <= c + tol:
                continue
            if a >= c + d - tol:
                break
            c = b
        if c + d <= hi + tol:
            return c
    return math.inf


def serial_schedule(mission: Mission, order: Sequence[int], names: Sequence[str] = ()) -> Schedule:
    """Place the stays in ``order`` (indices into ``mission.stays``; each robot's in chain
    order): each enters as early as its robot, the precedences and ``count`` able operators,
    free and on shift for all of it, allow. Stays that enter on one leg (a robot with limits
    driving through several segments without stopping) move together: they are placed at
    once, when the first of them comes. The operators then keep their order (edges of the
    timing), so later placements can delay a placed stay but never make two overlap.

    Raises :class:`InfeasibleError` when a stay finds no operators (shifts end, or it would
    wait for itself: a robot held inside its segment by one that needs its operator)."""
    return _serial(mission, order, names, _Timing(mission), None)


class _OutOfTime(Exception):
    """A serial schedule given a deadline passed it before it placed every stay."""


def _serial(mission: Mission, order: Sequence[int], names: Sequence[str], timing: _Timing, deadline: float | None) -> Schedule:
    """:func:`serial_schedule` on ``timing`` (fresh, of this mission); past ``deadline``
    (checked before each stay) it raises :class:`_OutOfTime`."""
    stays = mission.stays
    team, windows, switch = mission.team, _windows(mission.team), float(mission.switch_time)
    held = bool(mission.precedences)  # placed stays can move: keep the operators' order as edges
    busy: list[list[int]] = [[] for _ in team]
    picked_of: dict[int, tuple[int, ...]] = {}
    last_robot: list[int | None] = [None] * len(team)
    offsets, k = [], 0
    for chain in mission.chains:
        offsets.append(k)
        k += len(chain.stays)
    placed_upto = list(offsets)

    # Without precedences a placed stay never moves: its times are kept, not re-read.
    fixed_times: list[list[tuple[float, float, int]]] = [[] for _ in team]

    def busy_times(o: int) -> list[tuple[float, float, int]]:
        if not held:
            return fixed_times[o]
        return [(timing.entered(stays[y]), timing.at(stays[y].exit, stays[y].robot), stays[y].robot) for y in busy[o]]

    # Stays from the start cannot wait for an operator (they hold one from t = 0): they take
    # theirs first, each robot's first stay, so the chain order is kept.
    order = [x for x in order if stays[x].from_start] + [x for x in order if not stays[x].from_start]
    for index in order:
        if index in picked_of:
            continue  # placed with the first stay of its leg
        if deadline is not None and time.monotonic() > deadline:
            raise _OutOfTime
        stay = stays[index]
        i, a = stay.robot, stay.entry[0]
        if index != placed_upto[i]:
            raise ValueError(f"serial_schedule: robot {i}'s stay {index - offsets[i]} comes before its stay {placed_upto[i] - offsets[i]}")
        group = [index]
        while group[-1] + 1 < offsets[i] + len(mission.chains[i].stays) and stays[group[-1] + 1].entry[0] == a:
            group.append(group[-1] + 1)
        placed_upto[i] = group[-1] + 1
        depart = max([timing.t[i][a]] + [stays[g].release - stays[g].entry[1] for g in group])
        excluded: set[int] = set()
        while True:
            journal: list = []
            if not held and all(stays[g].exit[0] == a for g in group):  # on this leg: offsets alone
                spans = [(0.0 if stays[g].from_start else depart + stays[g].entry[1], depart + stays[g].exit[1]) for g in group]
            else:
                timing.raise_to((i, a), depart, journal)
                spans = [(timing.entered(stays[g]), timing.at(stays[g].exit, i)) for g in group]
                timing.undo(journal)
            picks: dict[int, tuple[int, ...]] = {}
            tentative: dict[int, list[tuple[float, float, int]]] = {}
            later = 0.0
            for g, (t, x) in zip(group, spans):
                need = stays[g]
                fit = sorted(
                    (_earliest(t, x - t, busy_times(o) + tentative.get(o, []), windows[o], i, switch), o)
                    for o in need.able if o not in excluded
                )
                if need.from_start and len(fit) >= need.count and fit[need.count - 1][0] > t + _tol(t):
                    who = names[i] if i < len(names) else f"#{i}"
                    raise InfeasibleError(
                        f"infeasible: robot {who} starts inside its critical segment {need.segment + 1} and finds no {need.count} "
                        "of its operators free and on shift from t = 0 (more robots start in danger than there are operators to watch them)"
                    )
                if len(fit) < need.count or fit[need.count - 1][0] == math.inf:
                    who = names[i] if i < len(names) else f"#{i}"
                    crew_names = ", ".join(team[o].name for o in need.able) or "nobody"
                    raise InfeasibleError(
                        f"infeasible: robot {who}'s critical segment {need.segment + 1} finds no {need.count} of its operators "
                        f"({crew_names}) free and on shift for {x - t:g} s after t={t:g}"
                    )
                if fit[need.count - 1][0] > t + _tol(t):
                    later = fit[need.count - 1][0] - t
                    break
                ready = [o for when, o in fit if when <= t + _tol(t)]
                # Keep the versatile operators for later: the one who watched this robot last
                # (no switch) first, then the fewest skills.
                ready.sort(key=lambda o: (last_robot[o] != i, len(team[o].skills), o))
                picks[g] = tuple(sorted(ready[: need.count]))
                for o in picks[g]:
                    tentative.setdefault(o, []).append((t, x, i))
            if later > 0:
                depart += later
                continue
            ok = timing.raise_to((i, a), depart, journal)
            for g in group:
                if held and ok:
                    ok = _keep_order(timing, stays, busy, picks[g], g, timing.entered(stays[g]), switch, journal)
                if ok:
                    for o in picks[g]:
                        busy[o].append(g)
                        if not held:
                            fixed_times[o].append((timing.entered(stays[g]), timing.at(stays[g].exit, i), i))
                    picked_of[g] = picks[g]
            if held and ok:
                ok = _shifts_hold(timing, stays, busy, picked_of, windows, journal)
            if ok:
                break
            for g in group:  # these operators would close a cycle: try others
                for o in picks[g]:
                    if g in busy[o]:
                        busy[o].remove(g)
                picked_of.pop(g, None)
                excluded.update(picks[g])
            timing.undo(journal)
        for g in group:
            for o in picks[g]:
                last_robot[o] = i
    operators = tuple(tuple(picked_of.get(offsets[i] + j, ()) for j in range(len(c.stays))) for i, c in enumerate(mission.chains))
    departures = tuple(tuple(row) for row in timing.t)
    return Schedule(mission.chains, departures, operators, timing.finish())


def _keep_order(timing: _Timing, stays, busy, picked, index: int, t: float, switch: float, journal: list) -> bool:
    """Edges from the stay each picked operator watches before (to this one) and from this
    one to the stay it watches after; False when one would close a cycle."""
    stay = stays[index]
    for o in picked:
        before = [x for x in busy[o] if timing.entered(stays[x]) < t]
        after = [x for x in busy[o] if x not in before]
        if before:
            p = max(before, key=lambda x: timing.at(stays[x].exit, stays[x].robot))
            gap = 0.0 if stays[p].robot == stay.robot else switch
            if not timing.add_edge((stays[p].robot, stays[p].exit[0]), (stay.robot, stay.entry[0]), stays[p].exit[1] + gap - stay.entry[1], journal):
                return False
        if after:
            n = min(after, key=lambda x: timing.entered(stays[x]))
            gap = 0.0 if stays[n].robot == stay.robot else switch
            if not timing.add_edge((stay.robot, stay.exit[0]), (stays[n].robot, stays[n].entry[0]), stay.exit[1] + gap - stays[n].entry[1], journal):
                return False
    return True


def _shifts_hold(timing: _Timing, stays, busy, picked_of, windows, journal: list) -> bool:
    """Whether every placed stay a trial moved is still inside one of its operators' shifts."""
    moved = {node[0] for node, _ in journal if node is not None}
    for index, picked in picked_of.items():
        s = stays[index]
        if s.robot not in moved:
            continue
        a, b = timing.entered(s), timing.at(s.exit, s.robot)
        for o in picked:
            if not any(lo - _tol(lo) <= a and b <= hi + _tol(hi) for lo, hi in windows[o]):
                return False
    return True


def earliest_schedule(mission: Mission) -> Schedule:
    """Every leg as early as the chains, the precedences and the stays' releases allow; the
    operators not considered (none named)."""
    timing = _Timing(mission)
    journal: list = []
    for stay in mission.stays:
        timing.raise_to((stay.robot, stay.entry[0]), stay.release - stay.entry[1], journal)
    operators = tuple(tuple(() for _ in c.stays) for c in mission.chains)
    return Schedule(mission.chains, tuple(tuple(r) for r in timing.t), operators, timing.finish())


# --- The greedy: the best serial schedule over priority orders, then a local search. ---

def _priority_orders(mission: Mission, timing: _Timing | None = None) -> list[list[int]]:
    """Stay orders by priority rules: release (the earliest entry the chains and the
    precedences allow) and most work left; both keep each robot's stays in chain order.
    ``timing``: the mission's, as built (else built here)."""
    timing = timing or _Timing(mission)
    keys = []
    index = 0
    for i, chain in enumerate(mission.chains):
        total = sum(leg.duration for leg in chain.legs)
        for stay in chain.stays:
            entry = max(timing.entered(stay), stay.release)
            rest = total - (timing.t[i][stay.entry[0]] - timing.t[i][0]) - stay.entry[1]
            keys.append((entry, -rest, index, i))
            index += 1
    release = [x for *_, x, _ in sorted(keys)]
    most_work = [x for _, _, x, _ in sorted(keys, key=lambda k: (k[1], k[0], k[2]))]
    return [release, _chain_ordered(mission, most_work)]


def _chain_ordered(mission: Mission, order: Sequence[int]) -> list[int]:
    """``order`` with each robot's stays put back in chain order (in the slots it gave them)."""
    robot_of = [s.robot for s in mission.stays]
    queues: dict[int, list[int]] = {}
    for x in sorted(order):
        queues.setdefault(robot_of[x], []).append(x)
    taken = {r: 0 for r in queues}
    out = []
    for x in order:
        r = robot_of[x]
        out.append(queues[r][taken[r]])
        taken[r] += 1
    return out


def schedule_mission(
    mission: Mission,
    *,
    time_limit: float = 1.0,
    seed: int = 0,
    target: float = 0.0,
    steps: int | None = None,
    order: Sequence[int] | None = None,
    names: Sequence[str] = (),
    deadline: float | None = None,
) -> Schedule:
    """The best serial schedule over the priority orders (and ``order``, when given; with
    precedences also the order of the earliest entries they allow), then a local search of
    the best order: swaps of neighbouring stays of different robots, sideways
    moves allowed, until ``time_limit``, ``target`` or ``steps`` swaps (a fixed number of steps
    makes the result independent of the machine's speed). ``deadline`` (``time.monotonic()``)
    caps it further: past it no further order is tried, and a serial schedule still running
    is abandoned (the best so far is the answer); the first order that places every stay is
    always finished.

    Raises :class:`InfeasibleError` when no order places every stay (the first reason)."""
    rng = np.random.default_rng(seed)
    stop = time.monotonic() + time_limit
    if deadline is not None:
        stop = min(stop, deadline)
    target = target * (1 + 1e-12) + TOLERANCE
    template = _Timing(mission)  # the mission's graph, built once for every order tried
    candidates = ([list(order)] if order is not None else []) + _priority_orders(mission, template)
    if mission.precedences:
        # The order of the earliest entries the precedences and releases allow (the operators
        # aside): it fails least often on large maps (the discrete one failed on 200 robots
        # with shifts where it placed).
        early, journal = template.fresh(), []
        for stay in mission.stays:
            early.raise_to((stay.robot, stay.entry[0]), stay.release - stay.entry[1], journal)
        candidates.append([k for *_, k in sorted((early.at(s.entry, s.robot), s.robot, k) for k, s in enumerate(mission.stays))])
    best, best_order, failure = None, None, None
    for candidate in candidates:
        if best is not None and time.monotonic() >= stop:
            break  # out of time: the first order that placed everything is the answer
        try:
            schedule = _serial(mission, candidate, names, template.fresh(), stop if best is not None else None)
        except InfeasibleError as exc:
            failure = failure or exc
            continue
        except _OutOfTime:
            break
        if best is None or schedule.makespan < best.makespan - _tol(best.makespan):
            best, best_order = schedule, candidate
    if best is None:
        raise failure
    current = list(best_order)
    tried = 0
    while best.makespan > target and len(current) > 1 and time.monotonic() < stop and (steps is None or tried < steps):
        tried += 1
        k = int(rng.integers(len(current) - 1))
        if mission.stays[current[k]].robot == mission.stays[current[k + 1]].robot:
            continue  # one robot's stays keep their chain order
        current[k], current[k + 1] = current[k + 1], current[k]
        try:
            schedule = _serial(mission, current, names, template.fresh(), stop)
        except InfeasibleError:
            schedule = None
        except _OutOfTime:
            break
        if schedule is not None and schedule.makespan <= best.makespan + _tol(best.makespan):
            best = schedule if schedule.makespan < best.makespan else best
        else:
            current[k], current[k + 1] = current[k + 1], current[k]
    return best


def schedule_order(schedule: Schedule) -> list[int]:
    """The stays of a schedule in order of entry: an order that places them again."""
    keys, index = [], 0
    for i, chain in enumerate(schedule.chains):
        for (entry, _), _stay in zip(schedule.stay_times(i), chain.stays, strict=True):
            keys.append((entry, i, index))
            index += 1
    return [x for *_, x in sorted(keys)]


# --- A schedule as motion: policies. ---

def policies_of(schedule: Schedule) -> list[Policy]:
    """Each robot departs leg k at its departure and drives it; it waits, standing, between."""
    out = []
    for chain, departures in zip(schedule.chains, schedule.departures, strict=True):
        continuous = any(leg.speeds is not None for leg in chain.legs)
        start = chain.legs[0].points[0][1] if chain.legs else 0.0
        points: list[tuple[float, float]] = [(0.0, start)]
        speeds: list[float] = [0.0]
        for leg, depart in zip(chain.legs, departures, strict=True):
            if depart > points[-1][0] + 1e-12:
                points.append((depart, points[-1][1]))
                speeds.append(0.0)
            for k in range(1, len(leg.points)):
                off, x = leg.points[k]
                if depart + off <= points[-1][0] and x == points[-1][1]:
                    continue
                points.append((depart + off, x))
                speeds.append(leg.speeds[k] if leg.speeds is not None else 0.0)
        out.append(Policy(tuple(points), tuple(speeds) if continuous else None))
    return out


def plan_of(problem: Problem, schedule: Schedule, *, lower_bound: float, solver: str, stats: dict | None = None) -> Plan:
    """The plan of a schedule: its policies, every stay watched by its operators."""
    stays, operators = [], []
    for i, chain in enumerate(schedule.chains):
        for (entry, exit_), ops in zip(schedule.stay_times(i), schedule.operators[i], strict=True):
            stays.append((i, entry, exit_))
            operators.append(ops)
    models = sorted({c.model for c in schedule.chains if c.model})
    return plan_from_policies(
        problem, policies_of(schedule), stays=stays, operator_of_stay=operators,
        lower_bound=min(lower_bound, schedule.makespan), status="feasible", solver=solver,
        stats={**(stats or {}), **({"motion": models} if models else {})},
    )


# --- Lanes: a robot on its own trajectory, as a chain. ---

def _drive(robot: Robot, x0: float, x1: float) -> Leg:
    """From x0 to x1: at full speed (constant), or, with acceleration limits, time-optimally
    from rest to rest between x0, the checks and x1; standing at each check on the way
    for the time reserved for it."""
    stands = {c.position: c.supervision.reserve for c in robot.checks if x0 < c.position <= x1 + 1e-12}
    if robot.acceleration is None:
        points, clock, x = [(0.0, x0)], 0.0, x0
        for position in sorted(stands):
            clock += (position - x) / robot.speed
            points.append((clock, position))
            clock += stands[position]
            points.append((clock, position))
            x = position
        if x1 > x:
            clock += (x1 - x) / robot.speed
            points.append((clock, x1))
        return Leg(clock, _distinct(points))
    acc, dec = limits(robot)
    marks = sorted({x1, *stands})
    points3: list[tuple[float, float, float]] = [(0.0, x0, 0.0)]
    clock, x = 0.0, x0
    for mark in marks:
        if mark > x:
            for t, dx, v in free_run(mark - x, robot.speed, acc, dec)[1:]:
                points3.append((clock + t, x + dx, v))
            clock, x = points3[-1][0], mark
        if mark in stands and stands[mark] > 0:
            clock += stands[mark]
            points3.append((clock, mark, 0.0))
    return Leg(clock, tuple((t, x) for t, x, _ in points3), tuple(v for *_, v in points3))


def _beyond(x: float) -> float:
    """A distance past ``x`` beyond any comparison's tolerance (the checker's is 1e-9
    relative plus 1e-9): where a robot has clearly left ``x``."""
    return 4e-9 * max(1.0, abs(x))


def _distinct(points: list[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
    out = [points[0]]
    for p in points[1:]:
        if p != out[-1]:
            out.append(p)
    return tuple(out)


def _offset(leg: Leg, x: float, last: bool) -> float:
    """When the leg is at arc length ``x``: its first instant there, or (``last``) its last."""
    policy = Policy(leg.points, leg.speeds)
    return policy.departure(x) if last else policy.arrival(x)


STOPS = ("fly", "run-up", "entry")  # where a robot with limits may stop before a stay


def lane_chain(robot: Robot, index: int, needs: Sequence[StayNeed], stops: Sequence[str] | None = None) -> Chain:
    """The robot on its trajectory as a chain. At full speed it may wait at each segment's
    start (a leg from each to the next). With acceleration limits it stops, per stay, where
    ``stops`` says (STOPS; default: at each run-up point, from where it reaches the segment
    at full speed, or as fast as the room allows), and at each check."""
    places = [0.0]
    if robot.acceleration is None:
        places += [s for s, _ in robot.critical]
        model = "full speed"
    else:
        stops = list(stops or ["run-up"] * len(robot.critical))
        a, _ = limits(robot)
        runup = robot.speed * robot.speed / (2 * a)
        previous_ends = [0.0] + [f for _, f in robot.critical]
        for j, ((s, _), choice) in enumerate(zip(robot.critical, stops, strict=True)):
            if choice == "run-up":
                places.append(max(previous_ends[j], s - runup))
            elif choice == "entry":
                places.append(s)
        named = [f"{c} {j + 1}" for j, c in enumerate(stops) if c != "fly"]
        model = "velocity-continuous, stops at " + (", ".join(named) if named else "no stay")
    # A robot does not wait where it is checked: standing there, it is still being checked.
    checked = [c.position for c in robot.checks]
    places = sorted(set(p for p in places if (p < robot.length or p == 0.0) and not any(abs(p - c) <= _beyond(c) for c in checked)))
    bounds = places + [robot.length]
    legs = [_drive(robot, a, b) for a, b in zip(bounds, bounds[1:])]
    if not legs:
        legs = [Leg(0.0, ((0.0, 0.0),))]
    stays = []
    for j, (s, f) in enumerate(robot.critical):
        enter = max(k for k, a in enumerate(bounds[:-1]) if a <= s + 1e-12)
        leave = max(k for k, a in enumerate(bounds[:-1]) if a < f - 1e-12)
        need = needs[j]
        exit_ = clearance = _offset(legs[leave], f, True)
        if any(s < c <= f for c in checked):
            # Checked until clearly gone from the check (the checker: beyond its tolerance of
            # it). From rest that takes a moment; at full speed an instant, which a robust
            # plan may stretch (it drives slower than full speed), hence the wide margin.
            end = legs[leave].points[-1][1]
            beyond = f + (_beyond(f) if robot.acceleration is not None else 25 * _beyond(f))
            exit_ = _offset(legs[leave], beyond, False) if beyond <= end else legs[leave].duration
        stays.append(Stay(
            index, j, (enter, _offset(legs[enter], s, False)), (leave, exit_), need.able, need.count,
            clearance=exit_ - clearance, from_start=robot.inside_from_start(j),
        ))
    return Chain(tuple(legs), tuple(stays), model)


def lane_alternatives(robot: Robot, index: int, needs: Sequence[StayNeed], *, most: int = 27) -> tuple[Chain, ...]:
    """Every choice of stops of a robot with acceleration limits (STOPS per stay) when there
    are at most ``most``; else stopping everywhere one way, or at one run-up point only."""
    n = len(robot.critical)
    if robot.acceleration is None or n == 0:
        return (lane_chain(robot, index, needs),)
    if len(STOPS) ** n <= most:
        choices = list(itertools.product(STOPS, repeat=n))
    else:
        choices = [(c,) * n for c in STOPS] + [tuple("run-up" if k == j else "fly" for k in range(n)) for j in range(n)]
    out, seen = [], set()
    for choice in choices:
        chain = lane_chain(robot, index, needs, choice)
        key = tuple(leg.points[0][1] for leg in chain.legs)
        if key not in seen:
            seen.add(key)
            out.append(chain)
    return tuple(out)


def lane_mission(problem: Problem, stops: Sequence[Sequence[str] | None] | None = None, *, alternatives: bool = False) -> Mission:
    """The problem's robots as chains (``stops`` per robot with limits; default run-up
    points), the operators as the crew; with ``alternatives``, every robot's stop choices."""
    needs = stay_needs(problem)
    chains = tuple(
        lane_chain(r, i, needs[i], None if stops is None else stops[i]) for i, r in enumerate(problem.robots)
    )
    options = tuple(lane_alternatives(r, i, needs[i]) for i, r in enumerate(problem.robots)) if alternatives else ()
    return Mission(chains, crew(problem), problem.switch_time, alternatives=options)


def relaxed_mission(problem: Problem) -> Mission:
    """The robots with limits each on one free run from start to goal, free to pause at any
    segment's start without braking (a relaxation: no motion within the limits is faster)."""
    needs = stay_needs(problem)
    chains = []
    for i, robot in enumerate(problem.robots):
        if robot.acceleration is None:
            chains.append(lane_chain(robot, i, needs[i]))
            continue
        run = _drive(robot, 0.0, robot.length)
        cuts = [0.0] + [s for s, _ in robot.critical if s > 0] + [robot.length]
        at = [_offset(run, x, False) for x in cuts[:-1]] + [run.duration]
        legs = [Leg(b - a, ((0.0, x0), (b - a, x1))) for a, b, x0, x1 in zip(at, at[1:], cuts, cuts[1:])]
        stays = []
        for j, (s, f) in enumerate(robot.critical):
            enter = max(k for k, x in enumerate(cuts[:-1]) if x <= s + 1e-12)
            leave = max(k for k, x in enumerate(cuts[:-1]) if x < f - 1e-12)
            stays.append(Stay(
                i, j, (enter, _offset(run, s, False) - at[enter]), (leave, _offset(run, f, True) - at[leave]), needs[i][j].able, needs[i][j].count,
                from_start=robot.inside_from_start(j),
            ))
        chains.append(Chain(tuple(legs), tuple(stays), "free run (relaxation)"))
    return Mission(tuple(chains), crew(problem), problem.switch_time)


def waited_stops(problem: Problem, relaxed: Schedule) -> list[list[str] | None]:
    """Per robot with limits, where it stops: at the run-up point of each stay its relaxed
    schedule waited for, nowhere else."""
    out: list[list[str] | None] = []
    for i, robot in enumerate(problem.robots):
        if robot.acceleration is None:
            out.append(None)
            continue
        chain, departures = relaxed.chains[i], relaxed.departures[i]
        stops = []
        for stay in chain.stays:
            k = stay.entry[0]
            clock = departures[k - 1] + chain.legs[k - 1].duration if k > 0 else 0.0
            stops.append("run-up" if departures[k] > clock + _tol(clock) else "fly")
        out.append(stops)
    return out


# --- Exact: CP-SAT over the mission (and the chains each robot may choose among). ---

def _clock(mission: Mission, choices: Sequence[Sequence[Chain]], preferred: float = 1000.0) -> tuple[float, bool]:
    """Integer units per second for CP-SAT and whether every term is whole there (then the
    integer optimum is the real one): the coarsest clock (a power of ten up to 1e6, divided
    by the terms' common divisor) at which every duration, offset, lag, switch time and
    shift boundary is whole; else ``preferred``, not exact. Coarse clocks keep the domains
    small, which is what lets CP-SAT prove its optimum."""
    terms = [mission.switch_time] + [p.lag for p in mission.precedences]
    for options in choices:
        for chain in options:
            terms += [leg.duration for leg in chain.legs]
            terms += [x for s in chain.stays for x in (s.entry[1], s.exit[1] - s.clearance, s.release)]
    terms += [x for op in mission.team for w in (op.available or ()) for x in w if math.isfinite(x)]
    scale = 1.0
    while scale <= 1e6:
        # Whole as the rounding sees it (ceil_scaled snaps within 1e-9 relative).
        if all(abs(x * scale - round(x * scale)) <= 1e-9 * max(1.0, abs(x * scale)) for x in terms):
            g = math.gcd(*(int(round(x * scale)) for x in terms))
            return (scale / g if g > 1 else scale), True
        scale *= 10
    return preferred, False


def _up(x: float, scale: float) -> int:
    return ceil_scaled(x, scale)


def _down(x: float, scale: float) -> int:
    return floor_scaled(x, scale)


def solve_mission_exact(
    mission: Mission, *, time_limit: float = 10.0, seed: int = 0, workers: int = 8, hint: Schedule | None = None, horizon: float | None = None, lower: float = 0.0,
) -> tuple[Schedule | None, dict]:
    """CP-SAT: per robot one of its chains; per leg a departure; per stay an interval and an
    optional interval for each able operator (``count`` of them present), each operator's
    intervals and time off in one no-overlap (a circuit through its stays when operators
    switch), a cumulative over all (redundant), the precedences. Times are whole units of
    the clock (:func:`_clock`), rounded outward (durations and exits up, entries down, shifts
    inward), so every solution holds in real time; it is then shifted left in real time
    keeping its choices and each operator's order.

    Returns the schedule (None: none found) and stats: ``model_status`` (OPTIMAL: proven for
    the model on its clock), ``bound`` (a real lower bound when the clock is exact, else 0)."""
    started = time.monotonic()
    choices = mission.alternatives or tuple((c,) for c in mission.chains)
    scale, exact_clock = _clock(mission, choices)
    team, windows = mission.team, _windows(mission.team)
    switch = _up(mission.switch_time, scale)
    if horizon is None:
        horizon = sum(max(sum(l.duration for l in c.legs) for c in options) for options in choices)
        horizon += sum(s.exit[1] + mission.switch_time for c in mission.chains for s in c.stays)
        horizon += sum(leg.duration for c in mission.chains for leg in c.legs)  # stays spanning legs
        horizon += max((x for op in team for w in (op.available or ()) for x in w if math.isfinite(x)), default=0.0)
    # Off an exact clock, rounding outward may cost a unit per leg: room for it.
    top = _up(horizon, scale) + (0 if exact_clock else 2 * sum(len(c.legs) for options in choices for c in options) + 1)
    model = cp_model.CpModel()
    # A real bound holds for the integer model too (rounding outward only constrains more).
    makespan = model.new_int_var(min(_down(lower, scale), top), top, "makespan")
    chosen, departures, stay_vars = [], [], []
    by_operator: list[list] = [[] for _ in team]
    every, demands = [], []
    for i, options in enumerate(choices):
        lits = [model.new_constant(1)] if len(options) == 1 else [model.new_bool_var(f"c{i}_{c}") for c in range(len(options))]
        if len(options) > 1:
            model.add_exactly_one(lits)
        chosen.append(lits)
        deps_i, stays_i = [], []
        for c, (chain, lit) in enumerate(zip(options, lits)):
            durations = [_up(leg.duration, scale) for leg in chain.legs]
            # Each departure between its earliest (no waiting before) and the latest that
            # still leaves the rest of the chain before the horizon.
            total = sum(durations)
            deps, clock = [], 0
            for k, d in enumerate(durations):
                deps.append(model.new_int_var(clock, max(clock, top - (total - clock)), f"d{i}_{c}_{k}"))
                clock += d
            for k in range(1, len(deps)):
                model.add(deps[k] >= deps[k - 1] + durations[k - 1]).only_enforce_if(lit)
            if deps:
                model.add(makespan >= deps[-1] + durations[-1]).only_enforce_if(lit)
            row = []
            for stay in chain.stays:
                # A stay from the start holds its operators from t = 0, however late it departs.
                lo = model.new_constant(0) if stay.from_start else deps[stay.entry[0]] + _down(stay.entry[1], scale)
                hi = deps[stay.exit[0]] + _up(stay.exit[1] - stay.clearance, scale)
                if stay.release > 0:
                    model.add(lo >= _up(stay.release, scale)).only_enforce_if(lit)
                if stay.entry[0] == stay.exit[0] and not stay.from_start:  # on one leg: a fixed size
                    size = _up(stay.exit[1] - stay.clearance, scale) - _down(stay.entry[1], scale)
                else:
                    size = model.new_int_var(0, top, "")
                    model.add(size == hi - lo)
                every.append(model.new_optional_interval_var(lo, size, hi, lit, ""))
                demands.append(stay.count)
                present = []
                for o in stay.able:
                    x = model.new_bool_var(f"x{i}_{c}_{stay.segment}_{o}")
                    model.add_implication(x, lit)
                    present.append((o, x))
                    by_operator[o].append((i, c, stay, lo, hi, x, model.new_optional_interval_var(lo, size, hi, x, "")))
                model.add(sum(x for _, x in present) == stay.count * lit)
                row.append((lo, hi, present))
            deps_i.append(deps)
            stays_i.append(row)
        departures.append(deps_i)
        stay_vars.append(stays_i)
    for p in mission.precedences:
        (i, k), (j, m) = p.before, p.after
        model.add(departures[j][0][m] >= departures[i][0][k] + _up(p.lag, scale))
    if every:
        model.add_cumulative(every, demands, max(1, len(team)))
    for o, items in enumerate(by_operator):
        off = _time_off(windows[o], scale, top)
        fixed = [model.new_fixed_size_interval_var(a, b - a, "") for a, b in off]
        model.add_no_overlap([item[-1] for item in items] + fixed)
        if switch > 0 and len(items) > 1:
            _switch_circuit(model, items, switch)
    model.minimize(makespan)
    if hint is not None:
        _add_hint(model, choices, chosen, departures, stay_vars, hint, scale)
    solver = cp_model.CpSolver()
    solver.parameters.max_time_in_seconds = max(0.05, time_limit - (time.monotonic() - started))
    solver.parameters.num_workers = workers
    solver.parameters.random_seed = seed
    status = solver.solve(model)
    stats = {"model_status": solver.status_name(status).lower(), "clock": f"{1 / scale:g} s", "exact_clock": exact_clock}
    if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        if status == cp_model.INFEASIBLE and exact_clock:
            raise InfeasibleError("infeasible: the operators' skills, counts and shifts leave no schedule (CP-SAT proved it)")
        return None, {**stats, "bound": 0.0}
    picked_chains, ops_of = [], []
    for i, options in enumerate(choices):
        c = next(c for c, lit in enumerate(chosen[i]) if solver.boolean_value(lit))
        picked_chains.append(options[c])
        ops_of.append([tuple(o for o, x in present if solver.boolean_value(x)) for _, _, present in stay_vars[i][c]])
        stay_vars[i] = [(solver.value(lo) / scale, solver.value(hi) / scale) for lo, hi, _ in stay_vars[i][c]]
    schedule = _left_shift(mission, tuple(picked_chains), ops_of, stay_vars)
    bound = solver.best_objective_bound / scale if exact_clock else 0.0
    return schedule, {**stats, "bound": bound, "seconds": round(time.monotonic() - started, 4)}


def _time_off(windows, scale: float, top: int) -> list[tuple[int, int]]:
    """The gaps between an operator's shifts on the integer clock (shifts shrunk inward)."""
    off, clock = [], 0
    for a, b in windows:
        lo = _up(a, scale)
        if lo > clock:
            off.append((clock, min(lo, top + 1)))
        clock = max(clock, top + 1 if not math.isfinite(b) else _down(b, scale))
        if clock > top:
            break
    if clock <= top:
        off.append((clock, top + 1))
    return [(a, b) for a, b in off if b > a]


def _switch_circuit(model, items, switch: int) -> None:
    """The operator's route through the stays it takes: after another robot's stay, the
    next starts a switch time after its end (self-loops skip the stays it does not take)."""
    arcs = [(0, 0, model.new_bool_var(""))]  # an operator who watches nobody
    for a, (i, c, stay, lo, hi, x, _) in enumerate(items, start=1):
        arcs += [(a, a, ~x), (0, a, model.new_bool_var("")), (a, 0, model.new_bool_var(""))]
        for b, (k, d, other, lo2, _, _, _) in enumerate(items, start=1):
            if a == b or (i == k and (c != d or other.segment < stay.segment)):
                continue
            arc = model.new_bool_var("")
            model.add(lo2 >= hi + (0 if i == k else switch)).only_enforce_if(arc)
            arcs.append((a, b, arc))
    model.add_circuit(arcs)


def _add_hint(model, choices, chosen, departures, stay_vars, hint: Schedule, scale: float) -> None:
    for i, options in enumerate(choices):
        c = next((c for c, chain in enumerate(options) if chain.legs == hint.chains[i].legs), None)
        if c is None:
            continue
        for k, lit in enumerate(chosen[i]):
            if len(chosen[i]) > 1:
                model.add_hint(lit, int(k == c))
        for var, value in zip(departures[i][c], hint.departures[i]):
            model.add_hint(var, _up(value, scale))
        for (_, _, present), ops in zip(stay_vars[i][c], hint.operators[i]):
            for o, x in present:
                model.add_hint(x, int(o in ops))


def _left_shift(mission: Mission, chains: tuple[Chain, ...], operators, spans) -> Schedule:
    """The earliest real timing of these chains that keeps each operator's order of stays (by
    the integer solution's entries) and each stay inside the shift it had there."""
    fixed = Mission(chains, mission.team, mission.switch_time, mission.precedences)
    windows = _windows(mission.team)
    scale_free = [(i, j, s) for i, c in enumerate(chains) for j, s in enumerate(c.stays)]
    timing = _Timing(fixed)
    journal: list = []
    per_operator: list[list[tuple[int, Stay]]] = [[] for _ in mission.team]
    for i, j, stay in scale_free:
        for o in operators[i][j]:
            per_operator[o].append((spans[i][j][0], stay))
    for o, items in enumerate(per_operator):
        items.sort(key=lambda item: item[0])
        for (_, a), (_, b) in zip(items, items[1:]):
            gap = 0.0 if a.robot == b.robot else mission.switch_time
            timing.add_edge((a.robot, a.exit[0]), (b.robot, b.entry[0]), a.exit[1] + gap - b.entry[1], journal)
    for i, j, stay in scale_free:
        release = stay.release
        entry, exit_ = spans[i][j]
        for o in operators[i][j]:  # the start of the shift it was in
            release = max(release, max((lo for lo, hi in windows[o] if lo <= entry and exit_ <= hi), default=0.0))
        timing.raise_to((i, stay.entry[0]), release - stay.entry[1], journal)
    ops = tuple(tuple(tuple(row) for row in operators[i]) for i in range(len(chains)))
    return Schedule(chains, tuple(tuple(r) for r in timing.t), ops, timing.finish())
