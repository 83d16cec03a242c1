"""Where each robot is, and what it is doing, at any time of a plan.

The one place that turns policies into positions and states, so that the static figures,
the GIF and the HTML page agree. Robots with a grid path are placed on it (cell centres,
x right, y down); robots without one drive a straight lane: x = arc length, y = their index.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import Plan, Robot

MOVING, WAITING, SUPERVISED = "moving", "waiting", "supervised"


@dataclass(frozen=True)
class Interval:
    """Robot state ``state`` from ``start`` to ``end``."""

    start: float
    end: float
    state: str


@dataclass(frozen=True)
class Wait:
    """A robot standing still at arc length ``arc`` from ``start`` for ``duration``."""

    robot: int
    arc: float
    start: float
    duration: float


def has_paths(plan: Plan) -> bool:
    """True when every robot of the plan carries a grid path (a workspace plan)."""
    return bool(plan.robots) and all(r.path is not None for r in plan.robots)


def _path_arcs(path: tuple[tuple[int, int], ...]) -> tuple[np.ndarray, np.ndarray]:
    cells = np.asarray(path, dtype=float).reshape(-1, 2)
    steps = np.hypot(*np.diff(cells, axis=0).T) if len(cells) > 1 else np.zeros(0)
    return cells, np.concatenate([[0.0], np.cumsum(steps)])


def arcs_to_xy(robot: Robot, index: int, arcs: np.ndarray) -> np.ndarray:
    """Points (n, 2) at arc lengths ``arcs`` along ``robot``'s path, or along its lane."""
    arcs = np.asarray(arcs, dtype=float)
    if robot.path is None:
        return np.column_stack([arcs, np.full(arcs.shape, float(index))])
    cells, cumulative = _path_arcs(robot.path)
    if len(cells) == 1:
        return np.repeat(cells, len(arcs), axis=0)
    # Scale so the path's own length matches the robot's length (they agree up to rounding).
    scaled = arcs * (cumulative[-1] / robot.length) if robot.length > 0 else arcs
    return np.column_stack([np.interp(scaled, cumulative, cells[:, 0]), np.interp(scaled, cumulative, cells[:, 1])])


def arcs_at(plan: Plan, times: np.ndarray) -> np.ndarray:
    """Arc length of every robot at ``times``: array (robots, len(times))."""
    times = np.asarray(times, dtype=float)
    rows = []
    for policy in plan.policies:
        if policy.velocities is not None:  # pieces of constant acceleration: not straight
            rows.append(np.array([policy.position(float(t)) for t in times]))
            continue
        t, x = np.asarray(policy.breakpoints, dtype=float).T
        rows.append(np.interp(times, t, x))
    return np.array(rows).reshape(len(plan.policies), len(times))


def positions(plan: Plan, times: np.ndarray) -> np.ndarray:
    """Map position of every robot at ``times``: array (robots, len(times), 2)."""
    arcs = arcs_at(plan, times)
    return np.array([arcs_to_xy(r, i, arcs[i]) for i, r in enumerate(plan.robots)]).reshape(len(plan.robots), len(times), 2)


def waits(plan: Plan, *, minimum: float = 1e-6) -> list[Wait]:
    """Every stretch where a robot stands still before reaching its goal."""
    found = []
    for i, policy in enumerate(plan.policies):
        end = policy.breakpoints[-1][1]
        for (t0, x0), (t1, x1) in zip(policy.breakpoints, policy.breakpoints[1:]):
            if t1 - t0 > minimum and abs(x1 - x0) <= 1e-9 and x0 < end - 1e-9:
                found.append(Wait(i, x0, t0, t1 - t0))
    return found


def _merge(intervals: list[Interval]) -> list[Interval]:
    merged: list[Interval] = []
    for item in intervals:
        if item.end - item.start <= 1e-9:
            continue
        if merged and merged[-1].state == item.state and item.start - merged[-1].end <= 1e-9:
            merged[-1] = Interval(merged[-1].start, item.end, item.state)
        else:
            merged.append(item)
    return merged


def state_intervals(plan: Plan) -> list[list[Interval]]:
    """Per robot, its timeline as moving / waiting / supervised intervals up to its finish.

    Supervised wins over the other two: a robot crossing a critical segment (or held inside
    one) is what the operator sees.
    """
    timelines = []
    for index, (robot, policy) in enumerate(zip(plan.robots, plan.policies, strict=True)):
        finish = policy.finish_time
        cuts = {t for t, _ in policy.breakpoints if t <= finish}
        supervised = [(a.start, a.end) for a in plan.attention if a.robot == robot.name]
        for s, e in supervised:
            cuts.update((s, e))
        cuts = sorted(c for c in cuts if 0.0 <= c <= finish)
        pieces = []
        for t0, t1 in zip(cuts, cuts[1:]):
            middle = 0.5 * (t0 + t1)
            if any(s <= middle <= e for s, e in supervised):
                state = SUPERVISED
            else:
                x0, x1 = policy.position(t0), policy.position(t1)
                state = MOVING if x1 - x0 > 1e-9 else WAITING
            pieces.append(Interval(t0, t1, state))
        timelines.append(_merge(pieces))
    return timelines



def speeds_at(plan: Plan, times: np.ndarray) -> np.ndarray:
    """Speed of every robot at ``times``: array (robots, len(times))."""
    return np.array([[policy.speed(float(t)) for t in times] for policy in plan.policies]).reshape(len(plan.policies), len(times))
