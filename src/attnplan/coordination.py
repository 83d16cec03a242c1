"""Coordination-space geometry (the paper's view): point and edge tests, costs, paths <-> policies.

X = [0, l_1] x ... x [0, l_m]; a point is an attention obstacle when more than p robots are
strictly inside critical segments there. Planners reach the geometry only through this
module, so the same planner runs with the paper's box test of an edge or the exact one.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from .model import Policy, Problem

# Edges shorter than this (in lambda, the edge's own parameter) carry no conflict.
_LAMBDA_EPS = 1e-12


@dataclass(frozen=True)
class CoordinationSpace:
    """The coordination space of a problem, as flat arrays of its critical segments."""

    lengths: np.ndarray        # (m,)
    speeds: np.ndarray         # (m,)
    segment_robot: np.ndarray  # (T,) the robot of each critical segment
    segment_start: np.ndarray  # (T,)
    segment_end: np.ndarray    # (T,)
    operators: int

    @property
    def dimension(self) -> int:
        return len(self.lengths)

    @property
    def start(self) -> np.ndarray:
        return np.zeros(self.dimension)

    @property
    def goal(self) -> np.ndarray:
        return self.lengths.copy()


def coordination_space(problem: Problem) -> CoordinationSpace:
    """Build the coordination space of ``problem``."""
    robot, start, end = [], [], []
    for i, r in enumerate(problem.robots):
        for s, f in r.critical:
            robot.append(i)
            start.append(s)
            end.append(f)
    return CoordinationSpace(
        lengths=np.array([r.length for r in problem.robots], float),
        speeds=np.array([r.speed for r in problem.robots], float),
        segment_robot=np.array(robot, int),
        segment_start=np.array(start, float),
        segment_end=np.array(end, float),
        operators=problem.operators,
    )


def points_are_free(space: CoordinationSpace, points: np.ndarray) -> np.ndarray:
    """The paper's Algorithm 2 for many points at once, with its ``>= p`` read as ``> p``.

    ``points`` is (K, m); returns (K,) booleans. A robot at a segment's boundary needs no
    operator, so only positions strictly inside count.
    """
    points = np.atleast_2d(points)
    coords = points[:, space.segment_robot]  # (K, T)
    inside = (coords > space.segment_start) & (coords < space.segment_end)
    return inside.sum(axis=1) <= space.operators


def point_is_free(space: CoordinationSpace, point: np.ndarray) -> bool:
    """True when at most p robots are strictly inside critical segments at ``point``."""
    return bool(points_are_free(space, point)[0])


def edges_are_free_box(space: CoordinationSpace, origin: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """The paper's Algorithm 3 (the edge's bounding box against the segments), with ``> p``.

    Kept for comparison: it rejects edges that pass between obstacles. A robot counts
    once however many of its segments the box meets.
    """
    ends = np.atleast_2d(ends)
    lo = np.minimum(origin, ends)[:, space.segment_robot]
    hi = np.maximum(origin, ends)[:, space.segment_robot]
    meets = (np.maximum(lo, space.segment_start) < np.minimum(hi, space.segment_end)) | (
        (lo == hi) & (lo > space.segment_start) & (lo < space.segment_end)
    )
    robots = np.zeros((len(ends), space.dimension), bool)
    rows = np.nonzero(meets)
    robots[rows[0], space.segment_robot[rows[1]]] = True
    return robots.sum(axis=1) <= space.operators


def _lambda_intervals(space: CoordinationSpace, origin: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per edge and segment: the open lambda-interval during which the robot is inside."""
    x = origin[space.segment_robot]                   # (T,)
    d = ends[:, space.segment_robot] - x              # (K, T)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (space.segment_start - x) / d
        b = (space.segment_end - x) / d
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    still = d == 0
    inside_still = (x > space.segment_start) & (x < space.segment_end)
    lo = np.where(still, np.where(inside_still, 0.0, 1.0), lo)
    hi = np.where(still, np.where(inside_still, 1.0, 0.0), hi)
    return np.clip(lo, 0.0, 1.0), np.clip(hi, 0.0, 1.0)


