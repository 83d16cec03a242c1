"""Random scenarios as in the paper's Section V: dangerous rectangles, obstacles, random robots."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..model import Scenario
from .astar import shortest_path
from .grid import empty_grid, with_rectangles


def random_scenario_data(
    robots: int,
    operators: int,
    *,
    rng: np.random.Generator,
    width: int = 40,
    height: int = 40,
    dangerous_regions: int = 4,
    obstacles: int = 4,
    connectivity: int = 8,
    attempts: int = 200,
) -> dict[str, Any]:
    """Problem-file data: a grid with random dangerous and blocked rectangles, and robots whose
    shortest routes cross a dangerous region (start and goal on free, safe cells).

    Raises
    ------
    ValueError
        When no such robots could be placed (a grid too small or too blocked).
    """

    def rectangles(count: int, largest: float) -> list[list[int]]:
        out = []
        for _ in range(count):
            w = int(rng.integers(2, max(3, int(width * largest)) + 1))
            h = int(rng.integers(2, max(3, int(height * largest)) + 1))
            w, h = min(w, width), min(h, height)
            x0, y0 = int(rng.integers(0, width - w + 1)), int(rng.integers(0, height - h + 1))
            out.append([x0, y0, x0 + w - 1, y0 + h - 1])
        return out

    blocked, dangerous = rectangles(obstacles, 0.15), rectangles(dangerous_regions, 0.3)
    grid = with_rectangles(empty_grid(width, height, connectivity), blocked, dangerous)
    open_cells = np.argwhere(~grid.blocked & ~grid.dangerous)
    placed: list[dict[str, Any]] = []
    for _ in range(attempts * robots):
        if len(placed) == robots or len(open_cells) < 2:
            break
        (ay, ax), (by, bx) = open_cells[rng.choice(len(open_cells), 2, replace=False)]
        start, goal = (int(ax), int(ay)), (int(bx), int(by))
        path = shortest_path(grid, start, goal)
        if path is not None and any(grid.is_dangerous(c) for c in path):
            placed.append({"name": f"r{len(placed) + 1}", "start": list(start), "goal": list(goal), "speed": 1.0})
    if len(placed) < robots:
        raise ValueError(f"could not place {robots} robots whose routes cross a dangerous region on a {width}x{height} grid")
    return {
        "operators": operators,
        "workspace": {"width": width, "height": height, "connectivity": connectivity, "obstacles": blocked, "dangerous": dangerous},
        "robots": placed,
    }


def random_scenario(robots: int, operators: int, *, rng: np.random.Generator, **options: Any) -> Scenario:
    """:func:`random_scenario_data`, validated into a :class:`Scenario`."""
    from ..io import problem_from_data

    return problem_from_data(random_scenario_data(robots, operators, rng=rng, **options), "<generated>")
