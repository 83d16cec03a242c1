"""Summaries of a results store: tables (markdown, CSV) and the data behind the figures.

Per group of runs with the same robots, operators, solver and re-planning mode: how many
runs, how many found a plan, mean and median makespan, mean optimality gap (makespan against
the plan's own proven bound) and mean seconds. Per (robots, operators): the mean time that
each re-planning mode saved over waiting for operators on the shortest routes, as the paper's
Table I reports it. Every re-planning run records that saving against its own no-re-planning
schedule (same scenario, scheduler and seed), so the measure is paired by construction.
"""

from __future__ import annotations

import csv
import io
import math
import statistics
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from ..io import write_atomic
from .store import StoredRun
from ..workspace.replan import REPLAN_MODES
from .table1 import PAPER_SAVINGS


@dataclass(frozen=True)
class GroupSummary:
    robots: int
    operators: int
    solver: str
    replan: str
    runs: int
    solved: int
    optimal: int
    mean_makespan: float
    median_makespan: float
    mean_gap: float
    mean_seconds: float

    @property
    def method(self) -> str:
        return self.solver if self.replan == "none" else f"{self.solver}+{self.replan}"


@dataclass(frozen=True)
class SavingsRow:
    robots: int
    operators: int
    # method label -> (mean time saved, runs with a saving measured)
    savings: dict[str, tuple[float, int]]
    paper: float | None  # the paper's published Table I number, where it has one


def summarize(runs: list[StoredRun]) -> list[GroupSummary]:
    """One summary per (robots, operators, solver, replan), sorted."""
    groups: dict[tuple[int, int, str, str], list[StoredRun]] = defaultdict(list)
    for run in runs:
        groups[(run.robots, run.operators, run.solver, run.replan)].append(run)
    out = []
    for (robots, operators, solver, mode), members in sorted(groups.items(), key=lambda item: (item[0][0], item[0][1], *_order(*item[0][2:]))):
        solved = [r for r in members if r.solved]
        makespans = [r.makespan for r in solved if r.makespan is not None]
        gaps = [g for g in (r.gap for r in solved) if g is not None]
        out.append(GroupSummary(
            robots, operators, solver, mode, len(members), len(solved), sum(r.status == "optimal" for r in solved),
            _mean(makespans), statistics.median(makespans) if makespans else math.nan, _mean(gaps),
            _mean([r.seconds for r in members]),
        ))
    return out


