"""The paper's Table I protocol: random environments; 2, 4, 8 robots; 1, 2, 4, 8 operators.

For every cell: the success rate and mean makespan of Attention RRT* (no re-planning), of the
exact scheduler (no re-planning), and of each re-planning mode, and the average time saved by
re-planning: ``paper`` over Attention RRT* (the paper's measure), ``sipp`` and ``joint`` over
exact scheduling.

There is one Table I path: ``attnplan experiment table1`` runs the shipped ``table1`` sweep
configuration (``configs/table1.yaml``) with its options mapped onto it (:func:`table1_config`)
through the sweep machinery, so its environments, seeds and runs are those of ``attnplan
experiment sweep table1``; this module only turns the stored runs into the table.
"""

from __future__ import annotations

import csv
import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError
from ..io import read_document, write_atomic
from .store import ResultStore, StoredRun
from .sweep import SweepConfig, SweepOutcome, SweepProgress, resolve_config, run_sweep, sweep_from_data

# Table I of Zanlongo et al. (IRC 2018): average savings of re-planning over Attention RRT*
# (None: no RRT* solution at all), and RRT*'s success rates where the paper gives them.
PAPER_SAVINGS = {
    (2, 1): 1.126, (2, 2): 0.0, (2, 4): 0.0, (2, 8): 0.0,
    (4, 1): 1.937, (4, 2): 3.402, (4, 4): 0.0, (4, 8): 0.0,
    (8, 1): None, (8, 2): 0.218, (8, 4): 5.284, (8, 8): 0.0,
}
PAPER_RRT_SUCCESS = {(8, 1): 0.0, (8, 2): 0.3, (8, 4): 0.6}
METHODS = ("rrt", "exact", "paper", "sipp", "joint")


@dataclass
class Cell:
    robots: int
    operators: int
    makespans: dict[str, list[float | None]] = field(default_factory=lambda: {m: [] for m in METHODS})

    def success(self, method: str) -> float:
        runs = self.makespans[method]
        return sum(v is not None for v in runs) / len(runs) if runs else math.nan

    def mean(self, method: str) -> float:
        values = [v for v in self.makespans[method] if v is not None]
        return statistics.fmean(values) if values else math.nan

    def savings(self, method: str, over: str) -> float:
        pairs = [(a, b) for a, b in zip(self.makespans[over], self.makespans[method], strict=True) if a is not None and b is not None]
        return statistics.fmean(a - b for a, b in pairs) if pairs else math.nan


# The sweep's (solver, replan) methods -> the table's names.
METHOD_OF = {("rrt", "none"): "rrt", ("exact", "none"): "exact", ("rrt", "paper"): "paper", ("exact", "sipp"): "sipp", ("exact", "joint"): "joint"}


def table1_config(
    *,
    environments: int = 10,
    robots: tuple[int, ...] = (2, 4, 8),
    operators: tuple[int, ...] = (1, 2, 4, 8),
    size: tuple[int, int] = (40, 40),
    samples: int = 25_000,
    time_limit: float = 10.0,
    seed: int = 0,
) -> SweepConfig:
    """The shipped ``table1`` sweep with these settings: environment k of a cell is seed
    ``seed + k`` (as ``seeds: {start: seed, count: environments}`` in the file)."""
    path = resolve_config("table1")
    data = dict(read_document(path))
    data.update(
        robots=list(robots), operators=list(operators), seeds={"start": seed, "count": environments},
        samples=samples, time_limit=time_limit, generator={**data["generator"], "size": f"{size[0]}x{size[1]}"},
    )
    try:
        return sweep_from_data(data, path)
    except InputError as exc:  # say what the user wrote (options), not the shipped file's name
        raise InputError(f"experiment table1: {str(exc).removeprefix(f'{path}: ')}") from None


def run_table1(
    config: SweepConfig,
    store: ResultStore,
    *,
    workers: int | None = None,
    progress: Callable[[SweepProgress], None] | None = None,
) -> tuple[list[Cell], SweepOutcome]:
    """Run ``config`` (from :func:`table1_config`) into ``store`` and read the cells back;
    every plan is checked (in the runs, by ``solve`` and ``replan``). Runs already stored are
    not run again."""
    outcome = run_sweep(config, store, workers=workers, progress=progress)
    return cells_from_runs(config, store.runs(config.name)), outcome


