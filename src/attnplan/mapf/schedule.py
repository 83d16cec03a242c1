"""Timing a temporal plan graph with operator attention: at most p robots inside critical
segments at once, every precedence of the graph kept (so the plan stays collision-free).

Two ways. :func:`order_operators` takes a discrete solution in which at most p robots need
an operator at any step (``fixed.plan_fixed_routes`` with operators makes one): colouring
those stretches of steps names the operators, and "operator k watches A, then B" becomes
one more precedence per pair. All precedences then point forward in steps, so the graph
stays acyclic and its earliest timing is valid under any delays: nothing to repair.
:func:`schedule_graph` takes any discrete solution and repairs instead, as follows.

The schedule is a system of difference constraints on move departures: a robot's moves in
order, the graph's precedences, and precedences added between stays ("robot B enters its
segment only after robot A has left its own, plus the switch time"). Its earliest solution is
a longest path. Repair adds one stay precedence at a time, at the earliest instant where more
than p stays overlap, delaying the stay that starts last there behind the one that ends first
(never one that would close a cycle), until no instant is over capacity. Robots may wait
inside a segment when the graph makes them (another robot ahead); the stay then lasts longer
and its operator stays with it. This is a heuristic: its makespan is judged against the
route-independent bound.
"""

from __future__ import annotations

import bisect
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import InfeasibleError, NoPlanFoundError
from ..model import Policy, Robot
from ..scheduling.jobs import StayNeed
from ..scheduling.kinematics import free_run, limits
from ..scheduling.mission import Leg
from ..scheduling.mission import Precedence as MissionPrecedence
from ..scheduling.mission import Stay as MissionStay
from ..workspace.grid import step_length
from .tpg import TemporalPlanGraph, tight_lag


@dataclass(frozen=True)
class Stay:
    """Robot ``robot`` is inside segment ``segment``: it enters during move ``enter_move``
    (``enter_offset`` seconds after that move starts) and leaves during ``leave_move``."""

    robot: int
    segment: int
    enter_move: int
    enter_offset: float
    leave_move: int
    leave_offset: float


@dataclass(frozen=True)
class TimedGraph:
    """Departures of every move, the stays' times, and how many stay precedences were added;
    ``operators`` names each stay's operator when the order fixed them (else empty)."""

    departures: tuple[tuple[float, ...], ...]
    stays: tuple[tuple[int, float, float], ...]  # (robot, enter, leave)
    added: int
    operators: tuple[int, ...] = ()


@dataclass(frozen=True)
class OperatorRun:
    """Consecutive steps of a discrete solution in which robot ``robot`` needs an operator:
    steps ``first``..``last``, route moves ``enter_move``..``leave_move``, and who watches."""

    robot: int
    first: int
    last: int
    enter_move: int
    leave_move: int
    operator: int


def operator_runs(graph: TemporalPlanGraph, danger: Sequence[Sequence[bool]], operators: int) -> list[OperatorRun]:
    """The stretches of steps in which each robot needs an operator, with operators named by
    colouring (a stretch ending at step t frees its operator for one starting at t + 1).

    Raises
    ------
    ValueError
        When more than ``operators`` robots need one at some step (the discrete solution
        was not planned with the operators in mind).
    """
    from .fixed import needs_operator

    stretches = []
    for r, (route, steps) in enumerate(zip(graph.routes, graph.steps)):
        moving = dict(zip(steps, range(len(steps))))  # step -> move index
        last_step = steps[-1] if steps else -1
        k, run = 0, None
        for t in range(last_step + 1):
            move = moving.get(t)
            nxt = k + 1 if move is not None else k
            if needs_operator(danger[r], k, nxt):
                if run is None:
                    run = [t, t, move, move]
                run[1] = t
                if move is not None:
                    run[2] = move if run[2] is None else run[2]
                    run[3] = move
            elif run is not None:
                stretches.append((r, *run))
                run = None
            k = nxt
        if run is not None:
            stretches.append((r, *run))
    stretches.sort(key=lambda s: (s[1], s[2]))
    busy: list[tuple[int, int]] = []  # (last step, operator)
    free = list(range(operators - 1, -1, -1))
    out = []
    for r, first, last, enter, leave in stretches:
        busy.sort()
        while busy and busy[0][0] < first:
            free.append(busy.pop(0)[1])
        if not free:
            raise ValueError(f"more than {operators} robots need an operator at step {first}")
        operator = free.pop()
        busy.append((last, operator))
        out.append(OperatorRun(r, first, last, enter, leave, operator))
    return out


