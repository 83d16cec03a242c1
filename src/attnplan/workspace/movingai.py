"""Moving AI grid maps (``type octile``): `.` and `G` free; `@`, `O`, `T` blocked; `S`, `W` dangerous."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..files import read_bytes
from .grid import Grid

FREE, BLOCKED, DANGEROUS = set(".G"), set("@OT"), set("SW")


def parse_map(text: str, source: str = "<map>", connectivity: int = 8) -> Grid:
    """Parse the text of a Moving AI map (CRLF line ends accepted).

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
    body = lines[row + 1 :]
    while body and not body[-1].strip():
        body.pop()
    if len(body) != height:
        raise InputError(f"{source}: header says height {height} but the map has {len(body)} rows")
    chars = np.array([list(line) for line in body]) if all(len(line) == width for line in body) else None
    if chars is None:
        bad = next(k for k, line in enumerate(body) if len(line) != width)
        raise InputError(f"{source}: line {row + 2 + bad}: row has {len(body[bad])} cells, header says width {width}")
    known = FREE | BLOCKED | DANGEROUS
    unknown = ~np.isin(chars, list(known))
    if unknown.any():
        y, x = map(int, np.argwhere(unknown)[0])
        raise InputError(f"{source}: line {row + 2 + y}, column {x + 1}: unknown terrain {str(chars[y, x])!r}")
    return Grid(width, height, np.isin(chars, list(BLOCKED)), np.isin(chars, list(DANGEROUS)), connectivity)


def load_map(path: str | os.PathLike[str], connectivity: int = 8) -> Grid:
    """Read a Moving AI ``.map`` file."""
    path = Path(path)
    try:
        text = read_bytes(path, "map file").decode("ascii")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text map file") from None
    return parse_map(text, str(path), connectivity)
