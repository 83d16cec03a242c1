"""The temporal plan graph (action dependency graph; Hoenig et al., RA-L 2019) of a MAPF solution.

A discrete solution says, step by step, which cell each robot is in. What keeps it free of
collisions is not its timing but the order in which robots use each *resource*: a cell, and
for 8-connected moves the 2x2 block a diagonal move sweeps through. A robot holds the cell it
is in, and while it moves it holds both cells and the block of a diagonal move. If, for every
resource, each robot acquires it only after the robot that used it before has released it, no
two robots ever hold one resource at once; then discs of radius sqrt(2)/4 never come closer
than 2r (two robots in cells that differ are at least one cell apart at rest, and moves
between neighbouring cells that share no resource stay at least sqrt(2)/2 apart), whatever
the speeds and delays. Those orders are the graph's precedences; any timing that respects
them is collision-free, which is what both the scheduler and the controller need.
"""

from __future__ import annotations

import functools
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

from ..errors import InfeasibleError
from ..model import Cell
from ..workspace.grid import step_length

Resource = tuple  # ("cell", x, y) or ("block", x, y): the 2x2 block with top-left cell (x, y)


@dataclass(frozen=True)
class Precedence:
    """Move ``after_move`` of robot ``after`` may start only once move ``before_move`` of
    robot ``before`` has ended (its robot has arrived at the move's target cell)."""

    before: int
    before_move: int
    after: int
    after_move: int
    resource: str = "cell"  # what they share: "cell", or "block" (a diagonal move's 2x2 block)
    strict: bool = False  # keeps the strict lag even when timing with tight lags


@dataclass(frozen=True)
class TemporalPlanGraph:
    """Routes without waits, the discrete step of every move, and the cross-robot precedences."""

    routes: tuple[tuple[Cell, ...], ...]
    steps: tuple[tuple[int, ...], ...]
    precedences: tuple[Precedence, ...]

    def predecessors(self) -> list[list[list[tuple[int, int]]]]:
        """For each robot and move, the (robot, move) pairs that must have ended before it starts."""
        out = [[[] for _ in range(len(route) - 1)] for route in self.routes]
        for p in self.precedences:
            out[p.after][p.after_move].append((p.before, p.before_move))
        return out


def _held(a: Cell, b: Cell) -> list[Resource]:
    """The resources a move from ``a`` to ``b`` holds besides the two cells."""
    if a[0] != b[0] and a[1] != b[1]:
        return [("block", min(a[0], b[0]), min(a[1], b[1]))]
    return []


def temporal_plan_graph(paths: Sequence[Sequence[Cell]]) -> TemporalPlanGraph:
    """The temporal plan graph of synchronous discrete paths (one cell per step per robot).

    Raises
    ------
    InfeasibleError
        When the paths share a resource at one step (a conflict), or when the order of uses
        is cyclic (robots rotating into each other's cells at one step): no timing exists.
    """
    routes, steps = [], []
    # uses[resource] = [(step acquired, step released, robot, move acquiring, move releasing)]
    uses: dict[Resource, list[tuple[int, int, int, int, int]]] = defaultdict(list)
    for robot, path in enumerate(paths):
        route, moved = [tuple(path[0])], []
        for step in range(1, len(path)):
            if tuple(path[step]) != route[-1]:
                route.append(tuple(path[step]))
                moved.append(step - 1)  # the move happens between step - 1 and step
        routes.append(tuple(route))
        steps.append(tuple(moved))
        # A cell is held from the start of the move into it (or from t = 0) to the end of the
        # move out of it (or forever, at the goal).
        for k, cell in enumerate(route):
            acquire_step, acquire_move = (moved[k - 1], k - 1) if k else (-1, -1)
            release_step, release_move = (moved[k], k) if k < len(moved) else (1 << 60, -1)
            uses[("cell", *cell)].append((acquire_step, release_step, robot, acquire_move, release_move))
        for k in range(len(moved)):
            for resource in _held(route[k], route[k + 1]):
                uses[resource].append((moved[k], moved[k], robot, k, k))

    precedences = []
    for resource, held in uses.items():
        held.sort()
        for (a0, a1, i, _, release), (b0, b1, j, acquire, _) in zip(held, held[1:]):
            # Following (j enters the cell i leaves at the same step) is fine: b0 == a1.
            if b0 < a1 or (b0 == a1 and resource[0] == "block"):
                raise InfeasibleError(f"robots {i} and {j} use {resource[0]} {list(resource[1:])} at step {b0} at once")
            if i != j:
                precedences.append(Precedence(i, release, j, acquire, resource[0]))
        # With tight lags only consecutive users may overlap, if each also waits until the
        # user two before it has left (then acquisitions are ordered, so all earlier ones have).
        for (_, _, i, _, release), (_, _, j, acquire, _) in zip(held, held[2:]):
            if i != j:
                precedences.append(Precedence(i, release, j, acquire, resource[0], strict=True))
    graph = TemporalPlanGraph(tuple(routes), tuple(steps), tuple(precedences))
    _require_acyclic(graph)
    return graph