def order_operators(
    graph: TemporalPlanGraph,
    speeds: Sequence[float],
    critical: Sequence[Sequence[tuple[float, float]]],
    danger: Sequence[Sequence[bool]],
    operators: int,
    *,
    switch_time: float = 0.0,
    radius: float | None = None,
) -> TimedGraph:
    """Earliest departures of the graph plus the operators' order taken from its steps
    (precedences with the tight lags for discs of ``radius``, when given).

    Raises
    ------
    ValueError
        When the discrete solution has more than ``operators`` robots needing one at a step.
    """
    runs = operator_runs(graph, danger, operators)
    index, duration, edges = _constraint_graph(graph, speeds, radius)
    added = 0
    for operator in range(operators):
        mine = [run for run in runs if run.operator == operator]
        for a, b in zip(mine, mine[1:]):
            source = index[a.robot][a.leave_move]
            lag = duration[source] + (switch_time if a.robot != b.robot else 0.0)
            edges[source].append((index[b.robot][b.enter_move], lag))
            added += 1
    departure = _longest_paths(edges, len(duration))
    stays, names = [], []
    for s in graph_stays(graph, speeds, critical):
        run = next(u for u in runs if u.robot == s.robot and u.enter_move <= s.enter_move and s.leave_move <= u.leave_move)
        stays.append((s.robot, departure[index[s.robot][s.enter_move]] + s.enter_offset, departure[index[s.robot][s.leave_move]] + s.leave_offset))
        names.append(run.operator)
    departures = tuple(tuple(departure[k] for k in moves) for moves in index)
    return TimedGraph(departures, tuple(stays), added, tuple(names))


def earliest_departures(
    graph: TemporalPlanGraph,
    speeds: Sequence[float],
    *,
    delays: Sequence[Sequence[float]] | None = None,
    radius: float | None = None,
) -> list[list[float]]:
    """Each move's earliest start when robots drive at full speed and wait only for the
    graph's precedences (no operators): the longest paths of its constraint graph.

    ``delays[r][m]``, when given, is an extra wait before move m of robot r (a late start, a
    stall): the result is what executing the graph under such delays gives. With
    ``radius``, precedences take the tight lags for discs of that radius.
    """
    index, duration, edges = _constraint_graph(graph, speeds, radius)
    extra = None if delays is None else [d for row in delays for d in row]
    departure = _longest_paths(edges, len(duration), extra)
    return [[departure[k] for k in moves] for moves in index]


def _constraint_graph(graph: TemporalPlanGraph, speeds: Sequence[float], radius: float | None = None):
    """Move indices, durations, and the edges "dep[to] >= dep[from] + lag" of a robot's own
    moves in order and of the graph's precedences: the strict lag (the move before has
    ended) without ``radius``, else the tight lag for discs of that radius (``tight_lag``)."""
    index, duration = [], []
    for r, route in enumerate(graph.routes):
        index.append(list(range(len(duration), len(duration) + len(route) - 1)))
        duration.extend(step_length(a, b) / speeds[r] for a, b in zip(route, route[1:]))
    edges: list[list[tuple[int, float]]] = [[] for _ in range(len(duration))]
    for moves in index:
        for a, b in zip(moves, moves[1:]):
            edges[a].append((b, duration[a]))
    for p in graph.precedences:
        a = index[p.before][p.before_move]
        lag = duration[a]
        if radius is not None and not p.strict:
            before, after = graph.routes[p.before], graph.routes[p.after]
            lag = tight_lag(
                before[p.before_move : p.before_move + 2], speeds[p.before], after[p.after_move : p.after_move + 2], speeds[p.after], radius, p.resource
            )
            if p.resource == "cell" and p.after_move + 1 < len(index[p.after]):
                # The lag assumes the second robot waits in the cell until the first has
                # left it: it may drive on only once the first robot's move has ended.
                edges[a].append((index[p.after][p.after_move + 1], duration[a]))
        edges[a].append((index[p.after][p.after_move], lag))
    return index, duration, edges


