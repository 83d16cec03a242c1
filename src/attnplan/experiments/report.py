"""Summaries of a results store: tables (markdown, CSV) and the data behind the figures.

Per group of runs with the same robots, operators, solver and re-planning mode (and, when
the selected runs mix them, the same environment size or scenario file, time limit, samples
and CP-SAT workers: runs of different configurations are never averaged together): how many
runs, how many found a plan, mean and median makespan, mean optimality gap (makespan against
the plan's own proven bound) and mean seconds. Per (robots, operators): the mean time that
each re-planning mode saved over waiting for operators on the shortest routes, as the paper's
Table I reports it. Every re-planning run records that saving against its own no-re-planning
schedule (same scenario, scheduler and seed), so the measure is paired by construction.
"""

from __future__ import annotations

import csv
import io
import json
import math
import statistics
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError
from ..io import write_atomic
from .store import StoredRun
from ..planning.replan import REPLAN_MODES
from .table1 import PAPER_SAVINGS


# The first line of summary.md: how a later report knows the folder's files are its own.
MARKER = "<!-- written by attnplan experiment report; rewritten by the next report into this folder -->"
# Every file a report may write into its folder.
REPORT_FILES = ("summary.md", "summary.csv", "savings.csv", "makespans.png", "savings.png")
# Settings that split groups when they vary among the selected runs: column name -> value.
VARIANT_COLUMNS = ("environment", "time_limit", "samples", "exact_workers")


def _variant_values(run: StoredRun) -> dict[str, str | None]:
    try:
        settings = json.loads(run.settings) if run.settings else {}
    except ValueError:
        settings = {}
    return {
        "environment": run.size if run.size is not None else run.scenario_file,
        "time_limit": f"{run.time_limit:g}",
        "samples": None if settings.get("samples") is None else str(settings["samples"]),
        "exact_workers": None if settings.get("exact_workers") is None else str(settings["exact_workers"]),
    }


def varying_columns(runs: list[StoredRun]) -> tuple[str, ...]:
    """The settings that differ among ``runs`` (a setting that applies to some runs only,
    such as samples, varies when two runs it applies to differ)."""
    values: dict[str, set[str]] = defaultdict(set)
    for run in runs:
        for column, value in _variant_values(run).items():
            if value is not None:
                values[column].add(value)
    return tuple(c for c in VARIANT_COLUMNS if len(values[c]) > 1)


def _variant(run: StoredRun, columns: tuple[str, ...]) -> tuple[tuple[str, str], ...]:
    values = _variant_values(run)
    return tuple((c, values[c] if values[c] is not None else "-") for c in columns)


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
    # (column, value) of the settings that vary among the summarised runs; empty when none do
    variant: tuple[tuple[str, str], ...] = ()

    @property
    def method(self) -> str:
        return self.solver if self.replan == "none" else f"{self.solver}+{self.replan}"

    @property
    def label(self) -> str:
        """The method, and the varying settings: a figure's legend entry."""
        return self.method + (f" [{', '.join(v for _, v in self.variant)}]" if self.variant else "")


@dataclass(frozen=True)
class SavingsRow:
    robots: int
    operators: int
    # method label -> (mean time saved, runs with a saving measured)
    savings: dict[str, tuple[float, int]]
    paper: float | None  # the paper's published Table I number, where it has one
    variant: tuple[tuple[str, str], ...] = ()  # as GroupSummary.variant


def summarize(runs: list[StoredRun]) -> list[GroupSummary]:
    """One summary per (robots, operators, solver, replan) and varying settings, sorted."""
    columns = varying_columns(runs)
    groups: dict[tuple, list[StoredRun]] = defaultdict(list)
    for run in runs:
        groups[(run.robots, run.operators, run.solver, run.replan, _variant(run, columns))].append(run)
    out = []
    for (robots, operators, solver, mode, variant), members in sorted(
        groups.items(), key=lambda item: (item[0][0], item[0][1], *_order(*item[0][2:4]), _variant_order(item[0][4]))
    ):
        solved = [r for r in members if r.solved]
        makespans = [r.makespan for r in solved if r.makespan is not None]
        gaps = [g for g in (r.gap for r in solved) if g is not None]
        out.append(GroupSummary(
            robots, operators, solver, mode, len(members), len(solved), sum(r.status == "optimal" for r in solved),
            _mean(makespans), statistics.median(makespans) if makespans else math.nan, _mean(gaps),
            _mean([r.seconds for r in members]), variant,
        ))
    return out


def _variant_order(variant: tuple[tuple[str, str], ...]) -> tuple:
    """Numbers as numbers (time limit 2 before 10), the rest as text."""
    out = []
    for _, value in variant:
        try:
            out.append((0, float(value), ""))
        except ValueError:
            out.append((1, 0.0, value))
    return tuple(out)