def _require_acyclic(graph: TemporalPlanGraph) -> None:
    """Kahn's algorithm over moves: each robot's moves in order, plus the precedences."""
    predecessors = graph.predecessors()
    indegree = {(r, m): len(predecessors[r][m]) + (1 if m else 0) for r, route in enumerate(graph.routes) for m in range(len(route) - 1)}
    followers = defaultdict(list)
    for r, moves in enumerate(predecessors):
        for m, before in enumerate(moves):
            for b in before:
                followers[b].append((r, m))
    ready = [move for move, d in indegree.items() if d == 0]
    seen = 0
    while ready:
        r, m = ready.pop()
        seen += 1
        nexts = followers[(r, m)] + ([(r, m + 1)] if m + 2 < len(graph.routes[r]) else [])
        for n in nexts:
            indegree[n] -= 1
            if indegree[n] == 0:
                ready.append(n)
    if seen < len(indegree):
        stuck = sorted({r for (r, m), d in indegree.items() if d > 0})
        raise InfeasibleError(f"the order of cell uses is cyclic (robots {stuck[:10]} rotate into each other's cells)")


def tight_lag(
    before: tuple[Cell, Cell], before_speed: float, after: tuple[Cell, Cell], after_speed: float, radius: float, resource: str = "cell"
) -> float:
    """How long after move ``before`` starts move ``after`` may start, both at full speed,
    so that the two discs stay 2r apart; at most the duration of ``before`` (the strict lag).

    A precedence protects one resource the two moves share, and only while both hold it can
    they come closer than the resource argument allows (every other pair of held resources
    is disjoint). A cell is held by the first robot until its move out of it ends and by the
    second from the start of its move into it; a block by each robot during its move. In
    that window the first robot drives its move at full speed from its departure, and the
    second its own, then waits in the cell until the first robot's move has ended (the
    scheduler adds that precedence). Such a lag survives waits added before any move, but
    not slower driving: execution keeps the strict order.
    """
    key = (
        (before[0][0] - after[0][0], before[0][1] - after[0][1]),
        (before[1][0] - after[0][0], before[1][1] - after[0][1]),
        (after[1][0] - after[0][0], after[1][1] - after[0][1]),
    )
    first, second = step_length(*before) / before_speed, step_length(*after) / after_speed
    return _tight_lag(key, first, second, radius, resource == "block")


@functools.lru_cache(maxsize=4096)
def _tight_lag(key, first: float, second: float, radius: float, block: bool) -> float:
    (ux, uy), (wx, wy), (yx, yy) = key
    # Touching is allowed (the checker's rule); only rounding below 2r is tolerated here.
    need = 2.0 * radius * (1.0 - 1e-12)

    def closest(lag: float) -> float:
        start, stop = (max(0.0, lag), min(first, lag + second)) if block else (lag, first)
        if stop <= start:
            return math.inf
        # Relative position (first robot minus second) is linear between these instants.
        times = sorted({start, stop} | {t for t in (first, lag + second) if start < t < stop})

        def rel(t: float) -> tuple[float, float]:
            a = min(max(t / first, 0.0), 1.0) if first > 0 else 1.0
            b = min(max((t - lag) / second, 0.0), 1.0) if second > 0 else 1.0
            return ux + a * (wx - ux) - b * yx, uy + a * (wy - uy) - b * yy

        best = math.inf
        for t0, t1 in zip(times, times[1:]):
            (px, py), (qx, qy) = rel(t0), rel(t1)
            dx, dy = qx - px, qy - py
            span = dx * dx + dy * dy
            s = min(max(-(px * dx + py * dy) / span, 0.0), 1.0) if span > 0 else 0.0
            best = min(best, math.hypot(px + s * dx, py + s * dy))
        return best

    if closest(0.0) >= need:
        return 0.0
    # Scan down from the strict lag (always safe) to the first unsafe lag, then bisect.
    safe, probes = first, 32
    for k in range(probes - 1, -1, -1):
        lag = first * k / probes
        if closest(lag) < need:
            break
        safe = lag
    unsafe = lag
    for _ in range(40):
        mid = (safe + unsafe) / 2
        if closest(mid) >= need:
            safe = mid
        else:
            unsafe = mid
    return safe


