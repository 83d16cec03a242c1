"""Problem data and plans: frozen dataclasses, validated once at the boundary (io.py)."""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from .noise import DriveNoise

Segment = tuple[float, float]
Breakpoint = tuple[float, float]
Cell = tuple[int, int]  # (x, y) on a grid: x to the right, y down, (0, 0) top-left
PlanStatus = Literal["optimal", "feasible"]
PLAN_STATUSES: tuple[str, ...] = ("optimal", "feasible")

# The supported range of lengths and times (README, "Problem file"): 0 or between these.
# Below a microsecond a stay is shorter than the checker's absolute tolerance and the
# solvers' millisecond grid rounds it to a whole unit; above 1e9 (32 years in seconds) a
# double resolves only about 1e-7, and CP-SAT's integer horizon (2**50 units) no longer
# fits milliseconds. io.py refuses anything outside (exit 2), so every accepted problem is
# solved and checked.
MIN_MAGNITUDE = 1e-6
MAX_MAGNITUDE = 1e9

# Two times (seconds) or arc lengths closer than this are the same instant or place for the
# solvers and the executor (scaled by the magnitude where they compare a mission's times).
# The checker keeps its own rule (check.py) so that it shares no tolerance with what it judges.
TOLERANCE = 1e-9

# The most cells a grid may have, from a map file or given inline: 2**26 cells take about
# 130 MB as the blocked and dangerous masks, before any search runs on them.
MAX_CELLS = 2**26

# The length of a diagonal step between neighbouring grid cells (a straight step is 1).
SQRT2 = math.sqrt(2.0)

# Robots sharing a map are discs of this radius (in cells) unless the workspace says other:
# the continuous-time MAPF convention, at which a robot moving diagonally past one standing
# in the neighbouring cell just touches it (allowed).
DEFAULT_ROBOT_RADIUS = SQRT2 / 4


def merge_segments(segments: Sequence[Sequence[float]]) -> tuple[Segment, ...]:
    """Sort critical segments and merge those that touch or overlap.

    Examples
    --------
    >>> merge_segments([[40, 48], [10, 15], [15, 20], [44, 50]])
    ((10.0, 20.0), (40.0, 50.0))
    """
    merged: list[list[float]] = []
    for start, finish in sorted((float(s), float(f)) for s, f in segments):
        if merged and start <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], finish)
        else:
            merged.append([start, finish])
    return tuple((s, f) for s, f in merged)


# z of the standard normal's 95% quantile: a lognormal check reserves exp(mu + Z95 * sigma).
Z95 = 1.6448536269514722


@dataclass(frozen=True)
class Distribution:
    """A random number of seconds: the operator time of a check, a simulated operator's delay.

    ``constant`` (``low``), uniform between ``low`` and ``high``, or lognormal with ``mean``
    and ``sd`` (:meth:`lognormal` builds one from its median and log-sd). Problem files give
    ``supervision: {extra: [lo, hi]}`` or ``{dist: lognormal, mean: m, sd: s}``, flags ``2``,
    ``uniform:LO,HI`` or ``lognormal:MEDIAN,SIGMA`` (io.parse_distribution reads both). Plans
    reserve :attr:`reserve` seconds: the high end, or the lognormal's 95% quantile.
    """

    dist: Literal["constant", "uniform", "lognormal"]
    low: float = 0.0
    high: float = 0.0
    mean: float = 0.0
    sd: float = 0.0

    @classmethod
    def lognormal(cls, median: float, sigma: float) -> Distribution:
        """The lognormal exp(log(median) + sigma N(0, 1)), by its mean and sd."""
        mean = median * math.exp(sigma * sigma / 2)
        return cls("lognormal", mean=mean, sd=mean * math.sqrt(math.expm1(sigma * sigma)))

    def _log_params(self) -> tuple[float, float]:
        sigma2 = math.log1p((self.sd / self.mean) ** 2)
        return math.log(self.mean) - sigma2 / 2, math.sqrt(sigma2)

    @property
    def reserve(self) -> float:
        """The seconds a plan keeps the operator for it."""
        if self.dist == "constant":
            return self.low
        if self.dist == "uniform":
            return self.high
        mu, sigma = self._log_params()
        return math.exp(mu + Z95 * sigma)

    def draw(self, rng: Any) -> float:
        """One realised duration (``rng``: a numpy Generator; a constant draws nothing)."""
        if self.dist == "constant":
            return self.low
        if self.dist == "uniform":
            return float(rng.uniform(self.low, self.high))
        mu, sigma = self._log_params()
        return float(rng.lognormal(mu, sigma))


@dataclass(frozen=True)
class Check:
    """At arc length ``position`` (a critical segment's end) the robot stands still, still
    supervised, while the operator completes ``supervision``."""

    position: float
    supervision: Distribution


