"""Merge Table I runs over disjoint cells (run in parallel) into bench/results/table1.{md,csv}.

    attnplan experiment table1 --robots 2 4 --time-limit 5 -o A &
    attnplan experiment table1 --robots 8 --operators 1 2 --time-limit 5 -o B &
    attnplan experiment table1 --robots 8 --operators 4 8 --time-limit 5 -o C &
    wait; python bench/merge_table1.py A B C

Cells are independent and seeded, so the merge equals one run over every cell.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

RESULTS = Path(__file__).parent / "results"
ROW = re.compile(r"^\| \d")


def main(folders: list[str]) -> int:
    mds = [(Path(f) / "table1.md").read_text().splitlines() for f in folders]
    csvs = [(Path(f) / "table1.csv").read_text().splitlines() for f in folders]
    head = [line for line in mds[0] if not ROW.match(line)]
    while head and not head[-1].strip():
        head.pop()
    note = f" Merged from {len(folders)} runs over disjoint cells, run in parallel (`bench/merge_table1.py`)."
    # Each run's own duration says little about the whole: keep only its date.
    head = [re.sub(r"; [0-9.]+ min on (\S+)\.", r"; on \1.", line) + note if line.startswith("Average time saved") else line for line in head]
    rows = [line for md in mds for line in md if ROW.match(line)]
    rows.sort(key=lambda line: tuple(int(v) for v in line.split("|")[1:3]))
    (RESULTS / "table1.md").write_text("\n".join(head + rows) + "\n")
    body = sorted((line for c in csvs for line in c[1:] if line), key=lambda line: tuple(int(v) for v in line.split(",")[:2]))
    (RESULTS / "table1.csv").write_text("\n".join([csvs[0][0], *body]) + "\n")
    print((RESULTS / "table1.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
