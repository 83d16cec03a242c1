"""The paper's Table I protocol: random environments; 2, 4, 8 robots; 1, 2, 4, 8 operators.

For every cell: the success rate and mean makespan of Attention RRT* (no re-planning), of the
exact scheduler (no re-planning), and of each re-planning mode, and the average time saved by
re-planning: ``paper`` over Attention RRT* (the paper's measure), ``sipp`` and ``joint`` over
exact scheduling. Seeded: the same arguments give the same environments and plans.
"""

from __future__ import annotations

import csv
import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import NoPlanFoundError
from ..io import problem_from_data, write_atomic
from ..planning.planner import solve
from ..workspace.generate import random_scenario_data
from ..planning.replan import replan
from ..workspace.routing import shortest_routes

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


def run_table1(
    *,
    environments: int = 10,
    robots: tuple[int, ...] = (2, 4, 8),
    operators: tuple[int, ...] = (1, 2, 4, 8),
    size: tuple[int, int] = (40, 40),
    samples: int = 25_000,
    time_limit: float = 10.0,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> list[Cell]:
    """Run the protocol; every plan is checked (by ``solve`` and ``replan``)."""
    cells = []
    for m in robots:
        for p in operators:
            cell = Cell(m, p)
            for env in range(environments):
                data = random_scenario_data(m, p, rng=np.random.default_rng([seed, m, env]), width=size[0], height=size[1])
                scenario = problem_from_data(data, f"<table1 m={m} env={env}>")
                problem = shortest_routes(scenario)
                try:
                    cell.makespans["rrt"].append(solve(problem, "rrt", samples=samples, seed=env, time_limit=math.inf).makespan)
                except NoPlanFoundError:
                    cell.makespans["rrt"].append(None)
                cell.makespans["exact"].append(solve(problem, "exact", time_limit=time_limit, seed=env).makespan)
                for mode in ("paper", "sipp", "joint"):
                    try:
                        plan = replan(scenario, mode, solver="exact", time_limit=time_limit, seed=env, samples=samples)
                        cell.makespans[mode].append(plan.makespan)
                    except NoPlanFoundError:
                        cell.makespans[mode].append(None)
                if progress:
                    progress(f"robots {m} operators {p} environment {env + 1}/{environments}: " + ", ".join(
                        f"{k} {'-' if v[-1] is None else f'{v[-1]:.2f}'}" for k, v in cell.makespans.items()))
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


def describe(environments: int, samples: int, time_limit: float, seed: int, size: tuple[int, int], seconds: float) -> str:
    return (
        f"{environments} environments per cell ({size[0]}x{size[1]} grids, 4 dangerous and 4 blocked random rectangles, "
        f"robots at 1 cell/s whose shortest routes cross danger), RRT* with {samples} samples, {time_limit:g} s per "
        f"scheduling call, seed {seed}; {seconds / 60:.1f} min on {time.strftime('%Y-%m-%d')}."
    )