@dataclass(frozen=True)
class Need:
    """What a critical segment asks of the operators: a ``skill`` beyond the robot's type
    (None: none), and how many ``operators`` watch it together."""

    skill: str | None = None
    operators: int = 1


@dataclass(frozen=True)
class Operator:
    """A named operator: the ``skills`` it has and the windows it is ``available`` (on shift)
    in, sorted and disjoint (None: always)."""

    name: str
    skills: frozenset[str] = frozenset()
    available: tuple[Segment, ...] | None = None

    def can_watch(self, skills: frozenset[str]) -> bool:
        """Whether this operator has every skill in ``skills``."""
        return skills <= self.skills

    def window_of(self, start: float, end: float, slack: float = 0.0) -> Segment | None:
        """The availability window holding all of [start, end] (up to ``slack``), or None."""
        if self.available is None:
            return (-math.inf, math.inf)
        for a, b in self.available:
            if a - slack <= start and end <= b + slack:
                return (a, b)
        return None


@dataclass(frozen=True)
class Robot:
    """A robot driving a fixed trajectory of ``length`` at up to ``speed``.

    ``critical`` holds the merged, sorted critical segments [s, f] of the trajectory. A
    robot routed through a grid workspace also carries its ``path`` of cells.
    ``starts_inside``: the robot starts strictly inside its first critical segment (which
    begins at 0), as on a route whose start cell is dangerous; that stay begins at t = 0,
    the wait before departing included. A lane's segment [0, f] is entered on departure.
    """

    name: str
    length: float
    speed: float = 1.0
    critical: tuple[Segment, ...] = ()
    path: tuple[Cell, ...] | None = None
    checks: tuple[Check, ...] = ()  # operator time beyond crossing, at segment ends (sorted)
    acceleration: float | None = None  # speeding up at most this (None: instant speed changes)
    deceleration: float | None = None  # braking at most this (None: as acceleration)
    type: str | None = None  # a robot type: only operators with this skill may watch it
    needs: tuple[Need, ...] = ()  # per critical segment (empty: one operator of its type each)
    starts_inside: bool = False  # parked in its first segment from t = 0 (a dangerous start cell)

    def need(self, k: int) -> Need:
        """What critical segment ``k`` asks of the operators."""
        return self.needs[k] if self.needs else Need()

    def inside_from_start(self, k: int) -> bool:
        """Whether the stay in critical segment ``k`` begins at t = 0 (see ``starts_inside``)."""
        return self.starts_inside and k == 0

    def skills_for(self, k: int) -> frozenset[str]:
        """The skills an operator needs to watch this robot in critical segment ``k``."""
        return frozenset(x for x in (self.type, self.need(k).skill) if x is not None)

    @property
    def braking(self) -> float | None:
        """The deceleration limit (the acceleration's when not given)."""
        return self.deceleration if self.deceleration is not None else self.acceleration

    def check_time(self, segment: Segment) -> float:
        """Seconds reserved for the checks in ``segment`` (s < position <= f)."""
        s, f = segment
        return sum(c.supervision.reserve for c in self.checks if s < c.position <= f)

    @property
    def travel_time(self) -> float:
        """Time to drive the whole trajectory at full speed, never waiting."""
        return self.length / self.speed

    @property
    def critical_time(self) -> float:
        """Time spent inside critical segments when crossing them at full speed."""
        return sum(f - s for s, f in self.critical) / self.speed


@dataclass(frozen=True)
class Problem:
    """Robots, the number of operators p, the operators' switch time, and (for robots sharing
    a map) the radius of their bodies. With a ``team`` the p operators are named people with
    skills and shifts (``operators == len(team)``); without, they are identical and always on."""

    operators: int
    robots: tuple[Robot, ...]
    switch_time: float = 0.0
    robot_radius: float | None = None  # robots with a path are discs kept apart (None: no bodies)
    team: tuple[Operator, ...] = ()

    @property
    def critical_robots(self) -> tuple[Robot, ...]:
        """The robots that need an operator at some point."""
        return tuple(r for r in self.robots if r.critical)


@dataclass(frozen=True)
class RouteRequest:
    """A robot of a workspace problem that still needs a route: from ``start`` to ``goal``."""

    name: str
    start: Cell
    goal: Cell
    speed: float = 1.0
    acceleration: float | None = None  # as Robot's: None for instant speed changes
    deceleration: float | None = None
    type: str | None = None  # as Robot's