def graph_stays(graph: TemporalPlanGraph, speeds: Sequence[float], critical: Sequence[Sequence[tuple[float, float]]]) -> list[Stay]:
    """Where each critical segment of each route begins and ends, in moves."""
    out = []
    for r, route in enumerate(graph.routes):
        at = [0.0]
        for a, b in zip(route, route[1:]):
            at.append(at[-1] + step_length(a, b))
        for j, (s, f) in enumerate(critical[r]):
            if len(route) < 2:
                continue  # a robot at its goal from t = 0 is never strictly inside
            enter = max(k for k in range(len(route) - 1) if at[k] <= s) if s > 0 else 0
            leave = min(k for k in range(len(route) - 1) if at[k + 1] >= f)
            out.append(Stay(r, j, enter, (s - at[enter]) / speeds[r], leave, (f - at[leave]) / speeds[r]))
    return out


def schedule_graph(
    graph: TemporalPlanGraph,
    speeds: Sequence[float],
    critical: Sequence[Sequence[tuple[float, float]]],
    operators: int,
    *,
    switch_time: float = 0.0,
    time_limit: float = 30.0,
    names: Sequence[str] | None = None,
    radius: float | None = None,
) -> TimedGraph:
    """Departures that keep the graph's precedences and at most ``operators`` stays at once.

    With a switch time every stay reserves its operator for ``switch_time`` after it ends,
    which is conservative for consecutive stays of one robot.

    Raises
    ------
    NoPlanFoundError
        When repair does not finish within ``time_limit``.
    """
    deadline = time.monotonic() + time_limit
    index, duration, edges = _constraint_graph(graph, speeds, radius)
    n = len(duration)
    stays = graph_stays(graph, speeds, critical)
    if operators <= 0 and stays:
        raise NoPlanFoundError("robots must cross critical segments but there are no operators")
    added = 0
    while True:
        departure = _longest_paths(edges, n)
        timed = [
            (s, departure[index[s.robot][s.enter_move]] + s.enter_offset, departure[index[s.robot][s.leave_move]] + s.leave_offset)
            for s in stays
        ]
        crowd = _first_overload(timed, operators, switch_time)
        if crowd is None:
            break
        if time.monotonic() > deadline:
            raise NoPlanFoundError(f"operator conflicts not resolved within {time_limit:g} s ({added} stays ordered)")
        # Delay the stay that starts last behind the one that ends first, unless that would
        # close a cycle (the first one's exit waits for the other's entry); then try others.
        by_start = sorted(crowd, key=lambda k: -timed[k][1])
        by_end = sorted(crowd, key=lambda k: timed[k][2])
        for late in by_start:
            stay_late = timed[late][0]
            target = index[stay_late.robot][stay_late.enter_move]
            chosen = None
            for early in by_end:
                if early == late:
                    continue
                stay_early = timed[early][0]
                source = index[stay_early.robot][stay_early.leave_move]
                if not _reaches(edges, target, source):
                    chosen = (source, stay_early.leave_offset + switch_time - stay_late.enter_offset)
                    break
            if chosen is not None:
                edges[chosen[0]].append((target, chosen[1]))
                added += 1
                break
        else:
            robots = sorted({timed[k][0].robot for k in crowd})
            named = ", ".join(names[r] if names else str(r) for r in robots)
            raise NoPlanFoundError(
                f"no plan found: robots {named} wait for each other and for the {operators} operator(s) "
                "(each would have to enter its critical segment before another leaves its own); re-route them"
            )
    departures = tuple(tuple(departure[k] for k in moves) for moves in index)
    return TimedGraph(departures, tuple((s.robot, a, b) for s, a, b in timed), added)


def _longest_paths(edges: list[list[tuple[int, float]]], n: int, delay: Sequence[float] | None = None) -> list[float]:
    """Earliest departures: longest paths from time 0 in the (acyclic) constraint graph, each
    node waiting ``delay[k]`` more once its constraints are met."""
    indegree = [0] * n
    for out in edges:
        for b, _ in out:
            indegree[b] += 1
    ready = [k for k in range(n) if indegree[k] == 0]
    value = [0.0] * n
    seen = 0
    while ready:
        a = ready.pop()
        seen += 1
        if delay is not None:
            value[a] += delay[a]
        base = value[a]
        for b, lag in edges[a]:
            if base + lag > value[b]:
                value[b] = base + lag
            indegree[b] -= 1
            if indegree[b] == 0:
                ready.append(b)
    if seen < n:  # pragma: no cover - every added edge is checked against cycles first
        raise NoPlanFoundError("the constraint graph has a cycle")
    return value