def first_blocked(space: CoordinationSpace, origin: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Per edge, the first lambda in [0, 1] after which more than p robots are inside (1.0 if none).

    The exact edge test: along x + lambda (y - x) each robot is inside a union of
    lambda-intervals; the edge is free when no lambda is covered more than p times
    for a positive length.
    """
    ends = np.atleast_2d(ends)
    if len(space.segment_robot) <= space.operators:
        return np.ones(len(ends))
    lo, hi = _lambda_intervals(space, origin, ends)
    lo = np.where(hi - lo > _LAMBDA_EPS, lo, 2.0)  # drop empty intervals
    hi = np.where(hi - lo > _LAMBDA_EPS, hi, 2.0)
    # Coverage only rises at interval starts: test just after each start.
    starts = np.sort(lo, axis=1)                                          # (K, T)
    probe = starts[:, :, None]
    # An interval ending within rounding noise of the probe is a hand-over, not an overlap.
    covered = ((lo[:, None, :] <= probe) & (hi[:, None, :] > probe + _LAMBDA_EPS)).sum(axis=2)  # (K, T)
    blocked = (covered > space.operators) & (starts < 1.0)
    return np.where(blocked.any(axis=1), np.where(blocked, starts, 2.0).min(axis=1), 1.0)


def edges_are_free(space: CoordinationSpace, origin: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Exact edge test for the edges from ``origin`` to each row of ``ends``."""
    return first_blocked(space, origin, ends) >= 1.0


def edge_times(space: CoordinationSpace, origin: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Seconds to follow each edge: the slowest-needed robot at full speed (weighted L-inf)."""
    return (np.abs(np.atleast_2d(ends) - origin) / space.speeds).max(axis=1)


def edge_lengths(space: CoordinationSpace, origin: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Euclidean length of each edge (the paper's RRT* cost)."""
    return np.linalg.norm(np.atleast_2d(ends) - origin, axis=1)


def path_is_free(space: CoordinationSpace, path: np.ndarray) -> bool:
    """Every edge of ``path`` passes the exact edge test and is monotone."""
    path = np.asarray(path, float)
    if np.any(np.diff(path, axis=0) < -1e-12):
        return False
    return all(edges_are_free(space, path[k], path[k + 1 : k + 2])[0] for k in range(len(path) - 1))


def path_to_policies(space: CoordinationSpace, path: np.ndarray) -> tuple[Policy, ...]:
    """Follow a monotone path through X, each edge taking its edge time; one policy per robot."""
    path = np.asarray(path, float)
    steps = np.r_[0.0, np.cumsum([edge_times(space, path[k], path[k + 1 : k + 2])[0] for k in range(len(path) - 1)])]
    policies = []
    for i in range(space.dimension):
        points = [(float(steps[0]), float(path[0, i]))]
        for t, x in zip(steps[1:], path[1:, i], strict=True):
            if t > points[-1][0]:
                points.append((float(t), float(x)))
        # Snap the end exactly onto the trajectory's length, and drop idling at the goal.
        while len(points) > 1 and points[-2][1] >= space.lengths[i] - 1e-12:
            points.pop()
        points[-1] = (points[-1][0], float(space.lengths[i]))
        policies.append(Policy(tuple(points)))
    return tuple(policies)


def policies_to_path(policies: tuple[Policy, ...] | list[Policy]) -> np.ndarray:
    """The path through X that a set of policies traces (breakpoints at every robot's breakpoints)."""
    times = sorted({t for p in policies for t, _ in p.breakpoints})
    return np.array([[p.position(t) for p in policies] for t in times])


def attention_obstacles(space: CoordinationSpace, axes: tuple[int, ...] | None = None) -> list[np.ndarray]:
    """Attention obstacles projected on ``axes``: boxes where more than p of those robots are inside.

    Each box is an array (len(axes), 2) of [low, high] per axis; robots of ``axes`` not in
    the conflict span their whole trajectory.
    """
    axes = tuple(range(space.dimension)) if axes is None else tuple(axes)
    by_robot = {a: [(s, f) for r, s, f in zip(space.segment_robot, space.segment_start, space.segment_end) if r == a] for a in axes}
    boxes = []
    for group in itertools.combinations(axes, space.operators + 1):
        for choice in itertools.product(*(by_robot[a] for a in group)):
            box = np.array([[0.0, space.lengths[a]] for a in axes])
            for a, (s, f) in zip(group, choice, strict=True):
                box[axes.index(a)] = (s, f)
            boxes.append(box)
    return boxes