def savings_table(runs: list[StoredRun]) -> list[SavingsRow]:
    """Mean time saved by each re-planning method per (robots, operators); empty when the
    runs have no re-planning mode."""
    cells: dict[tuple[int, int], dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    methods = sorted({(r.solver, r.replan) for r in runs if r.replan != "none"}, key=lambda m: _order(*m))
    if not methods:
        return []
    for run in runs:
        cells[(run.robots, run.operators)]  # every cell gets a row, even with no solved run
        if run.replan != "none" and run.solved and run.time_saved is not None:
            cells[(run.robots, run.operators)][f"{run.replan} over {run.solver}"].append(run.time_saved)
    labels = [f"{mode} over {solver}" for solver, mode in methods]
    has_paper = ("rrt", "paper") in methods
    rows = []
    for (robots, operators), by_method in sorted(cells.items()):
        rows.append(SavingsRow(
            robots, operators, {label: (_mean(by_method.get(label, [])), len(by_method.get(label, []))) for label in labels},
            PAPER_SAVINGS.get((robots, operators)) if has_paper else None,
        ))
    return rows


def summary_markdown(groups: list[GroupSummary], savings: list[SavingsRow], *, title: str) -> str:
    lines = [f"# {title}", ""]
    lines += [
        "| robots | operators | method | runs | solved | optimal | mean makespan | median makespan | mean gap | mean seconds |",
        "|---:|---:|:---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for g in groups:
        lines.append(
            f"| {g.robots} | {g.operators} | {g.method} | {g.runs} | {g.solved} | {g.optimal} | {_fmt(g.mean_makespan, 2)} | "
            f"{_fmt(g.median_makespan, 2)} | {_fmt(100 * g.mean_gap, 2)}% | {_fmt(g.mean_seconds, 2)} |"
        )
    if savings:
        labels = list(savings[0].savings)
        paper = any(row.paper is not None for row in savings) or any(k == "paper over rrt" for k in labels)
        lines += [
            "",
            "## Time saved by re-planning (Table I style)",
            "",
            "Mean time each re-planning mode saved over the same scheduler on the shortest routes, "
            "over the runs that found a plan (their number in parentheses)." + (" `paper (published)`: Zanlongo et al., IRC 2018, Table I." if paper else ""),
            "",
        ]
        header = ["robots", "operators", *(["paper (published)"] if paper else []), *labels]
        lines += ["| " + " | ".join(header) + " |", "|" + "---:|" * len(header)]
        for row in savings:
            published = ("NA" if row.paper is None else _fmt(row.paper)) + " | " if paper else ""
            cells = " | ".join(f"{_fmt(mean)} ({n})" for mean, n in row.savings.values())
            lines.append(f"| {row.robots} | {row.operators} | {published}{cells} |")
    return "\n".join(lines) + "\n"


def summary_csv(groups: list[GroupSummary]) -> str:
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(["robots", "operators", "solver", "replan", "runs", "solved", "optimal", "mean_makespan",
                     "median_makespan", "mean_gap", "mean_seconds"])
    for g in groups:
        writer.writerow([g.robots, g.operators, g.solver, g.replan, g.runs, g.solved, g.optimal,
                         *(_csv(v) for v in (g.mean_makespan, g.median_makespan, g.mean_gap, g.mean_seconds))])
    return out.getvalue()


def savings_csv(savings: list[SavingsRow]) -> str:
    out = io.StringIO()
    writer = csv.writer(out)
    labels = list(savings[0].savings) if savings else []
    writer.writerow(["robots", "operators", "paper_published", *(f"savings_{k.replace(' ', '_')}" for k in labels),
                     *(f"runs_{k.replace(' ', '_')}" for k in labels)])
    for row in savings:
        writer.writerow([row.robots, row.operators, _csv(row.paper), *(_csv(m) for m, _ in row.savings.values()),
                         *(n for _, n in row.savings.values())])
    return out.getvalue()


def write_report(runs: list[StoredRun], folder: str | Path, *, title: str, figures: bool = True) -> list[Path]:
    """Write ``summary.md``, ``summary.csv``, ``savings.csv`` (when re-planning was swept) and
    the figures into ``folder``; return the paths written."""
    folder = Path(folder)
    groups, savings = summarize(runs), savings_table(runs)
    written = []
    for name, text in (("summary.md", summary_markdown(groups, savings, title=title)), ("summary.csv", summary_csv(groups)),
                       *((("savings.csv", savings_csv(savings)),) if savings else ())):
        write_atomic(folder / name, lambda handle, text=text: handle.write(text))
        written.append(folder / name)
    if figures and groups:
        from ..plotting.sweep import plot_makespans, plot_savings

        written.append(plot_makespans(groups, folder / "makespans.png", title=title))
        if savings:
            written.append(plot_savings(savings, folder / "savings.png", title=title))
    return written


def _order(solver: str, mode: str) -> tuple:
    """Methods in reading order: by solver, then none, paper, sipp, joint (the modes' order)."""
    return (solver, REPLAN_MODES.index(mode) if mode in REPLAN_MODES else len(REPLAN_MODES), mode)


def _mean(values: list[float]) -> float:
    return statistics.fmean(values) if values else math.nan


def _fmt(x: float | None, digits: int = 3) -> str:
    if x is None or math.isnan(x):
        return "-"
    if abs(x) < 0.5 * 10**-digits:
        x = 0.0  # no "-0.000" from rounding noise
    return f"{x:.{digits}f}"


def _csv(x: float | None) -> str | float:
    return "" if x is None or math.isnan(x) else round(x, 6)