def policy_breakpoints(route: Sequence[Cell], departures: Sequence[float], speed: float) -> tuple[tuple[float, float], ...]:
    """(time, arc length) breakpoints of a robot that leaves its k-th route cell at
    ``departures[k]`` and drives each move at full speed, waiting in cells in between."""
    points = [(0.0, 0.0)]
    at = 0.0
    for k, start in enumerate(departures):
        if start > points[-1][0]:
            points.append((start, at))
        at += step_length(route[k], route[k + 1])
        points.append((start + step_length(route[k], route[k + 1]) / speed, at))
    return tuple(points)



def _arcs(path: Sequence[Cell], length: float) -> list[float]:
    """Arc length at each cell centre of ``path``, scaled onto the robot's length."""
    at = [0.0]
    for a, b in zip(path, path[1:]):
        at.append(at[-1] + step_length(a, b))
    return [a * length / at[-1] for a in at] if at[-1] > 0 else at


def _first_time_at_least(points, x: float) -> float:
    """inf{t : sigma(t) >= x} of a monotone piecewise-linear policy."""
    for k, (t, s) in enumerate(points):
        if s >= x - 1e-9 * max(1.0, abs(x)):
            if k == 0:
                return t
            ta, sa = points[k - 1]
            return ta + (t - ta) * (x - sa) / (s - sa) if s > sa else t
    return math.inf


def move_order(plan) -> dict[tuple[int, int], list[tuple[int, int]]]:
    """What an executed plan must keep: per (robot, move), the (robot, move) pairs that must
    have ended before it starts. Robots without a path have no moves.

    The order of resource uses is read from the plan's own timing (who is in each cell, and
    in each diagonal block, first), and the operators' order from its attention list (each
    operator's next stay enters only after the previous one has left): any execution that
    keeps both is collision-free and can always get an operator, whatever the delays.
    """
    uses: dict[Resource, list[tuple[float, float, int, int, int]]] = defaultdict(list)
    arcs: dict[int, list[float]] = {}
    for r, (robot, policy) in enumerate(zip(plan.robots, plan.policies)):
        if not robot.path:
            continue
        path = [tuple(c) for c in robot.path]
        at = arcs[r] = _arcs(path, robot.length)
        points = policy.breakpoints
        depart = [policy.departure(a) for a in at[:-1]]
        arrive = [_first_time_at_least(points, a) for a in at[1:]]
        for k, cell in enumerate(path):
            acquire, acquire_move = (depart[k - 1], k - 1) if k else (-math.inf, -1)
            release, release_move = (arrive[k], k) if k < len(path) - 1 else (math.inf, -1)
            uses[("cell", *cell)].append((acquire, release, r, acquire_move, release_move))
        for k in range(len(path) - 1):
            for resource in _held(path[k], path[k + 1]):
                uses[resource].append((depart[k], arrive[k], r, k, k))
    before: dict[tuple[int, int], list[tuple[int, int]]] = defaultdict(list)
    for held in uses.values():
        held.sort()
        for (_, _, i, _, release), (_, _, j, acquire, _) in zip(held, held[1:]):
            if i != j and release >= 0 and acquire >= 0:
                before[(j, acquire)].append((i, release))
    # The operators' order: the move in which each stay begins waits for the move in which
    # the operator's previous stay ends.
    index = {robot.name: r for r, robot in enumerate(plan.robots)}
    by_operator: dict[int, list] = defaultdict(list)
    for a in plan.attention:
        by_operator[a.operator].append(a)
    for entries in by_operator.values():
        entries.sort(key=lambda a: a.start)
        for a, b in zip(entries, entries[1:]):
            i, j = index.get(a.robot), index.get(b.robot)
            if i is None or j is None or i == j or i not in arcs or j not in arcs:
                continue
            leave = _move_at(arcs[i], _segment_of(plan, i, a)[1], leaving=True)
            enter = _move_at(arcs[j], _segment_of(plan, j, b)[0], leaving=False)
            if leave is not None and enter is not None:
                before[(j, enter)].append((i, leave))
    return dict(before)


def _segment_of(plan, r: int, entry) -> tuple[float, float]:
    """The critical segment of robot ``r`` whose stay the attention entry covers."""
    robot = plan.robots[r]
    return min(robot.critical, key=lambda seg: abs(plan.policies[r].departure(seg[0]) - entry.start))


def _move_at(at: list[float], x: float, *, leaving: bool) -> int | None:
    """The move during which arc length ``x`` is passed (entering: at or after the move's
    start cell; leaving: up to and including its end cell)."""
    for k in range(len(at) - 1):
        if (at[k] < x <= at[k + 1]) if leaving else (at[k] <= x < at[k + 1]):
            return k
    return None
