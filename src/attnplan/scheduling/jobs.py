"""The scheduling view of a problem (docs/glossary.md): per robot a chain of stays of fixed duration.

Some optimal policy never pauses inside a critical segment, so each stay is a job of
duration (f - s) / v; before job j the robot needs ``approach[j]`` seconds of free travel
(from the start, or from the previous segment's end), and after its last job ``tail``
seconds to its goal. Numbers are floats (real seconds) or ints (a scaled model for CP-SAT).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Generic, TypeVar

from ..errors import InfeasibleError, InputError
from ..model import Operator, Problem
from .kinematics import free_run, limits, time_at

Number = TypeVar("Number", int, float)

# Real values within this relative distance of an integer count as that integer when scaling,
# so that 10.001 * 1000 = 10001.000000000002 does not round up to 10002.
_SNAP = 1e-9


@dataclass(frozen=True)
class JobChains(Generic[Number]):
    """Per robot: ``durations[i][j]`` of its stays, ``approach[i][j]`` before each, ``tail[i]``."""

    durations: tuple[tuple[Number, ...], ...]
    approach: tuple[tuple[Number, ...], ...]
    tail: tuple[Number, ...]
    operators: int
    switch_time: Number

    @property
    def robot_count(self) -> int:
        return len(self.tail)

    @property
    def job_count(self) -> int:
        return sum(len(d) for d in self.durations)

    def travel_time(self, robot: int) -> Number:
        """The robot's finish time if it never waits."""
        return sum(self.approach[robot]) + sum(self.durations[robot]) + self.tail[robot]

    def finish_time(self, robot: int, starts: tuple[Number, ...] | list[Number]) -> Number:
        """The robot's finish time when its stays start at ``starts`` (earliest-possible else)."""
        if not starts:
            return self.tail[robot]
        return starts[-1] + self.durations[robot][-1] + self.tail[robot]


def job_chains(problem: Problem) -> JobChains[float]:
    """The scheduling view of ``problem`` in real seconds."""
    durations, approach, tail = [], [], []
    for robot in problem.robots:
        if robot.acceleration is not None:
            # The free run from rest to rest crosses every stretch fastest: a relaxation.
            run = free_run(robot.length, robot.speed, *limits(robot))
            at = [0.0] + [time_at(run, x) for segment in robot.critical for x in segment] + [run[-1][0]]
            durations.append(tuple(at[2 * j + 2] - at[2 * j + 1] for j in range(len(robot.critical))))
            approach.append(tuple(at[2 * j + 1] - at[2 * j] for j in range(len(robot.critical))))
            tail.append(at[-1] - at[-2])
            continue
        v = robot.speed
        # A stay lasts the crossing plus the checks reserved in it (the robot stands for them).
        durations.append(tuple((f - s) / v + robot.check_time((s, f)) for s, f in robot.critical))
        ends = [0.0] + [f for _, f in robot.critical]
        approach.append(tuple((s - ends[j]) / v for j, (s, _) in enumerate(robot.critical)))
        tail.append((robot.length - ends[-1]) / v)
    return JobChains(tuple(durations), tuple(approach), tuple(tail), problem.operators, problem.switch_time)


def ceil_scaled(value: float, scale: float) -> int:
    """``ceil(value * scale)``, snapping values a rounding error above an integer down."""
    return _rounded(value * scale, math.ceil)


def floor_scaled(value: float, scale: float) -> int:
    """``floor(value * scale)``, snapping values a rounding error below an integer up."""
    return _rounded(value * scale, math.floor)


def _rounded(scaled: float, rounding) -> int:
    nearest = round(scaled)
    if abs(scaled - nearest) <= _SNAP * max(1.0, abs(scaled)):
        return int(nearest)
    return rounding(scaled)


