"""Random scenarios as in the paper's Section V: dangerous rectangles, obstacles, random robots."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..files import read_bytes
from .astar import shortest_path
from .grid import empty_grid, with_rectangles
from .movingai import load_map
from .scen import parse_scen, scen_agents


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
    collisions: bool = True,
    attempts: int = 200,
    zone: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Problem-file data: a grid with random dangerous and blocked rectangles, and robots whose
    shortest routes cross a dangerous region (start and goal on free, safe cells).

    ``collisions`` (written into the workspace): robots are bodies kept apart, so no two
    start in one cell or park in one cell; ``False`` is the paper's robots without bodies,
    which may share them. ``zone`` (problem-file keys ``skill``, ``operators``,
    ``supervision``) is given to every dangerous rectangle; the same properties everywhere,
    so that overlapping rectangles never conflict. It draws nothing: a seed gives the same
    grid and robots with or without it.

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
        # A pair that would share a cell is skipped like one whose route misses danger: the
        # draws consume the random stream as without bodies, so a seed whose robots share no
        # cell gives the same scenario either way.
        if collisions and any(start == tuple(r["start"]) or goal == tuple(r["goal"]) for r in placed):
            continue
        path = shortest_path(grid, start, goal)
        if path is not None and any(grid.is_dangerous(c) for c in path):
            placed.append({"name": f"r{len(placed) + 1}", "start": list(start), "goal": list(goal), "speed": 1.0})
    if len(placed) < robots:
        raise ValueError(f"could not place {robots} robots whose routes cross a dangerous region on a {width}x{height} grid")
    return {
        "operators": operators,
        "workspace": {
            "width": width, "height": height, "connectivity": connectivity, "obstacles": blocked,
            "dangerous": _with_zone(dangerous, zone), "collisions": collisions,
        },
        "robots": placed,
    }


def scen_scenario_data(
    map_path: str | os.PathLike[str],
    scen_path: str | os.PathLike[str],
    agents: int,
    operators: int,
    *,
    rng: np.random.Generator,
    dangerous_regions: int = 0,
    connectivity: int = 8,
    collisions: bool = True,
    relative_to: str | os.PathLike[str] | None = None,
    zone: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Problem-file data for the first ``agents`` rows of a Moving AI scenario on its map,
    with ``dangerous_regions`` random dangerous rectangles (up to 30% of the map's sides)
    laid over it. The map is named relative to ``relative_to`` (the scenario file's folder).
    ``connectivity`` and ``collisions`` (robots kept apart; the rows have distinct starts and
    goals) go into the workspace; ``zone`` (``skill``, ``operators``, ``supervision``) is
    given to the rectangles and, when the map has swamp or water, to its terrain.

    Raises
    ------
    InputError
        For a bad map or scenario file, or rows that do not fit the map (naming the line).
    """
    grid = load_map(map_path)
    rows = parse_scen(read_bytes(scen_path, "scenario file").decode("utf-8", "replace"), str(scen_path))
    pairs = scen_agents(rows, agents, grid, str(scen_path))
    dangerous = []
    for _ in range(dangerous_regions):
        w = min(grid.width, int(rng.integers(2, max(3, int(grid.width * 0.3)) + 1)))
        h = min(grid.height, int(rng.integers(2, max(3, int(grid.height * 0.3)) + 1)))
        x0, y0 = int(rng.integers(0, grid.width - w + 1)), int(rng.integers(0, grid.height - h + 1))
        dangerous.append([x0, y0, x0 + w - 1, y0 + h - 1])
    folder = Path(relative_to) if relative_to is not None else Path.cwd()
    name = os.path.relpath(Path(map_path).resolve(), folder.resolve())
    return {
        "operators": operators,
        "workspace": {
            "map": name, "connectivity": connectivity, "dangerous": _with_zone(dangerous, zone), "collisions": collisions,
            **({"terrain": dict(zone)} if zone and grid.dangerous.any() else {}),
        },
        "robots": [
            {"name": f"a{k + 1}", "start": list(start), "goal": list(goal)} for k, (start, goal) in enumerate(pairs)
        ],
    }


def _with_zone(rectangles: list[list[int]], zone: Mapping[str, Any] | None) -> list[Any]:
    """Dangerous rectangles as problem-file entries: plain, or each ``{rect: ..., **zone}``."""
    return [{"rect": box, **zone} for box in rectangles] if zone else rectangles
