"""Coordination-space geometry (the paper's view): point and edge tests, costs, paths <-> policies.

X = [0, l_1] x ... x [0, l_m]; a point is an attention obstacle when more than p robots are
strictly inside critical segments there. Planners reach the geometry only through this
module, so the same planner runs with the paper's box test of an edge or the exact one.

With named operators (skills, segments needing several of them) "more than p" becomes a
matching: the robots inside must get distinct operators able to watch them, ``count`` per
segment. Every critical segment has a *kind* (the set of operators able to watch it) and a
*weight* (its count); by Hall's theorem the robots inside are matchable iff, for every set S
of kinds, the weight inside of kinds in S is at most the number of operators able to watch
some kind in S (``kind_capacity[S]``, S a bit mask over the kinds). Identical operators are
one kind of weight 1 and capacity p: the plain count. The test holds at each instant only;
an operator who must watch a whole stay, shifts and switch times are the re-timing's job
(``scheduling/rrt.py``).

Robots that share a map (a problem with ``robot_radius``, robots with paths) add the
coordination space's original obstacles: points where two robots' discs overlap. They are
kept as *patches*, one per pair of path segments (of two robots) that come within 2r of each
other; on a patch both positions are linear in the coordinates, so the point test is a
distance and the edge test a quadratic in the edge's parameter.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .errors import InputError
from .model import Policy, Problem

# Edges shorter than this (in lambda, the edge's own parameter) carry no conflict.
_LAMBDA_EPS = 1e-12

# Kinds of critical segments (distinct sets of operators able to watch them) the Hall test
# handles: it looks at every set of kinds, 2^K of them.
MAX_KINDS = 12


@dataclass(frozen=True)
class CollisionPatches:
    """Pairs of path segments of two robots that come within 2r: robot ``a`` on arc lengths
    [a_lo, a_hi] is at a_at + (x_a - a_lo) * a_dir, robot ``b`` likewise; they collide where
    the two points are closer than ``limit`` (2r, less a rounding margin)."""

    a: np.ndarray       # (Q,) robot index
    a_lo: np.ndarray    # (Q,)
    a_hi: np.ndarray    # (Q,)
    a_at: np.ndarray    # (Q, 2) position at a_lo
    a_dir: np.ndarray   # (Q, 2) change of position per unit of arc length
    b: np.ndarray
    b_lo: np.ndarray
    b_hi: np.ndarray
    b_at: np.ndarray
    b_dir: np.ndarray
    limit: float


@dataclass(frozen=True)
class CoordinationSpace:
    """The coordination space of a problem, as flat arrays of its critical segments (and of
    its collision patches when robots share a map)."""

    lengths: np.ndarray        # (m,)
    speeds: np.ndarray         # (m,)
    segment_robot: np.ndarray  # (T,) the robot of each critical segment
    segment_start: np.ndarray  # (T,)
    segment_end: np.ndarray    # (T,)
    operators: int
    collisions: CollisionPatches | None = None
    # The matching test (module docstring); None: p identical operators (one kind, weight 1).
    segment_kind: np.ndarray | None = None    # (T,) int: the kind of each segment
    segment_weight: np.ndarray | None = None  # (T,) int: operators it needs at once
    kind_capacity: np.ndarray | None = None   # (2^K,) int: operators able to watch a kind of each set

    def __post_init__(self) -> None:
        count = len(self.segment_robot)
        if self.segment_kind is None:
            object.__setattr__(self, "segment_kind", np.zeros(count, np.int64))
        if self.segment_weight is None:
            object.__setattr__(self, "segment_weight", np.ones(count, np.int64))
        if self.kind_capacity is None:
            object.__setattr__(self, "kind_capacity", np.array([0, self.operators], np.int64))

    @property
    def dimension(self) -> int:
        return len(self.lengths)

    @property
    def kinds(self) -> int:
        """K, the number of kinds of critical segments."""
        return len(self.kind_capacity).bit_length() - 1

    @cached_property
    def subset_weights(self) -> np.ndarray:
        """(T, 2^K): segment t's weight where its kind is in the set of kinds S, else 0."""
        sets = np.arange(len(self.kind_capacity))
        return np.where((sets[None, :] >> self.segment_kind[:, None]) & 1, self.segment_weight[:, None], 0).astype(np.int64)

    @cached_property
    def never_blocked(self) -> bool:
        """Whether the operators can watch every critical segment at once (then nothing is an obstacle)."""
        return bool((self.subset_weights.sum(axis=0) <= self.kind_capacity).all())

    @property
    def start(self) -> np.ndarray:
        return np.zeros(self.dimension)

    @property
    def goal(self) -> np.ndarray:
        return self.lengths.copy()


