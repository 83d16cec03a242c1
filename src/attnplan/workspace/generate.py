"""Random scenarios as in the paper's Section V: dangerous rectangles, obstacles, random robots."""

from __future__ import annotations

import numpy as np

from ..model import RouteRequest, Scenario
from .astar import shortest_path
from .grid import empty_grid, with_rectangles


def random_scenario(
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
) -> Scenario:
    """A grid with random dangerous and blocked rectangles, and robots whose shortest routes
    cross a dangerous region (start and goal on free, safe cells, a route between them)."""
    def rectangles(count: int, largest: float) -> list[tuple[int, int, int, int]]:
        out = []
        for _ in range(count):
            w = int(rng.integers(2, max(3, int(width * largest)) + 1))
            h = int(rng.integers(2, max(3, int(height * largest)) + 1))
            x0, y0 = int(rng.integers(0, width - w + 1)), int(rng.integers(0, height - h + 1))
            out.append((x0, y0, x0 + w - 1, y0 + h - 1))
        return out

    grid = with_rectangles(empty_grid(width, height, connectivity), rectangles(obstacles, 0.15), rectangles(dangerous_regions, 0.3))
    open_cells = np.argwhere(~grid.blocked & ~grid.dangerous)
    requests: list[RouteRequest] = []
    for _ in range(attempts * robots):
        if len(requests) == robots:
            break
        (ay, ax), (by, bx) = open_cells[rng.choice(len(open_cells), 2, replace=False)]
        start, goal = (int(ax), int(ay)), (int(bx), int(by))
        path = shortest_path(grid, start, goal)
        if path is not None and any(grid.is_dangerous(c) for c in path):
            requests.append(RouteRequest(f"r{len(requests) + 1}", start, goal))
    if len(requests) < robots:
        raise ValueError(f"could not place {robots} robots whose routes cross a dangerous region")
    return Scenario(operators, 0.0, grid, tuple(requests))