@dataclass(frozen=True)
class Scenario:
    """A workspace problem (the paper's Problem 2): a grid, operators, and robots that are
    route requests or fixed trajectories. Routing it gives a :class:`Problem`."""

    operators: int
    switch_time: float
    grid: Any  # workspace.grid.Grid (kept untyped here so that model imports nothing else)
    robots: tuple[RouteRequest | Robot, ...]
    robot_radius: float = DEFAULT_ROBOT_RADIUS  # the robots' discs, when ``collisions``
    # Robots with routes must not drive through each other. Problem files, `attnplan
    # generate` and sweeps default to true (io.py always passes it); a Scenario built in code
    # keeps the paper's robots without bodies unless told (bench/workspace.py relies on it).
    collisions: bool = False
    team: tuple[Operator, ...] = ()  # named operators, as in Problem


@dataclass(frozen=True)
class Policy:
    """sigma(t): (time, arc length) breakpoints from (0, 0) to the goal, piecewise linear; or,
    with ``velocities`` (the speed at each breakpoint, plan format 2), pieces of constant
    acceleration between them: velocity-continuous motion for robots with acceleration limits.
    """

    breakpoints: tuple[Breakpoint, ...]
    velocities: tuple[float, ...] | None = None

    def _piece_time(self, k: int, position: float) -> float:
        """When piece k (from breakpoint k to k + 1) reaches ``position`` (inside it)."""
        (ta, xa), (tb, xb) = self.breakpoints[k], self.breakpoints[k + 1]
        if self.velocities is None or xb <= xa:
            return tb if xb <= xa else ta + (tb - ta) * (position - xa) / (xb - xa)
        va, vb = self.velocities[k], self.velocities[k + 1]
        a = (vb - va) / (tb - ta)
        d = max(0.0, position - xa)
        # The root of a/2 tau^2 + va tau = d in its cancellation-free form.
        root = math.sqrt(max(0.0, va * va + 2 * a * d))
        return min(tb, ta + (2 * d / (va + root) if va + root > 0 else 0.0))

    @property
    def finish_time(self) -> float:
        """The first time the robot is at the end of its trajectory."""
        end = self.breakpoints[-1][1]
        for t, x in self.breakpoints:
            if x >= end:
                return t
        return self.breakpoints[-1][0]  # pragma: no cover - the loop always returns

    def departure(self, position: float) -> float:
        """The last time the robot is at arc length ``position`` (its end time beyond).

        Examples
        --------
        >>> Policy(((0, 0), (5, 5), (8, 5), (10, 7))).departure(5)
        8.0
        >>> Policy(((0, 0), (5, 5), (8, 5), (10, 7))).departure(6)
        9.0
        """
        eps = 1e-9
        points = self.breakpoints
        best = points[0][0]
        for k, ((ta, xa), (tb, xb)) in enumerate(zip(points, points[1:])):
            if xa - eps <= position <= xb + eps:
                best = tb if xb - xa <= eps else self._piece_time(k, min(max(position, xa), xb))
            elif xa > position:
                break
        if position >= points[-1][1] - eps:
            best = points[-1][0]
        return best

    def arrival(self, position: float) -> float:
        """The first time the robot is at arc length ``position`` (its end time beyond).

        Examples
        --------
        >>> Policy(((0, 0), (5, 5), (8, 5), (10, 7))).arrival(5)
        5.0
        """
        points = self.breakpoints
        if position <= points[0][1]:
            return points[0][0]
        for k, ((_, xa), (_, xb)) in enumerate(zip(points, points[1:])):
            if xa < position <= xb:
                return float(self._piece_time(k, position))
        return points[-1][0]

    def position(self, time: float) -> float:
        """Arc length at ``time`` (held constant before 0 and after the last breakpoint)."""
        times = [t for t, _ in self.breakpoints]
        k = bisect.bisect_right(times, time)
        if k == 0:
            return self.breakpoints[0][1]
        if k == len(times):
            return self.breakpoints[-1][1]
        (t0, x0), (t1, x1) = self.breakpoints[k - 1], self.breakpoints[k]
        if self.velocities is not None:
            v0, v1 = self.velocities[k - 1], self.velocities[k]
            tau = time - t0
            return x0 + v0 * tau + (v1 - v0) / (t1 - t0) * tau * tau / 2
        return x0 + (x1 - x0) * (time - t0) / (t1 - t0)

    def speed(self, time: float) -> float:
        """The speed at ``time`` (0 outside the motion; piecewise constant without velocities)."""
        times = [t for t, _ in self.breakpoints]
        k = bisect.bisect_right(times, time)
        if k == 0 or k == len(times):
            return 0.0
        (t0, x0), (t1, x1) = self.breakpoints[k - 1], self.breakpoints[k]
        if self.velocities is None:
            return (x1 - x0) / (t1 - t0)
        v0, v1 = self.velocities[k - 1], self.velocities[k]
        return v0 + (v1 - v0) * (time - t0) / (t1 - t0)

    def linearised(self, step: float) -> Policy:
        """Piecewise-linear breakpoints at most ``step`` apart in time along the motion (for
        drawing); the policy itself when it is piecewise linear."""
        if self.velocities is None:
            return self
        points = [self.breakpoints[0]]
        for (ta, _), (tb, xb) in zip(self.breakpoints, self.breakpoints[1:]):
            cuts = max(1, math.ceil((tb - ta) / step)) if tb > ta else 1
            points += [(ta + (tb - ta) * j / cuts, self.position(ta + (tb - ta) * j / cuts)) for j in range(1, cuts)]
            points.append((tb, xb))
        return Policy(tuple(points))