def _reaches(edges: list[list[tuple[int, float]]], start: int, goal: int) -> bool:
    """Whether ``goal``'s departure depends on ``start``'s (a path start -> goal)."""
    if start == goal:
        return True
    seen, stack = {start}, [start]
    while stack:
        a = stack.pop()
        for b, _ in edges[a]:
            if b == goal:
                return True
            if b not in seen:
                seen.add(b)
                stack.append(b)
    return False


def _first_overload(timed, operators: int, switch_time: float) -> list[int] | None:
    """The stays active at the earliest instant where more than ``operators`` overlap (each
    stay holding its operator ``switch_time`` past its end), or None."""
    events = []
    for k, (_, enter, leave) in enumerate(timed):
        # Shrunk a little, so that a hand-over computed along two different sums of the
        # same durations (equal up to rounding) is not taken for an overlap.
        slack = 1e-9 * max(1.0, abs(leave))
        enter, end = enter + slack, leave + switch_time - slack
        if end > enter:
            events.append((enter, 1, k))
            events.append((end, -1, k))
    events.sort(key=lambda e: (e[0], e[1]))
    active: set[int] = set()
    for t, delta, k in events:
        if delta < 0:
            active.discard(k)
            continue
        active.add(k)
        if len(active) > operators:
            return sorted(active)
    return None


# --- The plan graph as a mission of the planning core (scheduling/mission.py). ---
#
# Each robot with a body drives legs between the places where it may wait: every cell of its
# route for a robot without acceleration limits (a leg per move, so that it may wait at any
# cell, as the discrete solution does); for a robot with limits, rest-to-rest runs between
# the cells where it stops (its start and goal, where the discrete solution waits, the cell
# before each critical segment, its checks), plus the cells that break a cycle of
# precedences between legs (see :func:`leg_stops`). A graph precedence "move m of A ends
# before move n of B starts" becomes a precedence between the legs holding them, with the
# lag from A's leg's departure to the end of move m minus the offset of move n's start in
# B's leg (for two plain moves at full speed, the tight lag for discs instead).


def cell_arcs(route: Sequence) -> list[float]:
    """Arc length at each cell centre of a route."""
    at = [0.0]
    for a, b in zip(route, route[1:]):
        at.append(at[-1] + step_length(a, b))
    return at


def _snap(x: float, arcs: Sequence[float]) -> float:
    """``x``, or the arc in ``arcs`` it equals up to rounding (one float per place)."""
    k = bisect.bisect_left(arcs, x)
    for j in (k - 1, k):
        if 0 <= j < len(arcs) and abs(arcs[j] - x) <= 1e-9 * max(1.0, abs(x)):
            return arcs[j]
    return x


def legs_along(robot: Robot, stops: Sequence[float], stretch: Sequence[float] | None = None) -> list[Leg]:
    """The robot's legs between consecutive ``stops`` (arc lengths from 0 to its length).

    Without acceleration limits a leg drives at full speed and stands at each check inside
    it for the check's reserved time; with limits it is the free run from rest to rest
    between its ends and its checks (standing at each). ``stretch[i]``
    (at least 1; a robust plan's reservation) slows leg i's driving down by that factor: a
    constant-speed leg drives slower, a run is the same run on a slower clock (its speeds
    and accelerations only fall).
    """
    checks = sorted((c.position, c.supervision.reserve) for c in robot.checks)
    legs = []
    for i, (a, b) in enumerate(zip(stops, stops[1:])):
        c = 1.0 if stretch is None else max(1.0, stretch[i])
        mine = [(x, r) for x, r in checks if a + 1e-9 * max(1.0, a) < x <= b + 1e-9 * max(1.0, b)]
        if robot.acceleration is None:
            points, clock, here = [(0.0, a)], 0.0, a
            for x, reserve in mine:
                clock += (x - here) / robot.speed * c
                points.append((clock, x))
                clock, here = clock + reserve, x
                points.append((clock, x))
            if b > here:
                points.append((clock + (b - here) / robot.speed * c, b))
            legs.append(Leg(points[-1][0], tuple(points)))
            continue
        acc, dec = limits(robot)
        points, speeds, clock, here = [(0.0, a)], [0.0], 0.0, a
        stands = dict(mine)
        for mark in sorted({b, *stands}):
            if mark > here:
                for t, dx, v in free_run(mark - here, robot.speed, acc, dec)[1:]:
                    points.append((clock + t * c, here + dx))
                    speeds.append(v / c)
                clock, here = points[-1][0], mark
                points[-1] = (clock, mark)
            if stands.get(mark, 0.0) > 0:
                clock += stands[mark]
                points.append((clock, mark))
                speeds.append(0.0)
        legs.append(Leg(clock, tuple(points), tuple(speeds)))
    return legs