def savings_table(runs: list[StoredRun]) -> list[SavingsRow]:
    """Mean time saved by each re-planning method per (robots, operators) and varying
    settings; empty when the runs have no re-planning mode."""
    cells: dict[tuple, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    methods = sorted({(r.solver, r.replan) for r in runs if r.replan != "none"}, key=lambda m: _order(*m))
    if not methods:
        return []
    columns = varying_columns(runs)
    for run in runs:
        cell = (run.robots, run.operators, _variant(run, columns))
        cells[cell]  # every cell gets a row, even with no solved run
        if run.replan != "none" and run.solved and run.time_saved is not None:
            cells[cell][f"{run.replan} over {run.solver}"].append(run.time_saved)
    labels = [f"{mode} over {solver}" for solver, mode in methods]
    has_paper = ("rrt", "paper") in methods
    rows = []
    for (robots, operators, variant), by_method in sorted(cells.items(), key=lambda item: (item[0][0], item[0][1], _variant_order(item[0][2]))):
        rows.append(SavingsRow(
            robots, operators, {label: (_mean(by_method.get(label, [])), len(by_method.get(label, []))) for label in labels},
            # The published numbers are for the paper's own setting; shown only for unmixed runs.
            PAPER_SAVINGS.get((robots, operators)) if has_paper and not variant else None,
            variant,
        ))
    return rows


def summary_markdown(groups: list[GroupSummary], savings: list[SavingsRow], *, title: str) -> str:
    lines = [f"# {title}", ""]
    extra = [c for c, _ in groups[0].variant] if groups else []
    if extra:
        lines += [f"The runs differ in {', '.join(c.replace('_', ' ') for c in extra)}: each value is its own group.", ""]
    lines += [
        "| robots | operators | method | " + "".join(f"{c.replace('_', ' ')} | " for c in extra)
        + "runs | solved | optimal | mean makespan | median makespan | mean gap | mean seconds |",
        "|---:|---:|:---|" + ":---|" * len(extra) + "---:|---:|---:|---:|---:|---:|---:|",
    ]
    for g in groups:
        lines.append(
            f"| {g.robots} | {g.operators} | {g.method} | " + "".join(f"{v} | " for _, v in g.variant)
            + f"{g.runs} | {g.solved} | {g.optimal} | {_fmt(g.mean_makespan, 2)} | "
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
        extra = [c for c, _ in savings[0].variant]
        header = ["robots", "operators", *(c.replace("_", " ") for c in extra), *(["paper (published)"] if paper else []), *labels]
        lines += ["| " + " | ".join(header) + " |", "|" + "---:|" * len(header)]
        for row in savings:
            published = ("NA" if row.paper is None else _fmt(row.paper)) + " | " if paper else ""
            cells = " | ".join(f"{_fmt(mean)} ({n})" for mean, n in row.savings.values())
            variant = "".join(f"{v} | " for _, v in row.variant)
            lines.append(f"| {row.robots} | {row.operators} | {variant}{published}{cells} |")
    return "\n".join(lines) + "\n"


def summary_csv(groups: list[GroupSummary]) -> str:
    out = io.StringIO()
    writer = csv.writer(out)
    extra = [c for c, _ in groups[0].variant] if groups else []
    writer.writerow(["robots", "operators", "solver", "replan", *extra, "runs", "solved", "optimal", "mean_makespan",
                     "median_makespan", "mean_gap", "mean_seconds"])
    for g in groups:
        writer.writerow([g.robots, g.operators, g.solver, g.replan, *(v for _, v in g.variant), g.runs, g.solved, g.optimal,
                         *(_csv(v) for v in (g.mean_makespan, g.median_makespan, g.mean_gap, g.mean_seconds))])
    return out.getvalue()


def savings_csv(savings: list[SavingsRow]) -> str:
    out = io.StringIO()
    writer = csv.writer(out)
    labels = list(savings[0].savings) if savings else []
    extra = [c for c, _ in savings[0].variant] if savings else []
    writer.writerow(["robots", "operators", *extra, "paper_published", *(f"savings_{k.replace(' ', '_')}" for k in labels),
                     *(f"runs_{k.replace(' ', '_')}" for k in labels)])
    for row in savings:
        writer.writerow([row.robots, row.operators, *(v for _, v in row.variant), _csv(row.paper), *(_csv(m) for m, _ in row.savings.values()),
                         *(n for _, n in row.savings.values())])
    return out.getvalue()


def check_report_folder(folder: Path) -> None:
    """Refuse a folder whose report files attnplan did not write (no marker in summary.md)."""
    summary = folder / "summary.md"
    if summary.exists():
        try:
            with open(summary, encoding="utf-8", errors="replace") as handle:
                first = handle.readline().rstrip("\n")
        except OSError as exc:
            raise InputError(f"{summary}: cannot read: {exc.strerror or exc}") from None
        if first == MARKER:
            return
        raise InputError(f"{summary}: not written by attnplan experiment report; refusing to overwrite it (use another folder, or force the overwrite)")
    for name in REPORT_FILES:
        if (folder / name).exists():
            raise InputError(f"{folder / name}: not written by attnplan experiment report (the folder has no report's summary.md); "
                             "refusing to overwrite it (use another folder, or force the overwrite)")


def write_report(runs: list[StoredRun], folder: str | Path, *, title: str, figures: bool = True, force: bool = False) -> list[Path]:
    """Write ``summary.md``, ``summary.csv``, ``savings.csv`` (when re-planning was swept) and
    the figures into ``folder``; return the paths written. Report files of an earlier report
    that this one does not write (savings of a sweep without re-planning, figures with
    ``figures=False``) are removed, so the folder never mixes two reports.

    Raises
    ------
    InputError
        The folder holds report files attnplan did not write (unless ``force``).
    """
    folder = Path(folder)
    if not force:
        check_report_folder(folder)
    groups, savings = summarize(runs), savings_table(runs)
    written = []
    for name, text in (("summary.md", MARKER + "\n" + summary_markdown(groups, savings, title=title)), ("summary.csv", summary_csv(groups)),
                       *((("savings.csv", savings_csv(savings)),) if savings else ())):
        write_atomic(folder / name, lambda handle, text=text: handle.write(text))
        written.append(folder / name)
    if figures and groups:
        from ..plotting.sweep import plot_makespans, plot_savings

        written.append(plot_makespans(groups, folder / "makespans.png", title=title))
        if savings:
            written.append(plot_savings(savings, folder / "savings.png", title=title))
    for name in REPORT_FILES:
        stale = folder / name
        if stale not in written and stale.is_file():
            stale.unlink()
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
