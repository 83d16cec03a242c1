"""The Table I figure: time saved by re-planning per (robots, operators) cell, ours beside
the paper's published numbers."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from ..errors import InputError
from ..files import read_bytes
from ..io import write_atomic
from .figures import DPI

SERIES = (
    ("paper_savings", "paper (published): re-planning over RRT*", "#bab0ac"),
    ("savings_paper_over_rrt", "ours: paper's re-planning over RRT*", "#4e79a7"),
    ("savings_sipp_over_exact", "ours: sipp over exact schedule", "#76b7b2"),
    ("savings_joint_over_exact", "ours: joint over exact schedule", "#59a14f"),
)
SIZE = (11.0, 4.5)


def _value(row: Mapping, key: str) -> float:
    value = row.get(key)
    if value in (None, ""):
        return math.nan
    return float(value)


def read_table1_csv(path: str | os.PathLike[str]) -> list[dict[str, str]]:
    """Rows of a ``table1.csv`` written by ``attnplan experiment table1``."""
    text = read_bytes(path).decode("utf-8", errors="replace")
    rows = list(csv.DictReader(text.splitlines()))
    missing = [k for k, _, _ in SERIES if rows and k not in rows[0]]
    if not rows or missing or "robots" not in rows[0]:
        raise InputError(f"{path}: not a table1.csv (no rows, or no column {missing[0] if missing else 'robots'!r})")
    return rows


def save_table1_figure(rows: Sequence[Mapping], path: str | os.PathLike[str]) -> None:
    """Grouped bars, one group per cell; NA where the paper's RRT* found no solution."""
    labels = [f"{int(float(r['robots']))} robots\n{int(float(r['operators']))} op." for r in rows]
    x = np.arange(len(rows))
    width = 0.8 / len(SERIES)
    fig = Figure(figsize=SIZE, dpi=DPI, layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    for k, (key, label, color) in enumerate(SERIES):
        values = np.array([_value(r, key) for r in rows])
        offset = (k - (len(SERIES) - 1) / 2) * width
        ax.bar(x + offset, np.nan_to_num(values), width, label=label, color=color, edgecolor="black", linewidth=0.4)
        for xi, v in zip(x + offset, values, strict=True):
            if math.isnan(v):
                ax.text(xi, 0.05, "NA", ha="center", va="bottom", fontsize=6, rotation=90)
    ax.set_xticks(x, labels, fontsize=7)
    ax.set_ylabel("mean time saved (s)")
    ax.set_title("Table I: time saved by re-planning around dangerous regions")
    ax.axhline(0, color="black", linewidth=0.6)
    ax.legend(fontsize=7, loc="upper left")

    def write(handle):
        fig.savefig(handle, format=os.fspath(path).rsplit(".", 1)[-1].lower(), dpi=DPI)

    write_atomic(path, write, binary=True)
