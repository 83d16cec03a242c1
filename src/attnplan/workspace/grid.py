"""Grid workspaces: unit cells, blocked and dangerous cells, 4- or 8-connected moves."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

Cell = tuple[int, int]  # (x, y): x to the right, y down, (0, 0) top-left

SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True, eq=False)
class Grid:
    """A workspace of ``width`` x ``height`` unit cells; arrays are indexed [y, x]."""

    width: int
    height: int
    blocked: np.ndarray    # bool (height, width): no robot may enter
    dangerous: np.ndarray  # bool (height, width): passable only under supervision
    connectivity: int = 8

    @cached_property
    def rows(self) -> tuple[list[list[bool]], list[list[bool]]]:
        """(blocked, dangerous) as nested lists: Python-level searches index them much faster."""
        return self.blocked.tolist(), self.dangerous.tolist()

    def inside(self, cell: Cell) -> bool:
        x, y = cell
        return 0 <= x < self.width and 0 <= y < self.height

    def is_blocked(self, cell: Cell) -> bool:
        return bool(self.blocked[cell[1], cell[0]])

    def is_dangerous(self, cell: Cell) -> bool:
        return bool(self.dangerous[cell[1], cell[0]])

    def moves(self) -> tuple[tuple[int, int], ...]:
        straight = ((1, 0), (-1, 0), (0, 1), (0, -1))
        return straight if self.connectivity == 4 else straight + ((1, 1), (1, -1), (-1, 1), (-1, -1))

    def step_allowed(self, a: Cell, b: Cell) -> bool:
        """One move from a to b: adjacent, inside, not blocked, no corner cutting past blocked cells."""
        dx, dy = b[0] - a[0], b[1] - a[1]
        if (dx, dy) not in self.moves() or not self.inside(b) or self.is_blocked(b):
            return False
        if dx and dy:
            return not self.is_blocked((a[0] + dx, a[1])) and not self.is_blocked((a[0], a[1] + dy))
        return True


def step_length(a: Cell, b: Cell) -> float:
    """1 for a straight move, sqrt(2) for a diagonal one."""
    return SQRT2 if a[0] != b[0] and a[1] != b[1] else 1.0


def path_length(path: list[Cell] | tuple[Cell, ...]) -> float:
    """Length of a path through cell centres."""
    return sum(step_length(a, b) for a, b in zip(path, path[1:]))


def empty_grid(width: int, height: int, connectivity: int = 8) -> Grid:
    shape = (height, width)
    return Grid(width, height, np.zeros(shape, bool), np.zeros(shape, bool), connectivity)


def with_rectangles(grid: Grid, obstacles=(), dangerous=()) -> Grid:
    """A copy of ``grid`` with inclusive cell rectangles [x0, y0, x1, y1] made blocked or dangerous."""
    blocked, danger = grid.blocked.copy(), grid.dangerous.copy()
    for x0, y0, x1, y1 in obstacles:
        blocked[y0 : y1 + 1, x0 : x1 + 1] = True
    for x0, y0, x1, y1 in dangerous:
        danger[y0 : y1 + 1, x0 : x1 + 1] = True
    return Grid(grid.width, grid.height, blocked, danger & ~blocked, grid.connectivity)
