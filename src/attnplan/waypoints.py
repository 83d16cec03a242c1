"""A robot's trajectory as the waypoints it is executed along (a :class:`Route`):

- a robot with a grid ``path`` has one waypoint per cell centre (an intersection);
- a robot without one drives a straight lane of unit steps along its arc length, cells
  (0, 0), (1, 0), ... heading east, with a shorter last step when the length is fractional;
- every critical-segment boundary (and every check) that does not fall on an intersection
  becomes an extra waypoint *on the line* (the robot stops mid-edge, sensors centred), so that
  a robot can wait for an operator exactly where its segment starts and release it exactly
  where the segment ends.

The controller steps robots along them; robust plans sample the time of each step.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .model import TOLERANCE, Cell, Robot

# Headings in 45 degree units, y down: 0 east, 1 south-east, 2 south, ... 6 north, 7 north-east.
_HEADING_OF_STEP = {(1, 0): 0, (1, 1): 1, (0, 1): 2, (-1, 1): 3, (-1, 0): 4, (-1, -1): 5, (0, -1): 6, (1, -1): 7}
# A lane becomes one waypoint per unit of length (a cell each, as the test-bed's grid): the
# longest lane executed. Beyond it the route alone would take gigabytes (1e9 steps).
MAX_LANE_LENGTH = 100_000


@dataclass(frozen=True)
class Route:
    """A robot's trajectory as waypoints: arc length, cell (None mid-edge) and outgoing heading."""

    name: str
    speed: float
    positions: tuple[float, ...]
    cells: tuple[Cell | None, ...]
    headings: tuple[int, ...]  # heading of the step leaving waypoint k (the last repeats)
    segments: tuple[tuple[int, int], ...]  # per critical segment: (entry waypoint, exit waypoint)

    @property
    def last(self) -> int:
        return len(self.positions) - 1

    def segment_of_step(self, k: int) -> int | None:
        """The critical segment that the step from waypoint k to k + 1 lies in, if any."""
        for j, (entry, exit_) in enumerate(self.segments):
            if entry <= k < exit_:
                return j
        return None

    def where(self, k: int) -> str:
        """Waypoint k in words: its cell (or the edge it lies on) and its arc length."""
        cell = self.cells[k]
        if cell is None:
            before = next((self.cells[i] for i in range(k, -1, -1) if self.cells[i] is not None), None)
            after = next((self.cells[i] for i in range(k, len(self.cells)) if self.cells[i] is not None), None)
            place = f"on the line between cells {_cell(before)} and {_cell(after)}"
        else:
            place = f"at cell {_cell(cell)}"
        return f"{place} (arc length {self.positions[k]:.3f})"


def _cell(cell: Cell | None) -> str:
    return "?" if cell is None else f"({cell[0]}, {cell[1]})"


@functools.lru_cache(maxsize=1024)  # a thousand runs of one plan need its routes once
def route_for(robot: Robot) -> Route:
    """The waypoints of ``robot``'s trajectory (see the module docstring).

    Raises
    ------
    InputError
        A lane longer than :data:`MAX_LANE_LENGTH` (checked before anything is allocated).
    """
    if (robot.path is None or len(robot.path) < 1) and robot.length > MAX_LANE_LENGTH:
        raise InputError(
            f"robot {robot.name}: a lane of length {robot.length:g} is too long to execute: execution drives lanes in unit steps, "
            f"at most {MAX_LANE_LENGTH:,} of them"
        )
    if robot.path is not None and len(robot.path) >= 1:
        points: list[tuple[float, Cell | None]] = [(0.0, tuple(robot.path[0]))]
        for a, b in zip(robot.path, robot.path[1:]):
            points.append((points[-1][0] + math.dist(a, b), tuple(b)))
        # Grid lengths are sums of 1 and sqrt(2); the problem's length is the reference.
        scale = robot.length / points[-1][0] if points[-1][0] > 0 else 1.0
        points = [(x * scale, c) for x, c in points]
    else:
        whole = int(math.floor(robot.length + TOLERANCE))
        points = [(float(k), (k, 0)) for k in range(whole + 1)]
        if robot.length - whole > 1e-6:
            points.append((robot.length, None))
    for boundary in [x for segment in robot.critical for x in segment] + [c.position for c in robot.checks]:
        if all(abs(boundary - x) > 1e-6 for x, _ in points):
            points.append((boundary, None))
    points.sort(key=lambda p: p[0])
    positions = tuple(x for x, _ in points)
    cells = tuple(c for _, c in points)
    headings = _headings(robot, positions, cells)
    segments = tuple((_index(positions, s), _index(positions, f)) for s, f in robot.critical)
    return Route(robot.name, robot.speed, positions, cells, headings, segments)


def _index(positions: tuple[float, ...], x: float) -> int:
    return min(range(len(positions)), key=lambda k: abs(positions[k] - x))


def _headings(robot: Robot, positions: tuple[float, ...], cells: tuple[Cell | None, ...]) -> tuple[int, ...]:
    if robot.path is None or len(robot.path) < 2:
        return tuple(0 for _ in positions)
    # Heading of the step leaving k: the direction to the next cell on the path.
    out = []
    for k in range(len(positions)):
        nxt = next((cells[i] for i in range(k + 1, len(cells)) if cells[i] is not None), None)
        here = next((cells[i] for i in range(k, -1, -1) if cells[i] is not None), None)
        if nxt is None or here is None or nxt == here:
            out.append(out[-1] if out else 0)
        else:
            step = (int(np.sign(nxt[0] - here[0])), int(np.sign(nxt[1] - here[1])))
            out.append(_HEADING_OF_STEP[step])
    return tuple(out)
