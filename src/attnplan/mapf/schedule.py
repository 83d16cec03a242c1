"""Timing a temporal plan graph with operator attention: at most p robots inside critical
segments at once, every precedence of the graph kept (so the plan stays collision-free).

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

import time
from collections.abc import Sequence
from dataclasses import dataclass

from ..errors import NoPlanFoundError
from ..workspace.grid import step_length
from .tpg import TemporalPlanGraph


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
    """Departures of every move, the stays' times, and how many stay precedences were added."""

    departures: tuple[tuple[float, ...], ...]
    stays: tuple[tuple[int, float, float], ...]  # (robot, enter, leave)
    added: int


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
    routes = graph.routes
    index, duration = [], []
    for r, route in enumerate(routes):
        index.append(list(range(len(duration), len(duration) + len(route) - 1)))
        duration.extend(step_length(a, b) / speeds[r] for a, b in zip(route, route[1:]))
    n = len(duration)
    edges: list[list[tuple[int, float]]] = [[] for _ in range(n)]  # dep[to] >= dep[from] + lag
    for r, moves in enumerate(index):
        for a, b in zip(moves, moves[1:]):
            edges[a].append((b, duration[a]))
    for p in graph.precedences:
        a = index[p.before][p.before_move]
        edges[a].append((index[p.after][p.after_move], duration[a]))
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


def _longest_paths(edges: list[list[tuple[int, float]]], n: int) -> list[float]:
    """Earliest departures: longest paths from time 0 in the (acyclic) constraint graph."""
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
