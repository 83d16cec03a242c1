"""Stay start times -> policies and attention: the one place that turns a schedule into a plan."""

from __future__ import annotations

import bisect
import heapq
from collections.abc import Mapping, Sequence
from typing import Any

from ..model import Attention, Plan, PlanStatus, Policy, Problem, Robot

Starts = Sequence[Sequence[float]]


def policy_from_starts(robot: Robot, starts: Sequence[float]) -> Policy:
    """Drive at full speed, waiting just before a critical segment until its stay starts.

    Waiting happens at the segment's start s, which needs no operator (docs/glossary.md); the robot
    stands at each check in the segment for the time reserved for it.
    """
    v = robot.speed
    points: list[tuple[float, float]] = [(0.0, 0.0)]
    clock, position = 0.0, 0.0
    for (s, f), start in zip(robot.critical, starts, strict=True):
        arrival = clock + (s - position) / v
        if s > position:
            points.append((arrival, s))
        if start > arrival:
            points.append((start, s))
        clock, position = max(start, arrival), s
        for check in robot.checks:
            if s < check.position <= f:
                clock += (check.position - position) / v
                points.append((clock, check.position))
                clock, position = clock + check.supervision.reserve, check.position
                points.append((clock, position))
        if f > position:
            clock, position = clock + (f - position) / v, f
            points.append((clock, f))
    if robot.length > position:
        points.append((clock + (robot.length - position) / v, robot.length))
    return Policy(tuple(points))


def stays_from_starts(problem: Problem, starts: Starts) -> list[tuple[int, float, float]]:
    """(robot index, start, end) of every stay, robot by robot (from t = 0 for a robot that
    starts inside its first segment: it waits there watched)."""
    stays = []
    for i, (robot, row) in enumerate(zip(problem.robots, starts, strict=True)):
        for k, ((s, f), start) in enumerate(zip(robot.critical, row, strict=True)):
            stays.append((i, 0.0 if robot.inside_from_start(k) else start, start + (f - s) / robot.speed + robot.check_time((s, f))))
    return stays


def assign_operators(stays: Sequence[tuple[int, float, float]], operators: int) -> list[int]:
    """Name the operators of a capacity-feasible set of stays (interval-graph colouring).

    Processing stays by start time and reusing any operator free by then needs no more than
    the maximum number of overlapping stays, which is at most p when the schedule respects
    capacity. Only valid with no switch time.
    """
    order = sorted(range(len(stays)), key=lambda k: (stays[k][1], stays[k][2]))
    busy: list[tuple[float, int]] = []  # (end, operator): a heap of operators in use
    free = list(range(operators - 1, -1, -1))
    assigned = [0] * len(stays)
    for k in order:
        _, start, end = stays[k]
        # Touching stays share an operator: a hand-over at one instant is no conflict.
        while busy and busy[0][0] <= start + 1e-9 * max(1.0, abs(start)):
            free.append(heapq.heappop(busy)[1])
        if not free:
            raise ValueError("stays exceed the operator capacity")
        operator = free.pop()
        assigned[k] = operator
        heapq.heappush(busy, (end, operator))
    return assigned


def _time_at(times: list[float], positions: list[float], k: int, x: float) -> float:
    """When the policy is at ``x`` on the piece ending at breakpoint ``k``."""
    if k == 0:
        return times[0]
    if k == len(positions):
        return times[-1]
    return times[k - 1] + (times[k] - times[k - 1]) * (x - positions[k - 1]) / (positions[k] - positions[k - 1])


def stays_from_policies(problem: Problem, policies: Sequence[Policy]) -> list[tuple[int, float, float]]:
    """(robot index, start, end) of every stay of robots following ``policies``.

    A stay runs from the last instant at or before the segment's start to the first
    instant at or past its end, so a pause inside a segment lengthens it; a robot that
    starts inside its first segment is in it from t = 0, its wait at the start included.
    """
    stays = []
    for i, (robot, policy) in enumerate(zip(problem.robots, policies, strict=True)):
        times = [t for t, _ in policy.breakpoints]
        positions = [x for _, x in policy.breakpoints]
        for k, (s, f) in enumerate(robot.critical):
            enter = _time_at(times, positions, bisect.bisect_right(positions, s), s)  # last time at or before s
            if robot.inside_from_start(k):
                enter = times[0]
            leave = _time_at(times, positions, bisect.bisect_left(positions, f), f)  # first time at or past f
            stays.append((i, enter, leave))
    return stays


def plan_from_policies(
    problem: Problem,
    policies: Sequence[Policy],
    *,
    lower_bound: float,
    status: PlanStatus,
    solver: str,
    stats: Mapping[str, Any] | None = None,
    stays: Sequence[tuple[int, float, float]] | None = None,
    operator_of_stay: Sequence[int | tuple[int, ...]] | None = None,
) -> Plan:
    """Assemble a plan from policies; stays are derived from them unless given.

    Operators are named by :func:`assign_operators` unless ``operator_of_stay`` is given (an
    operator per stay, or a tuple of them for a stay that needs several).
    """
    stays = stays_from_policies(problem, policies) if stays is None else stays
    if operator_of_stay is None:
        operator_of_stay = assign_operators(stays, problem.operators)
    # A stay watched by several operators (a tuple of them) is one entry each.
    attention = tuple(
        sorted(
            (
                Attention(op, problem.robots[i].name, start, end)
                for (i, start, end), ops in zip(stays, operator_of_stay, strict=True)
                for op in (ops if isinstance(ops, tuple) else (ops,))
            ),
            key=lambda a: (a.start, a.operator),
        )
    )
    makespan = max((p.finish_time for p in policies), default=0.0)
    # A bound above the makespan (beyond rounding) is a bug: keep it so that check reports it.
    if abs(makespan - lower_bound) <= 1e-9 * max(1.0, makespan):
        status, lower_bound = "optimal", makespan
    return Plan(
        operators=problem.operators,
        switch_time=problem.switch_time,
        robots=problem.robots,
        policies=tuple(policies),
        attention=attention,
        makespan=makespan,
        lower_bound=lower_bound,
        status=status,
        solver=solver,
        stats=dict(stats or {}),
        robot_radius=problem.robot_radius,
        team=problem.team,
    )


def plan_from_starts(
    problem: Problem,
    starts: Starts,
    *,
    operator_of_stay: Sequence[int | tuple[int, ...]] | None = None,
    lower_bound: float,
    status: PlanStatus,
    solver: str,
    stats: Mapping[str, Any] | None = None,
) -> Plan:
    """Build the plan in which each robot's stays start at ``starts[i]``.

    ``operator_of_stay`` lists an operator per stay (in :func:`stays_from_starts` order);
    without it operators are named by :func:`assign_operators`.
    """
    policies = tuple(policy_from_starts(r, row) for r, row in zip(problem.robots, starts, strict=True))
    return plan_from_policies(
        problem,
        policies,
        lower_bound=lower_bound,
        status=status,
        solver=solver,
        stats=stats,
        stays=stays_from_starts(problem, starts),
        operator_of_stay=operator_of_stay,
    )