def leg_time(leg: Leg, x: float, *, leaving: bool) -> float:
    """When the leg is at arc length ``x`` (offset after its departure): the first time
    (arriving) or the last (``leaving``)."""
    policy = Policy(leg.points, leg.speeds)
    return policy.departure(x) if leaving else policy.arrival(x)


def leg_of(stops: Sequence[float], x: float, *, leaving: bool) -> int:
    """The leg at which the robot is at ``x``: the one it leaves ``x`` on (``leaving``, the
    leg starting at or running through ``x``) or arrives at ``x`` on."""
    legs = len(stops) - 1
    if leaving:
        return min(max(bisect.bisect_right(stops, x + 1e-9 * max(1.0, x)) - 1, 0), legs - 1)
    return min(max(bisect.bisect_left(stops, x - 1e-9 * max(1.0, x)) - 1, 0), legs - 1)


def stays_along(
    robot: int,
    legs: Sequence[Leg],
    stops: Sequence[float],
    segments: Sequence[tuple[float, float]],
    needs: Sequence[StayNeed],
    checks: Sequence[float] = (),
) -> list[MissionStay]:
    """The stays of robot ``robot`` on its legs: each segment from its leg and offset of
    entry (the last time at its start) to those of exit (the last time at its end, after any
    check there; ``checks`` are their positions). Segments of no length need nobody and get
    no stay."""
    out = []
    if len(stops) < 2:
        return out
    for j, ((s, f), need) in enumerate(zip(segments, needs, strict=True)):
        if f <= s:
            continue
        enter, leave = leg_of(stops, s, leaving=True), leg_of(stops, f, leaving=False)
        entry = (enter, leg_time(legs[enter], s, leaving=True))
        exit_ = (leave, leg_time(legs[leave], f, leaving=True))
        if any(abs(c - f) <= 1e-9 * max(1.0, f) for c in checks) and f < stops[-1]:
            # At a check the robot is still watched until it has driven on past it; from rest
            # (a run) that takes a moment to cover the checker's tolerance, so the stay ends
            # a few tolerances beyond the check. A check at a place of waiting: when it drives on.
            beyond = f + 4e-9 * (2.0 + abs(f))
            if abs(stops[leave + 1] - f) <= 1e-9 * max(1.0, f):
                leave += 1
            exit_ = (leave, leg_time(legs[leave], min(beyond, stops[leave + 1]), leaving=False))
        out.append(MissionStay(robot, j, entry, exit_, need.able, need.count))
    return out