def coordination_space(problem: Problem) -> CoordinationSpace:
    """Build the coordination space of ``problem``.

    Raises
    ------
    InputError
        When the critical segments come in more than ``MAX_KINDS`` kinds (sets of operators
        able to watch them).
    """
    robot, start, end = [], [], []
    for i, r in enumerate(problem.robots):
        for s, f in r.critical:
            robot.append(i)
            start.append(s)
            end.append(f)
    kind, weight, capacity = segment_kinds(problem)
    return CoordinationSpace(
        lengths=np.array([r.length for r in problem.robots], float),
        speeds=np.array([r.speed for r in problem.robots], float),
        segment_robot=np.array(robot, np.int64),
        segment_start=np.array(start, float),
        segment_end=np.array(end, float),
        operators=problem.operators,
        collisions=None if problem.robot_radius is None else collision_patches(problem.robots, problem.robot_radius),
        segment_kind=kind,
        segment_weight=weight,
        kind_capacity=capacity,
    )


def segment_kinds(problem: Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per critical segment (robot by robot) its kind and weight, and the capacity of every
    set of kinds: how many operators can watch some kind in it (bit k of the index: kind k).

    Without a team every operator may watch every segment (the checker ignores skills
    then), so there is one kind.
    """
    everyone = (1 << problem.operators) - 1
    kinds: dict[int, int] = {}  # operators able to watch (a bit mask) -> kind
    kind, weight = [], []
    for robot in problem.robots:
        for k in range(len(robot.critical)):
            if problem.team:
                skills = robot.skills_for(k)
                able = sum(1 << o for o, op in enumerate(problem.team) if op.can_watch(skills))
            else:
                able = everyone
            kind.append(kinds.setdefault(able, len(kinds)))
            weight.append(robot.need(k).operators)
    masks = list(kinds) or [everyone]
    if len(masks) > MAX_KINDS:
        raise InputError(
            f"the coordination space has {len(masks)} kinds of critical segments (sets of operators able to "
            f"watch them); its matching test handles at most {MAX_KINDS}: use exact or greedy"
        )
    union = [0] * (1 << len(masks))
    capacity = np.zeros(1 << len(masks), np.int64)
    for subset in range(1, 1 << len(masks)):
        low = subset & -subset
        union[subset] = union[subset ^ low] | masks[low.bit_length() - 1]
        capacity[subset] = union[subset].bit_count()
    return np.array(kind, np.int64), np.array(weight, np.int64), capacity


def _matchable(space: CoordinationSpace, inside: np.ndarray) -> np.ndarray:
    """Hall's test over the last axis of ``inside`` (booleans per segment): whether the robots
    inside those segments can be given distinct able operators, as many as each needs."""
    load = inside.astype(np.int64) @ space.subset_weights  # (..., 2^K): weight inside per set of kinds
    return (load <= space.kind_capacity).all(axis=-1)


def _path_pieces(robot) -> list[tuple[float, float, np.ndarray, np.ndarray]]:
    """(arc from, arc to, position at from, direction per unit arc) for each step of a path
    (one piece of no length for a robot standing still)."""
    cells = np.asarray(robot.path, float)
    if len(cells) == 1:
        return [(0.0, robot.length, cells[0], np.zeros(2))]
    steps = np.hypot(*np.diff(cells, axis=0).T)
    scale = robot.length / steps.sum() if steps.sum() > 0 else 1.0  # onto the robot's length
    at = np.r_[0.0, np.cumsum(steps)] * scale
    return [(at[k], at[k + 1], cells[k], (cells[k + 1] - cells[k]) / (at[k + 1] - at[k])) for k in range(len(steps))]


def collision_patches(robots, radius: float) -> CollisionPatches:
    """The collision patches of robots with paths (robots without one have no body)."""
    pieces = [(i, _path_pieces(r)) for i, r in enumerate(robots) if r.path]
    rows = []
    for (i, mine), (j, theirs) in itertools.combinations(pieces, 2):
        for a_lo, a_hi, a_at, a_dir in mine:
            a_end = a_at + (a_hi - a_lo) * a_dir
            for b_lo, b_hi, b_at, b_dir in theirs:
                b_end = b_at + (b_hi - b_lo) * b_dir
                if _segments_distance(a_at, a_end, b_at, b_end) < 2 * radius:
                    rows.append((i, a_lo, a_hi, a_at, a_dir, j, b_lo, b_hi, b_at, b_dir))
    if not rows:
        empty = np.zeros(0)
        return CollisionPatches(np.zeros(0, int), empty, empty, np.zeros((0, 2)), np.zeros((0, 2)),
                                np.zeros(0, int), empty, empty, np.zeros((0, 2)), np.zeros((0, 2)), 2 * radius)
    cols = list(zip(*rows))
    return CollisionPatches(
        np.array(cols[0], int), np.array(cols[1]), np.array(cols[2]), np.array(cols[3]), np.array(cols[4]),
        np.array(cols[5], int), np.array(cols[6]), np.array(cols[7]), np.array(cols[8]), np.array(cols[9]),
        2 * radius * (1 - 1e-9),
    )


def _segments_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """The smallest distance between two line segments in the plane."""
    def to_segment(x, a, b):
        d = b - a
        n = float(d @ d)
        w = 0.0 if n == 0 else min(1.0, max(0.0, float((x - a) @ d) / n))
        return float(np.hypot(*(x - (a + w * d))))

    cross = lambda u, v: u[0] * v[1] - u[1] * v[0]  # noqa: E731
    r, t = p1 - p0, q1 - q0
    denominator = cross(r, t)
    if denominator != 0:
        u, v = cross(q0 - p0, t) / denominator, cross(q0 - p0, r) / denominator
        if 0 <= u <= 1 and 0 <= v <= 1:
            return 0.0  # they cross
    return min(to_segment(p0, q0, q1), to_segment(p1, q0, q1), to_segment(q0, p0, p1), to_segment(q1, p0, p1))


def points_collide(space: CoordinationSpace, points: np.ndarray) -> np.ndarray:
    """(K,) booleans: whether two robots' discs overlap at each point of X."""
    points = np.atleast_2d(points)
    c = space.collisions
    if c is None or not len(c.a):
        return np.zeros(len(points), bool)
    xa, xb = points[:, c.a], points[:, c.b]                                   # (K, Q)
    on = (xa >= c.a_lo) & (xa <= c.a_hi) & (xb >= c.b_lo) & (xb <= c.b_hi)
    pa = c.a_at + (xa - c.a_lo)[:, :, None] * c.a_dir                        # (K, Q, 2)
    pb = c.b_at + (xb - c.b_lo)[:, :, None] * c.b_dir
    close = np.hypot(*(pa - pb).transpose(2, 0, 1)) < c.limit
    return (on & close).any(axis=1)


def first_collision(space: CoordinationSpace, origin: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Per edge from ``origin``, the first lambda in [0, 1] after which two discs overlap for a
    positive stretch (1.0 if never): on each patch the squared distance is a quadratic."""
    ends = np.atleast_2d(ends)
    c = space.collisions
    if c is None or not len(c.a):
        return np.ones(len(ends))
    out = np.ones(len(ends))
    for k, end in enumerate(ends):
        lo_a, hi_a = _on_range(origin[c.a], end[c.a], c.a_lo, c.a_hi)
        lo_b, hi_b = _on_range(origin[c.b], end[c.b], c.b_lo, c.b_hi)
        lo, hi = np.maximum(lo_a, lo_b), np.minimum(hi_a, hi_b)
        d0 = c.a_at + (origin[c.a] - c.a_lo)[:, None] * c.a_dir - c.b_at - (origin[c.b] - c.b_lo)[:, None] * c.b_dir
        d1 = (end[c.a] - origin[c.a])[:, None] * c.a_dir - (end[c.b] - origin[c.b])[:, None] * c.b_dir
        qa, qb, qc = (d1 * d1).sum(1), 2 * (d0 * d1).sum(1), (d0 * d0).sum(1) - c.limit ** 2
        with np.errstate(divide="ignore", invalid="ignore"):
            disc = qb * qb - 4 * qa * qc
            root = np.sqrt(np.maximum(disc, 0.0))
            r0 = np.where(qa > 0, (-qb - root) / (2 * qa), np.where(qc < 0, -np.inf, np.inf))
            r1 = np.where(qa > 0, (-qb + root) / (2 * qa), np.where(qc < 0, np.inf, -np.inf))
        r0 = np.where((qa > 0) & (disc <= 0), np.inf, r0)
        start, stop = np.maximum(lo, r0), np.minimum(hi, r1)
        hit = stop - start > _LAMBDA_EPS
        if hit.any():
            out[k] = float(start[hit].min())
    return out


def _on_range(x: np.ndarray, y: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lambda-range in [0, 1] where x + lambda (y - x) lies in [lo, hi] (empty: lo > hi)."""
    d = y - x
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (lo - x) / d, (hi - x) / d
    inside = (x >= lo) & (x <= hi)
    first = np.where(d == 0, np.where(inside, 0.0, 2.0), np.minimum(a, b))
    last = np.where(d == 0, np.where(inside, 1.0, -1.0), np.maximum(a, b))
    return np.clip(first, 0.0, 1.0), np.clip(last, -1.0, 1.0)


def points_are_free(space: CoordinationSpace, points: np.ndarray) -> np.ndarray:
    """The paper's Algorithm 2 for many points at once, with its ``>= p`` read as ``> p``
    (with named operators: the robots inside are matchable to operators able to watch them).

    ``points`` is (K, m); returns (K,) booleans. A robot at a segment's boundary needs no
    operator, so only positions strictly inside count.
    """
    points = np.atleast_2d(points)
    coords = points[:, space.segment_robot]  # (K, T)
    inside = (coords > space.segment_start) & (coords < space.segment_end)
    return _matchable(space, inside) & ~points_collide(space, points)


def point_is_free(space: CoordinationSpace, point: np.ndarray) -> bool:
    """True when the operators can watch the robots strictly inside critical segments at
    ``point`` (identical operators: at most p of them)."""
    return bool(points_are_free(space, point)[0])


def edges_are_free_box(space: CoordinationSpace, origin: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """The paper's Algorithm 3 (the edge's bounding box against the segments), with ``> p``.

    Kept for comparison: it rejects edges that pass between obstacles. A robot counts
    once however many of its segments the box meets. With kinds: the box is free when no
    point of it is an obstacle, i.e. for every set S of kinds, each robot's heaviest segment
    of a kind in S that the box meets, summed over robots, fits ``kind_capacity[S]``.
    """
    ends = np.atleast_2d(ends)
    lo = np.minimum(origin, ends)[:, space.segment_robot]
    hi = np.maximum(origin, ends)[:, space.segment_robot]
    meets = (np.maximum(lo, space.segment_start) < np.minimum(hi, space.segment_end)) | (
        (lo == hi) & (lo > space.segment_start) & (lo < space.segment_end)
    )
    free = np.ones(len(ends), bool)
    for subset in range(1, len(space.kind_capacity)):
        of_subset = meets & ((subset >> space.segment_kind) & 1).astype(bool)
        if not of_subset.any():
            continue
        weight = np.where(of_subset, space.segment_weight, 0)
        heaviest = np.zeros((len(ends), space.dimension), np.int64)
        np.maximum.at(heaviest, (slice(None), space.segment_robot), weight)
        free &= heaviest.sum(axis=1) <= space.kind_capacity[subset]
    return free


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
    """Per edge, the first lambda in [0, 1] after which the robots inside are not matchable
    (identical operators: more than p are inside; 1.0 if never).

    The exact edge test: along x + lambda (y - x) each robot is inside a union of
    lambda-intervals; the edge is free when no lambda is covered by an unmatchable set of
    them (more than p, for identical operators) for a positive length.
    """
    ends = np.atleast_2d(ends)
    if space.never_blocked:
        return np.ones(len(ends))
    lo, hi = _lambda_intervals(space, origin, ends)
    lo = np.where(hi - lo > _LAMBDA_EPS, lo, 2.0)  # drop empty intervals
    hi = np.where(hi - lo > _LAMBDA_EPS, hi, 2.0)
    # Coverage only rises at interval starts: test just after each start.
    starts = np.sort(lo, axis=1)                                          # (K, T)
    probe = starts[:, :, None]
    # An interval ending within rounding noise of the probe is a hand-over, not an overlap.
    covered = (lo[:, None, :] <= probe) & (hi[:, None, :] > probe + _LAMBDA_EPS)  # (K, T probes, T)
    blocked = ~_matchable(space, covered) & (starts < 1.0)
    return np.where(blocked.any(axis=1), np.where(blocked, starts, 2.0).min(axis=1), 1.0)


def edges_are_free(space: CoordinationSpace, origin: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Exact edge test for the edges from ``origin`` to each row of ``ends`` (attention, and
    collisions when robots share a map)."""
    return (first_blocked(space, origin, ends) >= 1.0) & (first_collision(space, origin, ends) >= 1.0)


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
    """Attention obstacles projected on ``axes`` (the other robots outside their segments):
    boxes where those robots inside are not matchable (identical operators: more than p).

    Each box is an array (len(axes), 2) of [low, high] per axis; robots of ``axes`` not in
    the conflict span their whole trajectory. Only minimal conflicts make boxes (every
    robot of one is needed), so with identical operators they are the groups of p + 1.
    """
    axes = tuple(range(space.dimension)) if axes is None else tuple(axes)
    by_robot = {a: [t for t in range(len(space.segment_robot)) if space.segment_robot[t] == a] for a in axes}

    def blocked(segments: tuple[int, ...]) -> bool:
        inside = np.zeros(len(space.segment_robot), bool)
        inside[list(segments)] = True
        return not _matchable(space, inside)

    boxes = []
    for size in range(1, len(axes) + 1):
        for group in itertools.combinations(axes, size):
            for choice in itertools.product(*(by_robot[a] for a in group)):
                if not blocked(choice) or any(blocked(choice[:k] + choice[k + 1 :]) for k in range(size) if size > 1):
                    continue
                box = np.array([[0.0, space.lengths[a]] for a in axes])
                for a, t in zip(group, choice, strict=True):
                    box[axes.index(a)] = (space.segment_start[t], space.segment_end[t])
                boxes.append(box)
    return boxes
