"""Moving AI grid maps (``type octile``): `.` and `G` free; `@`, `O`, `T` blocked; `S`, `W` dangerous.

The League of Robot Runners' maps are of the same format with other meanings: `E` (emitter)
and `S` (service point) are free cells there, not swamp (``lorr``)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..files import read_bytes
from ..model import MAX_CELLS
from .grid import Grid

FREE, BLOCKED, DANGEROUS = set(".G"), set("@OT"), set("SW")
LORR_FREE = set(".GES")  # LoRR: E and S are traversable errand points

# A map file is its header, then at most MAX_CELLS characters plus a line end (CRLF) per row:
# read no more than that, so that a wrong path (a disk image, /dev/zero) costs nothing.
MAX_MAP_BYTES = 3 * MAX_CELLS + 2**16


def parse_map(text: str, source: str = "<map>", connectivity: int = 8, *, lorr: bool = False) -> Grid:
    """Parse the text of a Moving AI map (CRLF line ends accepted); ``lorr``: a LoRR map,
    whose `E` and `S` cells are free.

    Raises
    ------
    InputError
        Naming the file and the line for a bad header, a row of the wrong width or an
        unknown terrain character.
    """
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    header: dict[str, str] = {}
    row = 0
    for row, line in enumerate(lines):
        words = line.split()
        if not words:
            continue
        if words[0] == "map":
            break
        if len(words) != 2 or words[0] not in ("type", "height", "width"):
            raise InputError(f"{source}: line {row + 1}: expected 'type', 'height', 'width' or 'map', not {line.strip()!r}")
        header[words[0]] = words[1]
    else:
        raise InputError(f"{source}: no 'map' line: not a Moving AI map")
    for key in ("height", "width"):
        if key not in header or not header[key].isdigit() or int(header[key]) == 0:
            raise InputError(f"{source}: header needs a positive whole '{key}'")
    if header.get("type", "octile") != "octile":
        raise InputError(f"{source}: map type {header['type']!r} is not supported (only 'octile')")
    height, width = int(header["height"]), int(header["width"])
    if height * width > MAX_CELLS:
        # Checked before anything is allocated for the cells.
        raise InputError(f"{source}: header says {width} x {height} cells, which is too large (at most {MAX_CELLS:,})")
    body = lines[row + 1 :]
    while body and not body[-1].strip():
        body.pop()
    if len(body) != height:
        raise InputError(f"{source}: header says height {height} but the map has {len(body)} rows")
    bad = next((k for k, line in enumerate(body) if len(line) != width), None)
    if bad is not None:
        raise InputError(f"{source}: line {row + 2 + bad}: row has {len(body[bad])} cells, header says width {width}")
    # One byte per cell (a character array of Python strings would take 60 bytes a cell).
    encoded = "".join(body).encode("ascii", errors="replace")
    chars = np.frombuffer(encoded, dtype=np.uint8).reshape(height, width)
    free, danger = (LORR_FREE, set()) if lorr else (FREE, DANGEROUS)
    known = np.zeros(256, dtype=bool)
    known[[ord(c) for c in free | BLOCKED | danger]] = True
    unknown = ~known[chars]
    if unknown.any():
        y, x = map(int, np.argwhere(unknown)[0])
        raise InputError(f"{source}: line {row + 2 + y}, column {x + 1}: unknown terrain {body[y][x]!r}")
    blocked, dangerous = np.zeros(256, dtype=bool), np.zeros(256, dtype=bool)
    blocked[[ord(c) for c in BLOCKED]] = True
    dangerous[[ord(c) for c in danger]] = True
    return Grid(width, height, blocked[chars], dangerous[chars], connectivity)


def load_map(path: str | os.PathLike[str], connectivity: int = 8, *, lorr: bool = False) -> Grid:
    """Read a Moving AI ``.map`` file (``lorr``: a LoRR one, see :func:`parse_map`)."""
    path = Path(path)
    try:
        text = read_bytes(path, "map file", limit=MAX_MAP_BYTES).decode("ascii")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text map file") from None
    return parse_map(text, str(path), connectivity, lorr=lorr)
