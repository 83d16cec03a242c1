"""Grid workspaces: unit cells, blocked and dangerous cells, 4- or 8-connected moves, and the
zones that say what dangerous cells ask of the operators."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..model import SQRT2, Cell, Distribution, Need


@dataclass(frozen=True)
class Zone:
    """What a dangerous cell asks of the operators, as a lane's critical segment does: a
    ``skill`` (None: none), how many ``operators`` watch together, and a ``supervision``
    (a manual check when the robot leaves the zone; None: none)."""

    skill: str | None = None
    operators: int = 1
    supervision: Distribution | None = None

    @property
    def need(self) -> Need:
        return Need(self.skill, self.operators)


PLAIN = Zone()  # a dangerous cell of the paper: one operator, any skill, no check


@dataclass(frozen=True, eq=False)
class Grid:
    """A workspace of ``width`` x ``height`` unit cells; arrays are indexed [y, x].

    A grid whose dangerous cells are all plain has no ``zone`` array; otherwise ``zone``
    holds, per cell, 0 (not dangerous) or z >= 1, a dangerous cell asking for ``zones[z -
    1]``. Grids compare and hash by identity (searches cache on them), so they are never
    changed after they are made: the functions below return new ones.
    """

    width: int
    height: int
    blocked: np.ndarray    # bool (height, width): no robot may enter
    dangerous: np.ndarray  # bool (height, width): passable only under supervision
    connectivity: int = 8
    zone: np.ndarray | None = None  # int (height, width): 0, or the zone number (dangerous == zone > 0)
    zones: tuple[Zone, ...] = ()  # the zones' properties, distinct: zone number z is zones[z - 1]

    def zone_at(self, cell: Cell) -> Zone | None:
        """What the dangerous ``cell`` asks of the operators (None: the cell is not dangerous)."""
        x, y = cell
        if not self.dangerous[y, x]:
            return None
        return PLAIN if self.zone is None else self.zones[int(self.zone[y, x]) - 1]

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


class ZoneConflict(ValueError):
    """Two zones that a route can pass between without leaving danger ask for what one
    critical segment cannot hold. ``first`` (a dangerous rectangle's index) is the zone the
    message speaks of, ``second`` the other: an index, or -1 for the grid's own dangerous
    cells (a map's terrain); the message names them as a problem file does,
    ``dangerous[k]`` and ``terrain``."""

    def __init__(self, first: int, second: int, reason: str) -> None:
        super().__init__(reason)
        self.first, self.second, self.reason = first, second, reason


def _zone_name(index: int) -> str:
    return "terrain" if index < 0 else f"dangerous[{index}]"


def with_rectangles(grid: Grid, obstacles=(), dangerous=(), *, zones: Sequence[Zone | None] | None = None, terrain: Zone | None = None) -> Grid:
    """A copy of ``grid`` with inclusive cell rectangles [x0, y0, x1, y1] made blocked or dangerous.

    ``zones`` gives each dangerous rectangle its properties (None: plain), ``terrain`` those
    of the grid's own dangerous cells (a map's swamp and water). A cell in several zones asks
    for the most of them: the skill one of them names, the largest count, the check one of
    them has. Blocked cells are never dangerous.

    Raises
    ------
    ZoneConflict
        When zones that share cells name different skills or checks, or when one region of
        dangerous cells (cells a route passes between without leaving danger: one critical
        segment) would ask for two different skills.
    """
    blocked, danger = grid.blocked.copy(), grid.dangerous.copy()
    for x0, y0, x1, y1 in obstacles:
        blocked[y0 : y1 + 1, x0 : x1 + 1] = True
    zones = list(zones) if zones is not None else [None] * len(dangerous)
    if grid.zone is None and all(z in (None, PLAIN) for z in [*zones, terrain]):
        # Plain zones only: the paper's grid, no zone array at all.
        for x0, y0, x1, y1 in dangerous:
            danger[y0 : y1 + 1, x0 : x1 + 1] = True
        return Grid(grid.width, grid.height, blocked, danger & ~blocked, grid.connectivity)
    zone, table = _zone_cells(grid, dangerous, zones, terrain)
    zone[blocked] = 0
    _one_skill_per_region(grid.connectivity, zone, table, blocked)
    used = np.unique(zone[zone > 0])
    kept = tuple(table.zones[z - 1] for z in used.tolist())
    if all(z == PLAIN for z in kept):  # obstacles covered every zone with properties
        return Grid(grid.width, grid.height, blocked, zone > 0, grid.connectivity)
    # Numbered 1.. again, keeping only the zones obstacles left some cells of.
    renumber = np.zeros(len(table.zones) + 1, dtype=np.int64)
    renumber[used] = np.arange(1, len(used) + 1)
    dtype = np.uint8 if len(kept) < 2**8 else np.uint16 if len(kept) < 2**16 else np.int32
    zone = renumber[zone].astype(dtype)
    zone.flags.writeable = False
    return Grid(grid.width, grid.height, blocked, zone > 0, grid.connectivity, zone, kept)


@dataclass
class _ZoneTable:
    """Zones met so far while combining rectangles, with where each got its skill and check."""

    zones: list[Zone]
    skill_from: list[int]
    check_from: list[int]

    def number(self, zone: Zone, skill_from: int, check_from: int) -> int:
        if zone not in self.zones:
            self.zones.append(zone)
            self.skill_from.append(skill_from)
            self.check_from.append(check_from)
        return self.zones.index(zone) + 1


def _zone_cells(grid: Grid, rectangles, zones: list[Zone | None], terrain: Zone | None) -> tuple[np.ndarray, _ZoneTable]:
    """The zone number of every cell before obstacles, and the zones' table."""
    table = _ZoneTable([], [], [])
    zone = np.zeros((grid.height, grid.width), dtype=np.int32)
    if grid.zone is not None:  # a grid that has zones already keeps them
        for z, old in enumerate(grid.zones, start=1):
            zone[grid.zone == z] = table.number(old, -1, -1)
    elif grid.dangerous.any():
        zone[grid.dangerous] = table.number(terrain or PLAIN, -1, -1)
    for index, ((x0, y0, x1, y1), new) in enumerate(zip(rectangles, zones, strict=True)):
        new = new or PLAIN
        region = zone[y0 : y1 + 1, x0 : x1 + 1]
        merged = {0: table.number(new, index, index)}
        for old in np.unique(region).tolist():
            if old == 0:
                continue
            before, k = table.zones[old - 1], old - 1
            for what, mine, theirs, source in (
                ("skill", new.skill, before.skill, table.skill_from[k]),
                ("check", new.supervision, before.supervision, table.check_from[k]),
            ):
                if mine is not None and theirs is not None and mine != theirs:
                    asked = f"the skills {theirs!r} and {mine!r}" if what == "skill" else "two different supervision checks"
                    raise ZoneConflict(index, source, f"shares cells with {_zone_name(source)}: a cell cannot ask for {asked}")
            combined = Zone(
                new.skill or before.skill, max(new.operators, before.operators),
                new.supervision or before.supervision,
            )
            merged[old] = table.number(
                combined,
                index if new.skill is not None else table.skill_from[k],
                index if new.supervision is not None else table.check_from[k],
            )
        lookup = np.arange(len(table.zones) + 1)
        for before_number, after_number in merged.items():
            lookup[before_number] = after_number
        region[...] = lookup[region]
    return zone, table


def _one_skill_per_region(connectivity: int, zone: np.ndarray, table: _ZoneTable, blocked: np.ndarray) -> None:
    """Refuse a region of dangerous cells that asks for two skills: a route through it is one
    critical segment, and a segment asks for one skill (plus the robot's type)."""
    skilled = [z for z, entry in enumerate(table.zones, start=1) if entry.skill is not None and (zone == z).any()]
    if len({table.zones[z - 1].skill for z in skilled}) < 2:
        return
    from scipy import ndimage  # only for grids with zones of several skills

    labels, _ = ndimage.label(zone > 0)  # 4-connected regions
    if connectivity == 8:
        labels = _join_diagonals(labels, blocked)
    seen: dict[int, int] = {}
    for z in skilled:
        for region in np.unique(labels[zone == z]).tolist():
            other = seen.setdefault(region, z)
            if table.zones[other - 1].skill != table.zones[z - 1].skill:
                first, second = table.skill_from[z - 1], table.skill_from[other - 1]
                if first < 0:  # speak of the rectangle, not of the map's terrain
                    first, second, z, other = second, first, other, z
                raise ZoneConflict(
                    first, second,
                    f"asks for the skill {table.zones[z - 1].skill!r} and joins {_zone_name(second)}, which asks for "
                    f"{table.zones[other - 1].skill!r}, without a safe cell between them: a route through both is one "
                    "critical segment, which asks for one skill",
                )


def _join_diagonals(labels: np.ndarray, blocked: np.ndarray) -> np.ndarray:
    """Labels of 4-connected regions merged across the diagonal moves a robot may make
    (both cells beside the move unblocked: no corner cutting)."""
    parent = np.arange(labels.max() + 1)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = int(parent[a])
        return a

    free = ~blocked
    for a, b, side1, side2 in (
        (labels[:-1, :-1], labels[1:, 1:], free[:-1, 1:], free[1:, :-1]),  # down-right
        (labels[:-1, 1:], labels[1:, :-1], free[:-1, :-1], free[1:, 1:]),  # down-left
    ):
        joined = (a > 0) & (b > 0) & (a != b) & side1 & side2
        for u, v in zip(a[joined].tolist(), b[joined].tolist()):
            ru, rv = find(u), find(v)
            if ru != rv:
                parent[max(ru, rv)] = min(ru, rv)
    roots = np.array([find(k) for k in range(len(parent))])
    return roots[labels]
