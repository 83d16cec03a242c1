"""Time-optimal motion of one robot with acceleration limits: the free run from rest to rest
(a trapezoid or a triangle) and when it reaches a point. Used by the scheduling view (the
free runs' bound) and by the planning core's chains of robots with limits (scheduling/mission.py)."""

from __future__ import annotations

import math
from collections.abc import Sequence

from ..model import Policy, Robot


def free_run(length: float, speed: float, acceleration: float, deceleration: float) -> list[tuple[float, float, float]]:
    """The time-optimal motion over ``length`` from rest to rest: (t, x, v) breakpoints of a
    trapezoid (accelerate, cruise, brake) or, when there is no room to reach ``speed``, a triangle."""
    if length <= 0:
        return [(0.0, 0.0, 0.0)]
    up, down = speed * speed / (2 * acceleration), speed * speed / (2 * deceleration)
    if up + down <= length:
        t1 = speed / acceleration
        t2 = t1 + (length - up - down) / speed
        points = [(0.0, 0.0, 0.0), (t1, up, speed)]
        if t2 > t1:
            points.append((t2, length - down, speed))
        points.append((t2 + speed / deceleration, length, 0.0))
        return points
    peak = math.sqrt(2 * length * acceleration * deceleration / (acceleration + deceleration))
    t1 = peak / acceleration
    return [(0.0, 0.0, 0.0), (t1, peak * peak / (2 * acceleration), peak), (t1 + peak / deceleration, length, 0.0)]


def time_at(points: Sequence[tuple[float, float, float]], position: float) -> float:
    """The first time a run (``free_run`` breakpoints) reaches ``position``."""
    return Policy(tuple((t, x) for t, x, _ in points), tuple(v for _, _, v in points)).arrival(position)


def limits(robot: Robot) -> tuple[float, float]:
    """(acceleration, deceleration) of a robot with limits."""
    assert robot.acceleration is not None
    return robot.acceleration, robot.braking or robot.acceleration