def cells_from_runs(config: SweepConfig, runs: list[StoredRun]) -> list[Cell]:
    """The table's cells from a sweep's stored runs, environments in seed order (so that the
    savings pair each method's run with the other method's run on the same environment)."""
    by_run = {(r.robots, r.operators, METHOD_OF[(r.solver, r.replan)], r.seed): r for r in runs if (r.solver, r.replan) in METHOD_OF}
    cells = []
    for m in config.robots:
        for p in config.operators:
            cell = Cell(m, p)
            for method in METHODS:
                for seed in config.seeds:
                    run = by_run.get((m, p, method, seed))
                    cell.makespans[method].append(None if run is None or not run.solved else run.makespan)
            cells.append(cell)
    return cells


def _fmt(x: float | None, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if abs(x) < 0.5 * 10**-digits:
        x = 0.0  # no "-0.000" from rounding noise
    return f"{x:.{digits}f}"


TABLE1_COLUMNS = (
    "robots", "operators", "paper_savings", "savings_paper_over_rrt", "savings_sipp_over_exact", "savings_joint_over_exact",
    *(f"success_{m}" for m in METHODS), *(f"makespan_{m}" for m in METHODS), "paper_rrt_success",
)


def table1_rows(cells: list[Cell]) -> list[dict[str, float | int | None]]:
    """One row per cell, keyed by :data:`TABLE1_COLUMNS` (the CSV's columns and the figure's data)."""
    rows = []
    for c in cells:
        key = (c.robots, c.operators)
        values = [
            c.robots, c.operators, PAPER_SAVINGS.get(key), c.savings("paper", "rrt"), c.savings("sipp", "exact"), c.savings("joint", "exact"),
            *(c.success(m) for m in METHODS), *(c.mean(m) for m in METHODS), PAPER_RRT_SUCCESS.get(key),
        ]
        rows.append(dict(zip(TABLE1_COLUMNS, values, strict=True)))
    return rows


def write_table1(cells: list[Cell], folder: str | Path, *, note: str = "") -> tuple[Path, Path]:
    """Write ``table1.md`` and ``table1.csv`` in ``folder`` (atomically) and return their paths."""
    folder = Path(folder)
    header = list(TABLE1_COLUMNS)
    rows = [list(row.values()) for row in table1_rows(cells)]

    def dump_csv(handle) -> None:
        writer = csv.writer(handle)
        writer.writerow(header)
        for row in rows:
            writer.writerow(["" if v is None or (isinstance(v, float) and math.isnan(v)) else (round(v, 6) if isinstance(v, float) else v) for v in row])

    lines = [
        "# Table I, reproduced",
        "",
        "Average time saved by re-planning, beside the paper's published numbers (Zanlongo et al., IRC 2018, "
        "Table I: savings of re-planning over Attention RRT*; NA where RRT* found no solution). Success rates and "
        "mean makespans per method; `-` where no run succeeded. " + note,
        "",
        "| robots | operators | paper: savings | ours: paper over RRT* | sipp over exact | joint over exact | RRT* success (paper) | RRT* | exact | paper | sipp | joint |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in cells:
        key = (c.robots, c.operators)
        published = PAPER_SAVINGS.get(key)
        paper_success = PAPER_RRT_SUCCESS.get(key)
        lines.append(
            f"| {c.robots} | {c.operators} | {'NA' if published is None else _fmt(published)} | {_fmt(c.savings('paper', 'rrt'))} | "
            f"{_fmt(c.savings('sipp', 'exact'))} | {_fmt(c.savings('joint', 'exact'))} | "
            f"{_fmt(100 * c.success('rrt'), 0)}% ({'100%' if paper_success is None else f'{100 * paper_success:.0f}%'}) | "
            + " | ".join(_fmt(c.mean(m), 2) for m in METHODS) + " |"
        )
    md, table_csv = folder / "table1.md", folder / "table1.csv"
    write_atomic(table_csv, dump_csv)
    write_atomic(md, lambda handle: handle.write("\n".join(lines) + "\n"))
    return md, table_csv


def describe(config: SweepConfig, seconds: float) -> str:
    """The protocol in one sentence, for the table's note."""
    width, height = config.size or (0, 0)
    return (
        f"{len(config.seeds)} environments per cell ({width}x{height} grids, {config.generator['dangerous']} dangerous and "
        f"{config.generator['obstacles']} blocked random rectangles, robots at 1 cell/s whose shortest routes cross danger; "
        f"seeds {config.seeds[0]}..{config.seeds[-1]}), RRT* with {config.samples} samples, {config.time_limit:g} s per run; "
        f"the shipped table1 sweep configuration, {seconds / 60:.1f} min on {time.strftime('%Y-%m-%d')}."
    )
