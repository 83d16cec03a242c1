"""The planning core: one model that every feature maps into (ARCHITECTURE.md, "The core").

A mission is, per robot, a chain of legs: drives between the places where it may wait (the
start, a segment's start, a run-up point, a cell of a shared map), each of a fixed duration
that its motion model gives (full speed, a velocity-continuous run, a margin, a reservation of
a robust plan). Stays lie on the legs: robot i needs ``count`` operators among ``able`` from an
entry (a leg and an offset after its departure) to an exit, which may lie on a later leg (a
robot held inside a segment by the plan graph of a shared map keeps its operators). Robots
are tied by precedences between legs (a shared map's plan graph: who passes first), and the
operators are resources: named people with shifts, one stay at a time, a switch time between
two robots. A schedule gives every leg a departure and every stay its operators.

Every solver works on this one model: the serial schedule (stays placed one by one in a
priority order, as early as the precedences and ``count`` free, able operators on shift allow;
the greedy, and the re-timing of RRT* and lattice paths), CP-SAT over it (exact, with the
chains a robot may choose among), and the bounds. Builders map problems into it: lanes here
(instant or velocity-continuous robots, checks, skills, counts), shared maps in
planning/shared_map.py.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..model import Operator

Node = tuple[int, int]  # (robot, leg)


@dataclass(frozen=True)
class Leg:
    """A drive of ``duration`` seconds from one place of waiting to the next: its motion as
    (offset after departure, arc length) breakpoints and, for velocity-continuous legs, the
    speed at each (from rest to rest; None: constant speed between breakpoints)."""

    duration: float
    points: tuple[tuple[float, float], ...]
    speeds: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Stay:
    """Robot ``robot`` is in its critical segment ``segment`` from ``entry`` to ``exit``, each
    (leg, offset after that leg's departure), watched by ``count`` of the operators ``able``
    (indices into the mission's team)."""

    robot: int
    segment: int
    entry: tuple[int, float]
    exit: tuple[int, float]
    able: tuple[int, ...]
    count: int = 1


@dataclass(frozen=True)
class Chain:
    """One robot's legs and its stays on them, in order; ``model`` says which motion it is
    (e.g. "full speed", "stops at run-up 2")."""

    legs: tuple[Leg, ...]
    stays: tuple[Stay, ...]
    model: str = ""


@dataclass(frozen=True)
class Precedence:
    """Leg ``after`` (robot, leg) departs at least ``lag`` seconds after leg ``before`` does."""

    before: Node
    after: Node
    lag: float


@dataclass(frozen=True)
class Mission:
    """Every robot's chain, the precedences between them, and the operators.

    ``alternatives`` (per robot; empty: none) are the chains the exact solver may choose
    among instead (the stop choices of a robot with acceleration limits); precedences only
    tie robots without alternatives.
    """

    chains: tuple[Chain, ...]
    team: tuple[Operator, ...]
    switch_time: float = 0.0
    precedences: tuple[Precedence, ...] = ()
    alternatives: tuple[tuple[Chain, ...], ...] = ()

    @property
    def stays(self) -> tuple[Stay, ...]:
        """Every stay, robot by robot, in chain order."""
        return tuple(s for c in self.chains for s in c.stays)


@dataclass(frozen=True)
class Schedule:
    """A timed mission: the chain each robot drives, the departure of each of its legs, the
    operators of each of its stays (chain order), and the makespan."""

    chains: tuple[Chain, ...]
    departures: tuple[tuple[float, ...], ...]
    operators: tuple[tuple[tuple[int, ...], ...], ...]
    makespan: float

    def stay_times(self, robot: int) -> list[tuple[float, float]]:
        """(entry, exit) of each of the robot's stays."""
        d = self.departures[robot]
        return [(d[s.entry[0]] + s.entry[1], d[s.exit[0]] + s.exit[1]) for s in self.chains[robot].stays]
