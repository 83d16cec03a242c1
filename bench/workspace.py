"""Workspace benchmark on the real 512x512 Moving AI maps (../shared/maps, when present).

Writes bench/results/workspace.md: A* per robot; SIPP against the paper's time-augmented A*
on the same queries (seconds, expansions, arrival, and how often the paper's path still
crosses danger while no operator is free); and `--replan joint` for 16 robots.

    python bench/workspace.py
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from attnplan.check import check_plan
from attnplan.model import RouteRequest, Scenario
from attnplan.workspace.astar import shortest_path
from attnplan.workspace.critical import critical_segments
from attnplan.workspace.movingai import load_map
from attnplan.workspace.timed_astar import time_augmented_astar
from attnplan.planning.replan import replan
from attnplan.workspace.sipp import free_intervals, sipp_path

from results_file import header, median, number, table, write

MAPS = Path(__file__).resolve().parent.parent.parent / "shared" / "maps"
QUERIES = 20


def crossing_queries(grid, rng, count):
    """Random start/goal pairs on safe free cells whose shortest path crosses danger."""
    cells = np.argwhere(~grid.blocked & ~grid.dangerous)
    out = []
    while len(out) < count:
        (ay, ax), (by, bx) = cells[rng.choice(len(cells), 2, replace=False)]
        a, b = (int(ax), int(ay)), (int(bx), int(by))
        path = shortest_path(grid, a, b)
        if path is not None and any(grid.is_dangerous(c) for c in path):
            out.append((a, b, path))
    return out


def stays_overlap(grid, path, busy) -> bool:
    """Does a path driven at full speed (no waiting) cross danger while an operator is busy?"""
    _, segments = critical_segments(grid, path)
    return any(s < b and a < f for s, f in segments for a, b in busy)


def main() -> int:
    maps = [m for m in ("swampofsorrows", "theglaive") if (MAPS / f"{m}.map").exists()]
    if not maps:
        print(f"no maps under {MAPS}: nothing to measure")
        return 0
    started = time.perf_counter()
    lines = header(
        "Workspace benchmark",
        f"{QUERIES} seeded random queries per map whose shortest path crosses danger; "
        "operators are busy during three random windows in [0, 400] s (the same for both planners). Medians.",
    )
    rows = []
    joint_rows = []
    for name in maps:
        grid = load_map(MAPS / f"{name}.map")
        rng = np.random.default_rng(7)
        queries = crossing_queries(grid, rng, QUERIES)
        shortest_path(grid, queries[0][0], queries[0][1])  # compiled before timing
        sipp_path(grid, queries[0][0], queries[0][1], [(0.0, math.inf)])
        a_s, s_s, s_e, p_s, p_e, ratio, crossing, found = [], [], [], [], [], [], 0, [0, 0]
        for a, b, _ in queries:
            busy = sorted((float(x), float(x) + float(w)) for x, w in zip(rng.uniform(0, 400, 3), rng.uniform(10, 60, 3)))
            t = time.perf_counter(); shortest_path(grid, a, b); a_s.append(time.perf_counter() - t)
            t = time.perf_counter(); timed = sipp_path(grid, a, b, free_intervals(busy, 1)); s_s.append(time.perf_counter() - t)
            t = time.perf_counter(); path, expansions = time_augmented_astar(grid, a, b, busy); p_s.append(time.perf_counter() - t)
            p_e.append(expansions)
            if timed is not None:
                found[0] += 1
                s_e.append(timed.expansions)
            if path is not None:
                found[1] += 1
                crossing += stays_overlap(grid, path, busy)
                if timed is not None:
                    ratio.append(timed.arrival / critical_segments(grid, path)[0])
        rows.append((name, f"{median(a_s):.4f} (max {max(a_s):.4f})", f"{median(s_s):.3f} (max {max(s_s):.3f})", number(median(s_e), 0),
                     median(p_s), number(median(p_e), 0), median(ratio), f"{crossing}/{found[1]}", f"{found[0]}/{found[1]}"))
        # --replan joint for 16 robots, 2 operators.
        requests = tuple(RouteRequest(f"r{k + 1}", a, b) for k, (a, b, _) in enumerate(crossing_queries(grid, np.random.default_rng(11), 16)))
        scenario = Scenario(2, 0.0, grid, requests)
        t = time.perf_counter()
        plan = replan(scenario, "joint", solver="auto", time_limit=50)
        seconds = time.perf_counter() - t
        assert not check_plan(scenario, plan)
        moved = sum(r["replanned"] for r in plan.stats["robots"].values())
        joint_rows.append((name, 16, 2, plan.stats["makespan_without_replanning"], plan.makespan, plan.stats["time_saved"], moved, number(seconds, 1)))
    lines += [""] + table(
        ["map", "A* s", "SIPP s", "SIPP expansions", "paper's A* s", "paper's expansions", "SIPP arrival / paper arrival",
         "paper's path crosses busy danger", "SIPP found / paper found"],
        rows, align="lrrrrrrrr",
    )
    lines += [
        "",
        "`paper's A*` is the paper's time-augmented A* (arrival times only, no waiting; plain Python, while A* and "
        "SIPP are compiled with numba: compare expansions for the algorithms); `crosses busy danger` counts "
        "its paths that, driven as planned, are over a dangerous cell while the operator is busy (SIPP's never are: "
        "waiting is part of its plan). Arrival ratio < 1: SIPP arrives earlier, > 1: it waits or detours where the "
        "paper's path would need an operator who is not there.",
        "",
        "## `--replan joint`, 16 robots",
        "",
    ]
    lines += table(["map", "robots", "operators", "makespan without re-planning", "with joint", "saved", "re-routed", "seconds"], joint_rows,
                   align="lrrrrrrr", digits={"makespan without re-planning": 2, "with joint": 2, "saved": 2})
    lines += [
        "",
        f"Targets: A* per robot <= 0.1 s; a SIPP query <= 0.3 s; joint for 16 robots <= 60 s. Total {(time.perf_counter() - started) / 60:.1f} min.",
    ]
    write("workspace", lines)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