def leg_stops(graph: TemporalPlanGraph, robots: Sequence[Robot], wanted: Sequence[Sequence[float]]) -> list[list[float]]:
    """Per robot of the graph, the arc lengths where its legs begin and end.

    A robot without acceleration limits stops at every cell. A robot with limits stops at
    its start and goal, at the arcs ``wanted`` for it (snapped to its cells where they are
    cells; it stands at its checks inside its runs), and wherever a precedence into the middle of one of its legs takes part in a
    cycle of legs: legs that each wait for a point further along the other. Stopping at
    every precedence's target leaves no cycle (the moves' graph has none), so the loop ends.
    """
    arcs = [cell_arcs(route) for route in graph.routes]
    stops: list[set[float]] = []
    for r, robot in enumerate(robots):
        if robot.acceleration is None or len(arcs[r]) < 2:
            stops.append(set(arcs[r]))
            continue
        mine = {arcs[r][0], arcs[r][-1]} | {_snap(x, arcs[r]) for x in wanted[r] if 0 < x < arcs[r][-1]}
        stops.append(mine)
    # A robot that stops at every cell has a leg per move: its ends of precedences never move.
    # The others' legs are found for all their precedences at once (leg_of, vectorised), and
    # the legs' graph is built as arrays (this loop runs a dozen times on 200 robots).
    every_cell = [robot.acceleration is None or len(arcs[r]) < 2 for r, robot in enumerate(robots)]
    precedences = graph.precedences
    x_before = np.array([arcs[p.before][p.before_move + 1] for p in precedences], dtype=float)
    x_after = np.array([arcs[p.after][p.after_move] for p in precedences], dtype=float)
    robot_before = np.array([p.before for p in precedences], dtype=np.int64)
    robot_after = np.array([p.after for p in precedences], dtype=np.int64)
    move_before = np.array([p.before_move for p in precedences], dtype=np.int64)
    move_after = np.array([p.after_move for p in precedences], dtype=np.int64)
    befores: dict[int, list[int]] = {}
    afters: dict[int, list[int]] = {}
    for k, p in enumerate(precedences):
        if not every_cell[p.before]:
            befores.setdefault(p.before, []).append(k)
        if not every_cell[p.after]:
            afters.setdefault(p.after, []).append(k)
    by_before = {r: np.asarray(ks) for r, ks in befores.items()}
    by_after = {r: np.asarray(ks) for r, ks in afters.items()}
    tol_before = 1e-9 * np.maximum(1.0, x_before)
    tol_after = 1e-9 * np.maximum(1.0, x_after)
    while True:
        ordered = [sorted(s) for s in stops]
        before_leg = move_before.copy()
        after_leg = move_after.copy()
        for r, ks in by_before.items():  # arriving at x: bisect_left of x - tol, minus one
            at = np.asarray(ordered[r])
            before_leg[ks] = np.clip(np.searchsorted(at, x_before[ks] - tol_before[ks], side="left") - 1, 0, len(at) - 2)
        for r, ks in by_after.items():  # leaving x: bisect_right of x + tol, minus one
            at = np.asarray(ordered[r])
            after_leg[ks] = np.clip(np.searchsorted(at, x_after[ks] + tol_after[ks], side="right") - 1, 0, len(at) - 2)
        cuts = _cycle_cuts(ordered, (robot_before, before_leg, robot_after, after_leg, x_before, x_after))
        if not cuts:
            return ordered
        for r, x in cuts:
            stops[r].add(x)


