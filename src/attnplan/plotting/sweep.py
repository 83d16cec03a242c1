"""Figures of a sweep's summary: makespan per method over robots, and re-planning savings.

They take the report's summary objects (``experiments.report``), never the database.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never a window from a batch job
import matplotlib.pyplot as plt  # noqa: E402

from ..files import write_atomic  # noqa: E402
from .style import robot_color  # noqa: E402


def _save(fig, path: str | Path) -> None:
    """Write a PNG through the package's one writer (atomic, regular files only), then free it."""
    try:
        write_atomic(path, lambda handle: fig.savefig(handle, format="png", dpi=120), binary=True)
    finally:
        plt.close(fig)


def plot_makespans(groups, path: str | Path, *, title: str = "") -> Path:
    """One panel per operator count: mean makespan (median as a marker) of each method over robots.

    ``groups`` are :class:`attnplan.experiments.report.GroupSummary` objects.
    """
    path = Path(path)
    operators = sorted({g.operators for g in groups})
    # The report's order; a method run with different settings (sizes, time limits) is one
    # line per setting, never one line through both.
    methods = list(dict.fromkeys(g.label for g in groups))
    # A method keeps its colour in every panel (the robot palette: distinct, colour-blind first).
    colours = {m: robot_color(i) for i, m in enumerate(methods)}
    fig, axes = plt.subplots(1, len(operators), figsize=(3.2 * len(operators) + 1.5, 3.2), sharey=True, squeeze=False)
    for ax, p in zip(axes[0], operators, strict=True):
        for method in methods:
            rows = sorted((g for g in groups if g.operators == p and g.label == method), key=lambda g: g.robots)
            rows = [g for g in rows if not math.isnan(g.mean_makespan)]
            if not rows:
                continue
            xs = [g.robots for g in rows]
            ax.plot(xs, [g.mean_makespan for g in rows], "-o", color=colours[method], label=method, markersize=4)
            ax.plot(xs, [g.median_makespan for g in rows], "x", color=colours[method], markersize=5)
        ax.set_xticks(sorted({g.robots for g in groups}))
        ax.set_title(f"{p} operator{'s' if p != 1 else ''}")
        ax.set_xlabel("robots")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("makespan (s): mean, x median")
    handles, labels = axes[0][0].get_legend_handles_labels()
    for ax in axes[0][1:]:
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            if label not in labels:
                handles.append(h)
                labels.append(label)
    fig.legend(handles, labels, loc="center right", fontsize=8, frameon=False)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 1 - 1.4 / fig.get_figwidth(), 1))
    _save(fig, path)
    return path


def plot_savings(savings, path: str | Path, *, title: str = "") -> Path:
    """Grouped bars: mean time saved by each re-planning method per (robots, operators) cell,
    with the paper's published Table I value as a black tick where it has one.

    ``savings`` are :class:`attnplan.experiments.report.SavingsRow` objects.
    """
    path = Path(path)
    labels = list(savings[0].savings) if savings else []
    width = 0.8 / max(1, len(labels))
    fig, ax = plt.subplots(figsize=(max(5.0, 0.6 * len(savings) * max(1, len(labels)) / 2 + 2), 3.4))
    for k, label in enumerate(labels):
        xs = [i + (k - (len(labels) - 1) / 2) * width for i in range(len(savings))]
        ys = [0.0 if math.isnan(row.savings[label][0]) else row.savings[label][0] for row in savings]
        ax.bar(xs, ys, width=width, color=robot_color(k), label=label)
    published = [(i, row.paper) for i, row in enumerate(savings) if row.paper is not None]
    if published:
        ax.plot([i for i, _ in published], [v for _, v in published], "_", color="black", markersize=14, mew=2, label="paper (published)")
    ax.set_xticks(range(len(savings)), [f"{row.robots}r/{row.operators}p" + "".join(f" {v}" for _, v in row.variant) for row in savings], rotation=45, fontsize=8)
    ax.set_ylabel("mean time saved (s)")
    ax.set_xlabel("robots / operators")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, frameon=False)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    _save(fig, path)
    return path
