"""One results file per bench script: its header, its markdown tables, and writing it.

Every script in bench/ writes bench/results/NAME.md (and NAME.json where it keeps the raw
numbers) through this module, so that every results file states the same facts about how
it was made: the script and its command line, the date, attnplan's commit, the machine
(cores, CPU model) and the versions of Python and of the libraries that set the numbers.

    lines = header("Sweep engines", "Medians of 3.", libraries=("dask", "distributed"))
    lines += [""] + table(["sweep", "runs", "wall s"], [("solve", 80, 0.351)], digits=2)
    write("sweep", lines)

The scripts run as ``python bench/NAME.py``, so bench/ is on the path and they import this
module as ``results_file``.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import platform
import shlex
import statistics
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
# The libraries every part of attnplan leans on: their versions move the numbers of any bench.
KEY_LIBRARIES = ("numpy", "numba", "ortools")
NAMES = {"ortools": "OR-Tools"}


def _git(*args: str) -> str:
    done = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True)
    return done.stdout.strip() if done.returncode == 0 else ""


def _code_at_start() -> str:
    commit = _git("rev-parse", "--short", "HEAD") or "unknown"
    dirty = _git("status", "--porcelain", "--", "src", "bench", ":(exclude)bench/results")
    return f"at commit {commit}" + (" with uncommitted changes" if dirty else "")


# Taken when the script starts, not when it writes: commits land while a long run goes on.
# Worker processes a script spawns import this module too, but never write: no git for them.
CODE = _code_at_start() if multiprocessing.parent_process() is None else ""


def script() -> str:
    """The running script, relative to the repository: 'bench/sweep.py'."""
    path = Path(sys.argv[0]).resolve()
    return str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path)


def command() -> str:
    """The command line that ran this script, as a user would type it."""
    return shlex.join(["python", script(), *sys.argv[1:]])


def cpu_model() -> str:
    """The processor's name (Linux: /proc/cpuinfo), else its architecture."""
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def version(library: str) -> str:
    """'OR-Tools 9.15.6755', or 'ompl not installed'."""
    try:
        return f"{NAMES.get(library, library)} {metadata.version(library)}"
    except metadata.PackageNotFoundError:
        return f"{NAMES.get(library, library)} not installed"


def machine(libraries: Sequence[str] = (), note: str = "") -> str:
    """'2 cores (Intel Xeon; shared with other work), Python 3.11.7, numpy 2.4.6, ...'."""
    cores = f"{os.cpu_count()} cores ({cpu_model()}{'; ' + note if note else ''})"
    wanted = list(dict.fromkeys([*KEY_LIBRARIES, *libraries]))
    return ", ".join([cores, f"Python {platform.python_version()}", *map(version, wanted)])


def written_by(libraries: Sequence[str] = (), note: str = "", code: str | None = None) -> str:
    """The sentence that opens every results file: who wrote it, when, on what.

    Parameters
    ----------
    libraries : the versions to state beyond KEY_LIBRARIES (distribution names).
    note : said of the cores, e.g. what shared them.
    code : what was measured, when not attnplan as it was at the start (CODE, 'at commit
        6e12f46'): it follows 'attnplan'.
    """
    return (f"Written by `{script()}` on {time.strftime('%Y-%m-%d %H:%M')} (`{command()}`; attnplan {code or CODE}): "
            f"{machine(libraries, note)}.")


def header(title: str, *particulars: str, libraries: Sequence[str] = (), note: str = "", code: str | None = None) -> list[str]:
    """The title and the opening paragraph: `written_by`, then the script's own particulars
    (runs, seeds, what was measured), each a sentence or more."""
    return [f"# {title}", "", " ".join([written_by(libraries, note, code), *particulars])]


def number(value: float | None, digits: int = 3) -> str:
    """``value`` with ``digits`` decimals; '-' for nothing measured (None or NaN)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}"


def percent(fraction: float | None, digits: int = 1) -> str:
    """'12.3%' for 0.123; '-' for nothing measured."""
    shown = number(None if fraction is None else 100 * fraction, digits)
    return shown if shown == "-" else shown + "%"


def median(values: Iterable[float | None]) -> float:
    """The median of the values measured (None skipped); NaN when there are none."""
    present = [v for v in values if v is not None]
    return statistics.median(present) if present else math.nan


def ratio(numerator: float | None, denominator: float | None) -> float:
    """numerator / denominator; NaN when either is missing or the denominator is 0."""
    if numerator is None or denominator is None or denominator == 0 or math.isnan(denominator):
        return math.nan
    return numerator / denominator


def _is_number(cell: object) -> bool:
    return isinstance(cell, (int, float)) and not isinstance(cell, bool)


def table(columns: Sequence[str], rows: Iterable[Sequence | Mapping], *, align: str = "",
          digits: int | Mapping[str, int] = 3) -> list[str]:
    """A markdown table: its header, its rule and one line per row.

    Parameters
    ----------
    columns : the column titles.
    rows : sequences of cells in column order, or mappings from column title to cell.
        A str cell is shown as it is, None and NaN as '-', a float with its column's
        ``digits``, an int as it is unless its column is named in ``digits``.
    align : one letter per column, ``l`` (text) or ``r`` (numbers). Without it a column is
        right-aligned when all its cells are numbers.
    digits : decimals of float cells, for every column, or per column title (3 for the
        others): a column named there is a column of measures, its ints shown alike.
    """
    rows = [[row.get(c) for c in columns] if isinstance(row, Mapping) else list(row) for row in rows]
    for row in rows:
        if len(row) != len(columns):
            raise ValueError(f"a row of {len(row)} cells in a table of {len(columns)} columns: {row}")
    if not align:
        align = "".join("r" if rows and all(_is_number(r[k]) or r[k] is None for r in rows) else "l" for k in range(len(columns)))
    if len(align) != len(columns) or set(align) - {"l", "r"}:
        raise ValueError(f"align {align!r}: one letter, l or r, per column of {list(columns)}")

    def shown(cell: object, column: str) -> str:
        if isinstance(cell, str):
            return cell
        if isinstance(digits, Mapping) and column in digits and _is_number(cell):
            return number(float(cell), digits[column])
        if isinstance(cell, float) or cell is None:
            return number(cell, digits if isinstance(digits, int) else 3)
        return str(cell)

    lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---:" if a == "r" else "---" for a in align) + "|"]
    lines += ["| " + " | ".join(shown(cell, column) for cell, column in zip(row, columns)) + " |" for row in rows]
    return lines


def write(name: str, lines: Sequence[str], *, data: object = None, output: Path | None = None) -> Path:
    """Write bench/results/NAME.md (or ``output``) and, with ``data``, the raw numbers as
    JSON beside it (NAME.json); returns the markdown file's path."""
    path = Path(output) if output is not None else RESULTS / f"{name}.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines).rstrip("\n") + "\n")
    if data is not None:
        path.with_suffix(".json").write_text(json.dumps(data, indent=1) + "\n")
    return path
