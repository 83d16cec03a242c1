"""Moving AI scenario files (``.scen``, version 1): the MAPF benchmarks' start/goal pairs.

Each row after the ``version 1`` line is tab-separated: bucket, map file, map width, map
height, start x, start y, goal x, goal y, optimal octile length. The benchmark protocol takes
the first K rows as K agents.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import InputError
from ..model import Cell
from .grid import Grid


@dataclass(frozen=True)
class ScenRow:
    """One start/goal pair of a scenario file, with the line it came from."""

    line: int
    bucket: int
    map: str
    width: int
    height: int
    start: Cell
    goal: Cell
    optimal: float


def parse_scen(text: str, source: str = "<scen>") -> list[ScenRow]:
    """The rows of a version-1 scenario file (CRLF accepted; blank lines ignored).

    Raises
    ------
    InputError
        Naming the file and line for a missing version line, a row without nine
        tab-separated fields, or a field that is not a number of the right kind.

    Examples
    --------
    >>> rows = parse_scen("version 1\\n0\\tm.map\\t8\\t8\\t1\\t2\\t5\\t2\\t4\\n")
    >>> rows[0].start, rows[0].goal, rows[0].optimal
    ((1, 2), (5, 2), 4.0)
    """
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    first = next((k for k, line in enumerate(lines) if line.strip()), None)
    if first is None or lines[first].split() != ["version", "1"]:
        raise InputError(f"{source}: line {1 if first is None else first + 1}: expected 'version 1' (a Moving AI scenario file)")
    rows = []
    for k in range(first + 1, len(lines)):
        line = lines[k]
        if not line.strip():
            continue
        fields = line.split("\t")
        if len(fields) != 9:
            raise InputError(f"{source}: line {k + 1}: expected 9 tab-separated fields, found {len(fields)}")
        try:
            bucket, width, height, sx, sy, gx, gy = (int(fields[i]) for i in (0, 2, 3, 4, 5, 6, 7))
            optimal = float(fields[8])
        except ValueError:
            raise InputError(f"{source}: line {k + 1}: bucket, width, height and coordinates must be whole numbers, the length a number") from None
        if not math.isfinite(optimal) or optimal < 0:
            raise InputError(f"{source}: line {k + 1}: optimal length {fields[8].strip()!r} must be a finite number >= 0")
        rows.append(ScenRow(k + 1, bucket, fields[1], width, height, (sx, sy), (gx, gy), optimal))
    return rows


def scen_agents(rows: list[ScenRow], agents: int, grid: Grid, source: str = "<scen>") -> list[tuple[Cell, Cell]]:
    """The first ``agents`` start/goal pairs, checked against the map they are used with.

    Raises
    ------
    InputError
        When the file has fewer rows, a row's map size differs from the grid, a start or
        goal lies outside the map or on a blocked cell, or two agents share a start or a goal;
        the message names the line.
    """
    if agents > len(rows):
        raise InputError(f"{source}: agents: {agents} asked for, but the file has only {len(rows)} rows")
    pairs: list[tuple[Cell, Cell]] = []
    starts: dict[Cell, int] = {}
    goals: dict[Cell, int] = {}
    for row in rows[:agents]:
        where = f"{source}: line {row.line}"
        if (row.width, row.height) != (grid.width, grid.height):
            raise InputError(f"{where}: map size {row.width}x{row.height} differs from the map's {grid.width}x{grid.height}")
        for what, cell in (("start", row.start), ("goal", row.goal)):
            if not grid.inside(cell):
                raise InputError(f"{where}: {what} {list(cell)} is outside the {grid.width}x{grid.height} map")
            if grid.is_blocked(cell):
                raise InputError(f"{where}: {what} {list(cell)} is on a blocked cell")
        for what, cell, seen in (("start", row.start, starts), ("goal", row.goal, goals)):
            if cell in seen:
                raise InputError(f"{where}: {what} {list(cell)} is also the {what} of line {seen[cell]}")
            seen[cell] = row.line
        pairs.append((row.start, row.goal))
    return pairs
