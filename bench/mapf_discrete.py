"""Discrete MAPF benchmark on the shared Moving AI maps and scen files (../shared/maps).

Writes bench/results/mapf_discrete.md: attnplan's `solve_discrete` (LaCAM + LNS) on
random-32-32-20 (K = 25 ... 400), random-64-64-20 and den520d (K = 100, 400), 8- and
4-connected, against the route-independent bound (the longest shortest path in steps); in the
same run pymapf's LaCAM on the 4-connected instances. Every solution, ours and pymapf's, is
checked by a conflict checker written here (vertex, swap, crossing diagonals, legal moves).

    PYTHONPATH=src python bench/mapf_discrete.py [--quick]
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

from attnplan.errors import AttnplanError
from attnplan.mapf.discrete import solve_discrete
from attnplan.workspace.grid import Grid
from attnplan.workspace.movingai import load_map

from results_file import header, table, write

MAPS = Path(__file__).resolve().parent.parent.parent / "shared" / "maps"

# (map, robots, scen files, time limit in seconds)
CASES = [("random-32-32-20", k, (1, 2, 3, 4, 5), 30.0) for k in (25, 50, 100, 200, 400)] + [
    ("random-64-64-20", k, (1, 2, 3, 4, 5), 60.0) for k in (100, 400)] + [
    ("den520d", k, (1, 2, 3), 60.0) for k in (100, 400)]


def scen_rows(name: str, scen: int, count: int):
    lines = (MAPS / "scen" / f"{name}-random-{scen}.scen").read_text().splitlines()
    if not lines or not lines[0].startswith("version 1"):
        raise ValueError(f"{name}-random-{scen}.scen: not a version 1 scen file")
    rows = [line.split("\t") for line in lines[1 : count + 1]]
    return [(int(r[4]), int(r[5])) for r in rows], [(int(r[6]), int(r[7])) for r in rows]


def check(grid: Grid, starts, goals, paths) -> tuple[int, int] | str:
    """(makespan, sum of costs) of padded synchronous paths, or what is wrong with them."""
    steps = max(len(p) for p in paths) - 1
    padded = np.array([list(p) + [p[-1]] * (steps + 1 - len(p)) for p in paths])  # (robots, T+1, 2)
    if any(tuple(p[0]) != tuple(s) for p, s in zip(padded, starts)) or any(tuple(p[-1]) != tuple(g) for p, g in zip(padded, goals)):
        return "wrong start or goal"
    for r, p in enumerate(padded):
        for t in range(steps):
            a, b = tuple(p[t]), tuple(p[t + 1])
            if a != b and not grid.step_allowed(a, b):
                return f"robot {r}: illegal move {a} -> {b}"
    key = padded[:, :, 1] * grid.width + padded[:, :, 0]  # (robots, T+1) cell ids
    for t in range(steps + 1):
        if len(np.unique(key[:, t])) != len(key):
            return f"vertex conflict at step {t}"
    for t in range(steps):
        moves = {(int(a), int(b)): r for r, (a, b) in enumerate(zip(key[:, t], key[:, t + 1])) if a != b}
        for (a, b), r in moves.items():
            if moves.get((b, a), r) != r:
                return f"swap at step {t}"
            ax, ay, bx, by = a % grid.width, a // grid.width, b % grid.width, b // grid.width
            if ax != bx and ay != by:
                c, d = ay * grid.width + bx, by * grid.width + ax
                if moves.get((c, d), r) != r or moves.get((d, c), r) != r:
                    return f"crossing diagonals at step {t}"
    goal_key = np.array([g[1] * grid.width + g[0] for g in goals])
    away = key != goal_key[:, None]
    arrivals = np.where(away.any(axis=1), steps + 1 - np.argmax(away[:, ::-1], axis=1), 0)
    return int(arrivals.max()), int(arrivals.sum())


def run_ours(grid, starts, goals, limit):
    started = time.perf_counter()
    try:
        solution = solve_discrete(grid, starts, goals, time_limit=limit, seed=0)
    except AttnplanError as error:
        return {"ok": False, "seconds": time.perf_counter() - started, "error": type(error).__name__}
    seconds = time.perf_counter() - started
    verdict = check(grid, starts, goals, solution.paths)
    if isinstance(verdict, str):
        return {"ok": False, "seconds": seconds, "error": verdict}
    return {"ok": seconds <= limit * 1.02, "seconds": seconds, "makespan": verdict[0], "soc": verdict[1],
            "first": solution.stats["lacam_seconds"], "lacam_makespan": solution.stats["lacam_makespan"]}


def run_pymapf(grid, starts, goals, limit):
    import pymapf

    # pymapf cells are (row, column)
    agents = [pymapf.Agent(f"r{k}", (s[1], s[0]), (g[1], g[0])) for k, (s, g) in enumerate(zip(starts, goals))]
    problem = pymapf.MAPFProblem(pymapf.GridMap(grid.blocked.astype(int).tolist()), agents)
    started = time.perf_counter()
    solution = pymapf.LaCAM(time_limit=limit).solve(problem)
    seconds = time.perf_counter() - started
    if solution is None:
        return {"ok": False, "seconds": seconds, "error": "none"}
    paths = [[(c[1], c[0]) for c in solution.paths[f"r{k}"]] for k in range(len(agents))]
    verdict = check(grid, starts, goals, paths)
    if isinstance(verdict, str):
        return {"ok": False, "seconds": seconds, "error": verdict}
    return {"ok": seconds <= limit * 1.02, "seconds": seconds, "makespan": verdict[0], "soc": verdict[1]}


def summary(runs, bound, bound_soc, ours=True):
    done = [r for r in runs if r["ok"]]
    cells = [f"{len(done)}/{len(runs)}"]
    errors = ", ".join(sorted({r.get("error", "over the limit") for r in runs if not r["ok"]}))
    if not done:
        return cells + (["-"] if ours else []) + [f"{statistics.median(r['seconds'] for r in runs):.1f}", "-", "-", "-", errors]
    ratios = [r["makespan"] / b for r, b in zip(runs, bound) if r["ok"]]
    soc_ratios = [r["soc"] / b for r, b in zip(runs, bound_soc) if r["ok"]]
    if "first" in done[0]:
        cells += [f"{statistics.median(r['first'] for r in done):.2f} (max {max(r['first'] for r in done):.2f})"]
    cells += [f"{statistics.median(r['seconds'] for r in done):.1f} (max {max(r['seconds'] for r in done):.1f})",
              f"{statistics.median(r['makespan'] for r in done):g}",
              f"{statistics.median(ratios):.2f} (max {max(ratios):.2f})",
              f"{statistics.median(soc_ratios):.2f}", errors]
    return cells


def main() -> int:
    quick = "--quick" in sys.argv
    if not (MAPS / "scen").exists():
        print(f"no scen files under {MAPS}: nothing to measure")
        return 0
    began = time.perf_counter()
    # compile (numba caches to disk; the first call in a process still loads the code)
    warm = load_map(MAPS / "random-32-32-20.map", 8)
    compile_started = time.perf_counter()
    solve_discrete(warm, *scen_rows("random-32-32-20", 1, 10), time_limit=5.0)
    compile_seconds = time.perf_counter() - compile_started
    cases = [(m, k, scens[:1], limit) for m, k, scens, limit in CASES if k <= 100] if quick else CASES
    summary_rows, details = [], []
    for name, robots, scens, limit in cases:
        for connectivity in (8, 4):
            grid = load_map(MAPS / f"{name}.map", connectivity)
            ours, theirs, bounds, bounds_soc = [], [], [], []
            for scen in scens:
                starts, goals = scen_rows(name, scen, robots)
                # the bound, recomputed here by plain BFS rather than taken from the solver
                lengths = [bfs_steps(grid, s, g) for s, g in zip(starts, goals)]
                bounds.append(max(lengths))
                bounds_soc.append(sum(lengths))
                result = run_ours(grid, starts, goals, limit)
                result["bound"] = max(lengths)
                ours.append(result)
                other = run_pymapf(grid, starts, goals, limit) if connectivity == 4 else None
                theirs.append(other)
                details.append((name, robots, connectivity, scen, result, other))
                print(name, robots, connectivity, scen, {k: v for k, v in result.items()},
                      other and {k: v for k, v in other.items()}, flush=True)
            row = [name, str(robots), str(connectivity), f"{limit:g}", f"{statistics.median(bounds):g}"]
            row += summary(ours, bounds, bounds_soc)
            row += summary(theirs, bounds, bounds_soc, ours=False)[:5] if connectivity == 4 else ["", "", "", "", ""]
            summary_rows.append(row)
    total = time.perf_counter() - began
    lines = header(
        "Discrete MAPF benchmark",
        "One run per instance, seed 0, runs one after another. Instances: the first K rows of the shared generated scen files "
        "(`../shared/maps/scen/<map>-random-<n>.scen`); den520d on scen files 1-3 only, to keep the whole run "
        f"under about 25 minutes. Total {total / 60:.1f} min; compiling/loading the numba "
        f"kernels once: {compile_seconds:.1f} s (not in the times below).",
        libraries=("pymapf",), note="shared with other jobs",
    )
    lines += [
        "",
        "attnplan is `attnplan.mapf.discrete.solve_discrete` (LaCAM over PIBT, then large-neighbourhood search on "
        "makespan and sum of costs until the time limit or it stops making progress; see `patience` in its docstring). "
        "`first plan s` is LaCAM's time to its first solution, `s` the whole call. "
        "pymapf is `pymapf.LaCAM(time_limit=limit)` (version 0.9.0, pure Python, 4-connected only), on the same "
        "4-connected instances. Every move, straight or diagonal, is one step. The bound is the longest shortest "
        "path in steps (BFS on the same grid); ratio = makespan / bound per instance; SOC ratio = sum of costs / "
        "sum of shortest paths. Success = a plan within the limit that the checker in this script accepts.",
        "",
    ]
    lines += table(
        ["map", "K", "conn", "limit s", "bound (median)", "attnplan solved", "first plan s (median)", "s (median)", "makespan (median)",
         "makespan / bound", "SOC / bound", "failures", "pymapf solved", "s", "makespan", "makespan / bound", "SOC / bound"],
        summary_rows, align="lrrrrrrrrrrlrrrrr",
    )
    lines += [
        "",
        "Targets (issue 12, 8-connected, no danger): random-32-32-20 K = 400 within 30 s with makespan <= 2x the "
        "bound, <= 1.5x up to K = 200; den520d K = 400 within 60 s.",
        "",
        "## Every run",
        "",
    ]
    every = []
    for name, robots, connectivity, scen, r, o in details:
        ours = ([f"{r['seconds']:.1f}", f"{r['first']:.2f}", str(r["lacam_makespan"]), str(r["makespan"]), str(r["soc"])]
                if r["ok"] else [f"{r['seconds']:.1f}", r.get("error", "late"), "", "", ""])
        if o is None:
            theirs = ["", "", ""]
        elif o["ok"]:
            theirs = [f"{o['seconds']:.1f}", str(o["makespan"]), str(o["soc"])]
        else:
            theirs = [f"{o['seconds']:.1f}", o.get("error", "late"), ""]
        every.append([name, str(robots), str(connectivity), str(scen), str(r.get("bound", ""))] + ours + theirs)
    lines += table(
        ["map", "K", "conn", "scen", "bound", "attnplan s", "LaCAM s", "LaCAM makespan", "makespan", "SOC", "pymapf s",
         "pymapf makespan", "pymapf SOC"],
        every, align="lrrrrrrrrrrrr",
    )
    write("mapf_discrete", lines)
    print(f"wrote bench/results/mapf_discrete.md in {total / 60:.1f} min")
    return 0


def bfs_steps(grid: Grid, start, goal) -> int:
    """Shortest path in steps (every legal move one step), by plain breadth-first search."""
    frontier, seen, steps = [tuple(start)], {tuple(start)}, 0
    moves = grid.moves()
    while frontier:
        if tuple(goal) in seen:
            return steps
        steps += 1
        nxt = []
        for x, y in frontier:
            for dx, dy in moves:
                b = (x + dx, y + dy)
                if b not in seen and grid.step_allowed((x, y), b):
                    seen.add(b)
                    nxt.append(b)
        frontier = nxt
    raise ValueError(f"{goal} unreachable from {start}")


if __name__ == "__main__":
    sys.exit(main())