@dataclass(frozen=True)
class ScaledChains:
    """Integer job chains for CP-SAT, with what the rounding up may have cost.

    ``dilation`` is the smallest alpha with ceil(x * scale) <= (1 + alpha) * x * scale for
    every term x: stretching a real schedule's clock by 1 + alpha makes it feasible for the
    rounded data, so a bound B on the integer model proves B / scale / (1 + alpha) for the
    real problem. alpha = 0 when every term is exact at this scale.
    """

    chains: JobChains[int]
    scale: float
    dilation: float

    def real_bound(self, integer_bound: float) -> float:
        """A valid real lower bound from a lower bound on the integer model."""
        return integer_bound / self.scale / (1.0 + self.dilation)


def scale_chains(chains: JobChains[float], scale: float) -> ScaledChains:
    """Round every duration and gap up to whole units of 1/``scale`` seconds (docs/glossary.md).

    The returned ``scale`` may be coarser than asked: the time quantum of the data.
    """
    dilation = 0.0

    def up(x: float) -> int:
        nonlocal dilation
        scaled = ceil_scaled(x, scale)
        if x > 0 and scaled > x * scale * (1 + _SNAP):  # snapped values count as exact
            dilation = max(dilation, scaled / (x * scale) - 1.0)
        return scaled

    durations = [[up(d) for d in row] for row in chains.durations]
    approach = [[up(a) for a in row] for row in chains.approach]
    tail = [up(t) for t in chains.tail]
    switch_time = up(chains.switch_time)
    # With every term a multiple of g, some optimal schedule starts every stay at a multiple
    # of g (floor the start times), so the optimum is one too: divide by g, and bounds on
    # the divided model round up to the data's own time quantum.
    g = math.gcd(*(x for row in durations for x in row), *(x for row in approach for x in row), *tail, switch_time)
    if g > 1:
        durations = [[x // g for x in row] for row in durations]
        approach = [[x // g for x in row] for row in approach]
        tail = [x // g for x in tail]
        switch_time //= g
        scale /= g
    scaled = JobChains(
        durations=tuple(map(tuple, durations)),
        approach=tuple(map(tuple, approach)),
        tail=tuple(tail),
        operators=chains.operators,
        switch_time=switch_time,
    )
    return ScaledChains(scaled, scale, dilation)


def floor_chains(chains: JobChains[float], scale: float) -> JobChains[int]:
    """Every term rounded down to whole units of 1/``scale`` (snapping float noise up): a
    relaxation of the real data, for lower bounds."""

    def down(x: float) -> int:
        return floor_scaled(x, scale)

    return JobChains(
        durations=tuple(tuple(down(x) for x in row) for row in chains.durations),
        approach=tuple(tuple(down(x) for x in row) for row in chains.approach),
        tail=tuple(down(x) for x in chains.tail),
        operators=chains.operators,
        switch_time=down(chains.switch_time),
    )


def choose_scale(
    chains: JobChains[float], *, preferred: float = 1000.0, max_horizon: float = 2.0**50, finest: float = 1e9
) -> float:
    """Integer units for CP-SAT: milliseconds, or finer when that makes the data exact.

    Data with more than three decimals (a 1e-6 s stay, a switch time of 0.0001 s) get the
    coarsest power of ten up to ``finest`` at which every term is a whole number, as long as
    the serial horizon still fits ``max_horizon`` units; rounded up to milliseconds they would
    be solved on a stretched clock, and worse than greedy solves them in real time. Data no
    power of ten makes whole but ratios of small integers (decimal lengths over decimal
    speeds) get the least common multiple of their denominators when the horizon fits. Data
    that nothing small makes whole (grid paths: sqrt 2) stay at ``preferred``, coarser when
    the horizon would overflow CP-SAT's integers.
    """
    horizon = sum(chains.travel_time(i) for i in range(chains.robot_count))
    horizon += chains.switch_time * chains.job_count
    terms = [x for row in chains.durations for x in row] + [x for row in chains.approach for x in row]
    terms += [*chains.tail, chains.switch_time]
    scale = preferred
    while scale <= finest and horizon * scale <= max_horizon:
        if all(_whole(x * scale) for x in terms):
            return scale
        scale *= 10.0
    # Rational data (a distance of one decimal over a speed of two: 7.3 / 0.6): the least
    # common multiple of the denominators makes every term whole, when it is small enough.
    common = _common_denominator(terms, limit=max_horizon / max(horizon, 1e-9))
    if common is not None and common >= preferred and all(_whole(x * common) for x in terms):
        return float(common)
    scale = preferred
    while scale > 1e-6 and horizon * scale > max_horizon:
        scale /= 10.0
    return scale


def _common_denominator(terms: list[float], *, limit: float) -> int | None:
    """The least common multiple of the terms' denominators (as fractions of denominator at
    most 10^7 that match the floats), times the least power of ten >= 1000; None above ``limit``."""
    common = 1
    for x in terms:
        fraction = Fraction(x).limit_denominator(10**7)
        if abs(float(fraction) - x) > 1e-12 * max(1.0, abs(x)):
            return None  # not a ratio of small integers (sqrt 2 on a grid path)
        common = math.lcm(common, fraction.denominator)
        if common > limit:
            return None
    # Keep at least millisecond resolution, as the powers of ten do.
    while common < 1000:
        common *= 10
    return common if common <= limit else None


def _whole(scaled: float) -> bool:
    """Whether a scaled term is a whole number up to the float error of its computation."""
    return abs(scaled - round(scaled)) <= 4 * math.ulp(scaled) + 1e-9


def require_operators(problem: Problem) -> None:
    """Raise :class:`InfeasibleError` when critical segments exist but no operator does."""
    if problem.operators == 0 and problem.critical_robots:
        names = ", ".join(r.name for r in problem.critical_robots[:3])
        more = f" and {len(problem.critical_robots) - 3} more" if len(problem.critical_robots) > 3 else ""
        raise InfeasibleError(
            f"infeasible: robot(s) {names}{more} have critical segments but there are 0 operators to supervise them"
        )


def require_entered_stays(problem: Problem, solver: str) -> None:
    """Raise :class:`InputError` for a robot that starts inside a segment (a dangerous start
    cell): its stay runs from t = 0 to its exit, not a job of fixed duration, which only the
    planning core models (planner.solve takes such problems there)."""
    inside = [r.name for r in problem.robots if r.starts_inside]
    if inside:
        raise InputError(
            f"the instant {solver} scheduler does not plan robots that start inside a critical segment "
            f"({', '.join(inside[:3])}{' ...' if len(inside) > 3 else ''}): plan them with planner.solve, which uses the planning core"
        )


# --- Who may watch each stay: the operators as the scheduling view sees them. ---

def named_operators(problem: Problem) -> bool:
    """Whether the operators are not p identical, always available slots (or a segment needs
    more than one of them): then every stay needs its own choice of operators."""
    return bool(problem.team) or any(n.operators > 1 for r in problem.robots for n in r.needs)


def crew(problem: Problem) -> tuple[Operator, ...]:
    """The operators: the named team, or p identical ones always on shift."""
    return problem.team or tuple(Operator(f"operator {k}") for k in range(problem.operators))


@dataclass(frozen=True)
class StayNeed:
    """Who may watch a stay (operator indices) and how many of them at once."""

    able: tuple[int, ...]
    count: int


def stay_needs(problem: Problem) -> list[list[StayNeed]]:
    """Per robot, per critical segment: the compatible operators and the count."""
    team = crew(problem)
    out = []
    for robot in problem.robots:
        row = []
        for k in range(len(robot.critical)):
            skills = robot.skills_for(k)
            row.append(StayNeed(tuple(o for o, op in enumerate(team) if op.can_watch(skills)), robot.need(k).operators))
        out.append(row)
    return out