@dataclass(frozen=True)
class Attention:
    """Operator ``operator`` (an index: into the plan's team when it has one) supervises
    ``robot`` from ``start`` to ``end``."""

    operator: int
    robot: str
    start: float
    end: float


@dataclass(frozen=True)
class Margin:
    """Supervision padded on both sides of every stay: ``seconds`` plus ``fraction`` of the
    stay's full-speed duration (the paper's "uniformly expand all obstacles", in time).

    A plan with a margin keeps an operator on a robot from ``pad`` before it enters a
    critical segment (or from when it leaves its start) until ``pad`` after it leaves (or
    until it reaches its goal), so that a robot up to ``pad`` early or late is supervised.
    """

    seconds: float = 0.0
    fraction: float = 0.0

    def pad(self, segment: Segment, speed: float) -> float:
        """Seconds of padding on each side of a stay in ``segment`` for a robot of ``speed``."""
        return self.seconds + self.fraction * (segment[1] - segment[0]) / speed

    def __str__(self) -> str:
        parts = ([f"{self.seconds:g} s"] if self.seconds else []) + ([f"{100 * self.fraction:g}%"] if self.fraction else [])
        return " + ".join(parts) or "0 s"


@dataclass(frozen=True)
class Robustness:
    """What a robust plan is made for (planning.robust): the drive ``noise``, and the wanted
    probability ``quantile`` that operator capacity holds without re-planning.

    ``scenarios`` is how many executions to sample (twice as many again verify the plan and
    then measure it), from ``seed``. Every step also takes ``step_overhead`` seconds more:
    the controller's round trip (a command and the robot's report; the simulator's message
    latency is 0.01 s each way). With ``level`` the stretches are reserved at that quantile
    level without searching: a robust plan states the level it chose, and the controller's
    re-plans keep it.
    """

    noise: DriveNoise
    quantile: float = 0.95
    scenarios: int = 1000
    seed: int = 0
    step_overhead: float = 0.02
    level: float | None = None


@dataclass(frozen=True)
class Plan:
    """A solver's answer: one policy per robot, the attention list, and how good it is.

    A plan is self-contained: it repeats the robots' data so that it can be checked and drawn
    without the problem file. ``stats`` holds free-form details for people (solver times,
    what was measured); what other code reads back has a field of its own.
    """

    operators: int
    switch_time: float
    robots: tuple[Robot, ...]
    policies: tuple[Policy, ...]
    attention: tuple[Attention, ...]
    makespan: float
    lower_bound: float
    status: PlanStatus
    solver: str
    stats: Mapping[str, Any] = field(default_factory=dict)
    robot_radius: float | None = None  # robots are discs kept apart (None: they have no body)
    margin: Margin | None = None  # supervision padded around every stay (None: none)
    team: tuple[Operator, ...] = ()  # the named operators (Attention.operator indexes it)
    robust: Robustness | None = None  # what a robust plan was made for, with the level it chose
    before: Plan | None = None  # a re-planned plan's plan of the shortest routes (for figures)

    @property
    def gap(self) -> float:
        """Relative optimality gap (makespan - bound) / makespan; 0 for an empty mission."""
        if self.makespan <= 0:
            return 0.0
        return max(0.0, (self.makespan - self.lower_bound) / self.makespan)

    def waiting_time(self, index: int) -> float:
        """Time robot ``index`` spends below full speed: its finish minus its travel time."""
        return max(0.0, self.policies[index].finish_time - self.robots[index].travel_time)


@dataclass(frozen=True)
class Progress:
    """A solver's report while it runs: best makespan so far and best proven bound."""

    solver: str
    elapsed: float
    makespan: float | None
    lower_bound: float


@dataclass(frozen=True)
class SavedTree:
    """An Attention RRT* tree as ``solve --save-tree`` wrote it: node coordinates (n, m),
    each node's parent (-1 for the root), and the path found (k, m) if any."""

    robots: tuple[str, ...]
    nodes: Any     # numpy array (n, m)
    parents: Any   # numpy array (n,)
    path: Any      # numpy array (k, m) or None
