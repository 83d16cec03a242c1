"""Grid workspaces: Moving AI maps, A* against an independent Dijkstra, critical segments."""

from __future__ import annotations

import heapq
import math
from pathlib import Path

import numpy as np
import pytest

from attnplan.errors import InputError
from attnplan.workspace.astar import shortest_path
from attnplan.workspace.critical import critical_segments
from attnplan.workspace.grid import Grid, empty_grid, path_length, with_rectangles
from attnplan.workspace.movingai import load_map, parse_map

MAPS = Path(__file__).parents[3] / "shared" / "maps"

SMALL = "type octile\nheight 3\nwidth 4\nmap\n.@S.\nGTW.\n..O.\n"


def test_parse_map_semantics_and_crlf():
    grid = parse_map(SMALL.replace("\n", "\r\n"))
    assert (grid.width, grid.height) == (4, 3)
    assert grid.blocked.tolist() == [[False, True, False, False], [False, True, False, False], [False, False, True, False]]
    assert grid.dangerous.tolist() == [[False, False, True, False], [False, False, True, False], [False, False, False, False]]


@pytest.mark.parametrize(
    "text, message",
    [
        ("type octile\nheight 3\nwidth 4\n", "no 'map' line"),
        ("type octile\nheight x\nwidth 4\nmap\n", "positive whole 'height'"),
        ("type hex\nheight 1\nwidth 1\nmap\n.\n", "only 'octile'"),
        ("type octile\nheight 2\nwidth 2\nmap\n..\n", "height 2 but the map has 1 rows"),
        ("type octile\nheight 2\nwidth 2\nmap\n..\n...\n", "line 6: row has 3 cells"),
        ("type octile\nheight 1\nwidth 2\nmap\n.X\n", "line 5, column 2: unknown terrain 'X'"),
        ("colour blue\nmap\n", "line 1: expected"),
    ],
)
def test_bad_maps_are_named_errors(text, message):
    with pytest.raises(InputError, match=message):
        parse_map(text, "bad.map")


def test_missing_map_file(tmp_path):
    with pytest.raises(InputError, match="no such map file"):
        load_map(tmp_path / "nope.map")


def dijkstra_length(grid: Grid, start, goal) -> float:
    """Reference shortest path length, written independently of attnplan's A*."""
    best = {start: 0.0}
    queue = [(0.0, start)]
    while queue:
        cost, cell = heapq.heappop(queue)
        if cell == goal:
            return cost
        if cost > best[cell]:
            continue
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                nxt = (cell[0] + dx, cell[1] + dy)
                if (dx, dy) == (0, 0) or (grid.connectivity == 4 and dx and dy):
                    continue
                if not grid.step_allowed(cell, nxt):
                    continue
                c = cost + (math.sqrt(2) if dx and dy else 1.0)
                if c < best.get(nxt, math.inf) - 1e-12:
                    best[nxt] = c
                    heapq.heappush(queue, (c, nxt))
    return math.inf


@pytest.mark.parametrize("connectivity", [4, 8])
def test_astar_is_optimal_and_never_cuts_corners(connectivity):
    rng = np.random.default_rng(connectivity)
    checked = 0
    for _ in range(40):
        w, h = int(rng.integers(3, 15)), int(rng.integers(3, 15))
        blocked = rng.random((h, w)) < 0.3
        grid = Grid(w, h, blocked, np.zeros((h, w), bool), connectivity)
        free = np.argwhere(~blocked)
        if len(free) < 2:
            continue
        (ay, ax), (by, bx) = free[rng.choice(len(free), 2, replace=False)]
        start, goal = (int(ax), int(ay)), (int(bx), int(by))
        path = shortest_path(grid, start, goal)
        expected = dijkstra_length(grid, start, goal)
        if path is None:
            assert expected == math.inf
            continue
        checked += 1
        assert path[0] == start and path[-1] == goal
        assert all(grid.step_allowed(a, b) for a, b in zip(path, path[1:]))
        assert path_length(path) == pytest.approx(expected)
    assert checked >= 20


def test_critical_segments_of_hand_drawn_paths():
    # Dangerous cells 2..3 on a straight corridor: from halfway into cell 2's entering edge
    # (1.5) to halfway along cell 3's leaving edge (3.5).
    corridor = with_rectangles(empty_grid(6, 1), dangerous=[[2, 0, 3, 0]])
    assert critical_segments(corridor, [(x, 0) for x in range(6)]) == (5.0, ((1.5, 3.5),))
    # A dangerous start and goal clip to the ends of the path.
    ends = with_rectangles(empty_grid(4, 1), dangerous=[[0, 0, 0, 0], [3, 0, 3, 0]])
    assert critical_segments(ends, [(x, 0) for x in range(4)]) == (3.0, ((0.0, 0.5), (2.5, 3.0)))
    # On a diagonal step the robot changes cells at the shared corner, halfway along.
    diagonal = with_rectangles(empty_grid(3, 3), dangerous=[[1, 1, 1, 1]])
    length, segments = critical_segments(diagonal, [(0, 0), (1, 1), (2, 2)])
    assert length == pytest.approx(2 * math.sqrt(2))
    assert len(segments) == 1 and segments[0] == pytest.approx((math.sqrt(2) / 2, 3 * math.sqrt(2) / 2))


@pytest.mark.skipif(not (MAPS / "swampofsorrows.map").exists(), reason="../shared/maps is not here")
def test_real_swamp_map():
    grid = load_map(MAPS / "swampofsorrows.map")
    assert (grid.width, grid.height) == (512, 512)
    assert grid.dangerous.sum() == 71672 + 3497  # S and W cells
    free = np.argwhere(~grid.blocked)
    rng = np.random.default_rng(0)
    lengths = []
    for _ in range(5):
        (ay, ax), (by, bx) = free[rng.choice(len(free), 2, replace=False)]
        start, goal = (int(ax), int(ay)), (int(bx), int(by))
        path = shortest_path(grid, start, goal)
        # The five pairs this seed draws are all connected (seen once; a None here is a change).
        assert path is not None, (start, goal)
        assert path[0] == start and path[-1] == goal
        assert all(grid.step_allowed(a, b) for a, b in zip(path, path[1:]))
        dx, dy = abs(goal[0] - start[0]), abs(goal[1] - start[1])
        assert path_length(path) >= max(dx, dy) + (math.sqrt(2) - 1) * min(dx, dy) - 1e-9  # octile distance
        lengths.append((path_length(path), start, goal))
    # The reference Dijkstra (it stops at the goal) on the two shortest: the others take seconds.
    for length, start, goal in sorted(lengths)[:2]:
        assert length == pytest.approx(dijkstra_length(grid, start, goal))