def _cycle_cuts(stops: Sequence[Sequence[float]], edges: tuple[np.ndarray, ...]) -> list[tuple[int, float]]:
    """Where to cut legs so that cycles of legs open: per leg on a cycle (a strongly connected
    component of the legs' graph) that a cycle enters no earlier than it leaves, the first
    such entry (robot, arc). A cycle of legs maps to none of moves only because some leg is
    entered at the start of a move at or beyond the end of a move it is left after (the
    moves' graph has no path between them); cutting it there opens that cycle, and cutting
    nothing else keeps the robot's runs long.

    ``edges`` are arrays, one entry per precedence: the leader's robot and leg, the
    follower's robot and leg, the arc where the leader's move ends (it leaves its leg there)
    and the arc where the follower's begins (it enters its leg there)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    robot_a, leg_a, robot_b, leg_b, x_a, x_b = edges
    legs = np.array([max(len(s) - 1, 0) for s in stops], dtype=np.int64)
    n = int(legs.sum())
    if not n:
        return []
    offset = np.concatenate(([0], np.cumsum(legs)[:-1]))
    robot_of = np.repeat(np.arange(len(stops)), legs)  # per leg node: its robot and index
    leg_of_node = np.arange(n) - offset[robot_of]
    start = np.array([x for s in stops for x in s[:-1]], dtype=float)  # each leg's first stop
    end = np.array([x for s in stops for x in s[1:]], dtype=float)
    has_next = leg_of_node + 1 < legs[robot_of]
    chain = np.flatnonzero(has_next)
    a = offset[robot_a] + leg_a
    b = offset[robot_b] + leg_b
    rows = np.concatenate((chain, a))
    cols = np.concatenate((chain + 1, b))
    matrix = csr_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(n, n))
    count, label = connected_components(matrix, directed=True, connection="strong")
    if count == n:
        return []
    same = label[a] == label[b]
    a, b, x_a, x_b = a[same], b[same], x_a[same], x_b[same]
    leaving = np.full(n, math.inf)  # per leg on a cycle: the first point it is left from
    np.minimum.at(leaving, a, x_a)
    next_same = np.zeros(n, dtype=bool)
    next_same[chain] = label[chain] == label[chain + 1]
    first = np.minimum(leaving, np.where(next_same, end, math.inf))
    # Entered at the start of a move beyond (or at) the end of the move it is left after.
    tol = 1e-9 * np.maximum(1.0, x_b)
    later = (x_b >= first[b] - tol) & (x_b > start[b] + tol)
    cut = np.full(n, math.inf)
    np.minimum.at(cut, b[later], x_b[later])
    nodes = np.flatnonzero(np.isfinite(cut))
    if not nodes.size:  # pragma: no cover - a cycle of legs maps to one of moves, which has none
        raise InfeasibleError("the order of cell uses is cyclic")
    return [(int(robot_of[k]), float(cut[k])) for k in nodes]


def graph_precedences(
    graph: TemporalPlanGraph,
    robots: Sequence[Robot],
    stops: Sequence[Sequence[float]],
    legs: Sequence[Sequence[Leg]],
    chain_of: Sequence[int],
    *,
    radius: float | None,
    tight: Sequence[bool],
) -> tuple[list[MissionPrecedence], list[tuple[float, float] | None]]:
    """The graph's precedences between legs (robot ``r`` of the graph is chain
    ``chain_of[r]`` of the mission), and for each strict one the arc lengths it ties (the
    end of the leader's move, the start of the follower's; None for a tight lag).

    Between two robots with ``tight[r]`` (legs = moves at full speed, no stands) a
    precedence that is not strict takes the tight lag for discs of ``radius``, and a robot
    following another into a cell drives on only once the other's move has ended (as
    :func:`_constraint_graph`). Every other precedence is strict: the follower reaches the
    start of its move only once the leader has reached the end of its own, whatever their
    motions (a run, a stand at a check, a reserved slower drive).
    """
    arcs = [cell_arcs(route) for route in graph.routes]
    out, anchors = [], []
    # Many precedences end or begin at one cell of a robot: per robot and cell the leg it
    # arrives at the cell on and the one it leaves it on (leg_of, vectorised), and the time on
    # that leg once.
    arriving, departing = [], []
    for r, at in enumerate(arcs):
        x = np.asarray(at, dtype=float)
        tol = 1e-9 * np.maximum(1.0, x)
        ends = np.asarray(stops[r], dtype=float)
        last = len(stops[r]) - 2
        arriving.append(np.clip(np.searchsorted(ends, x - tol, side="left") - 1, 0, last).tolist())
        departing.append(np.clip(np.searchsorted(ends, x + tol, side="right") - 1, 0, last).tolist())
    times_at: dict[tuple[int, int, bool], float] = {}

    def leg_at(r: int, cell: int, leaving: bool) -> int:
        return departing[r][cell] if leaving else arriving[r][cell]

    def time_at(r: int, cell: int, leaving: bool) -> float:
        key = (r, cell, leaving)
        if key not in times_at:
            times_at[key] = leg_time(legs[r][leg_at(r, cell, leaving)], arcs[r][cell], leaving=leaving)
        return times_at[key]

    for p in graph.precedences:
        a, b = p.before, p.after
        la = leg_at(a, p.before_move + 1, False)
        lb = leg_at(b, p.after_move, True)
        before, after = (chain_of[a], la), (chain_of[b], lb)
        if radius is not None and tight[a] and tight[b] and not p.strict:
            move_a = graph.routes[a][p.before_move : p.before_move + 2]
            move_b = graph.routes[b][p.after_move : p.after_move + 2]
            out.append(MissionPrecedence(before, after, tight_lag(move_a, robots[a].speed, move_b, robots[b].speed, radius, p.resource)))
            anchors.append(None)
            if p.resource == "cell" and p.after_move + 1 < len(legs[b]):
                out.append(MissionPrecedence(before, (chain_of[b], p.after_move + 1), legs[a][la].duration))
                anchors.append(None)
            continue
        reach = time_at(a, p.before_move + 1, False)
        start = time_at(b, p.after_move, True)
        out.append(MissionPrecedence(before, after, reach - start))
        anchors.append((arcs[a][p.before_move + 1], arcs[b][p.after_move]))
    return out, anchors
