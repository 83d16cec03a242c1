"""Attention RRT* benchmark: attnplan's RRT* vs a pure-Python transcription of the paper vs OMPL.

Writes bench/results/rrt.md. The same seeded instances (m = 2, 3, 4, 8 robots; p = 1, 2)
for all three; makespans are divided by the exact optimum (CP-SAT). attnplan's RRT* runs
the paper's 25,000 samples; the baseline and OMPL run for a fixed wall-clock budget (they
are far slower per sample), and their iterations per second are compared with ours.

    python bench/rrt.py            # about 10 minutes on 2 cores
    python bench/rrt.py --quick
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

import ompl_rrt  # noqa: E402
import rrt_baseline  # noqa: E402
from results_file import RESULTS, header, median, number, ratio, table, write  # noqa: E402

from attnplan import coordination as cs  # noqa: E402
from attnplan.check import check_plan  # noqa: E402
from attnplan.errors import NoPlanFoundError  # noqa: E402
from attnplan.instances import random_problem  # noqa: E402
from attnplan.scheduling.exact import solve_exact  # noqa: E402
from attnplan.scheduling.rrt import solve_rrt  # noqa: E402

CELLS = [(2, 1), (3, 1), (3, 2), (4, 1), (4, 2), (8, 1), (8, 2)]


def instance(m: int, p: int, seed: int):
    return random_problem(m, p, rng=np.random.default_rng([m, p, seed, 11]))


def makespan_of_path(problem, path) -> float | None:
    """The makespan of a path in X, after checking it with the exact edge test."""
    space = cs.coordination_space(problem)
    path = np.asarray(path, float)
    if not cs.path_is_free(space, path):
        return None
    return max(p.finish_time for p in cs.path_to_policies(space, path))


def run_ours(problem, seed, samples):
    started = time.perf_counter()
    try:
        plan = solve_rrt(problem, seed=seed, samples=samples, time_limit=600)
    except NoPlanFoundError:
        return {"solved": False, "seconds": time.perf_counter() - started, "iterations": samples, "nodes": 0}
    seconds = time.perf_counter() - started
    assert not check_plan(problem, plan)
    return {
        "solved": True, "seconds": seconds, "iterations": plan.stats["samples"], "nodes": plan.stats["tree_size"], "makespan": plan.makespan,
        "tree_makespan": plan.stats["tree_cost"], "first_sample": plan.stats["first_solution_sample"],
    }


def run_baseline(problem, seed, samples, budget):
    lengths = [r.length for r in problem.robots]
    segments = [list(r.critical) for r in problem.robots]
    steer = max(lengths) / 4
    path, done, seconds, size = rrt_baseline.attention_rrt_star(lengths, segments, problem.operators, samples=samples, steer=steer, seed=seed, time_limit=budget)
    result = {"solved": path is not None, "seconds": seconds, "iterations": done, "nodes": size}
    if path is not None:
        result["makespan"] = makespan_of_path(problem, path)
        result["solved"] = result["makespan"] is not None
    return result


def run_ompl(problem, seed, budget):
    out = ompl_rrt.ompl_rrtstar(
        [r.length for r in problem.robots], [r.speed for r in problem.robots],
        [list(r.critical) for r in problem.robots], problem.operators, time_limit=budget, seed=seed,
    )
    result = {"solved": out["solved"], "seconds": out["seconds"], "iterations": out["iterations"], "nodes": out["vertices"]}
    if out["solved"]:
        result["makespan"] = makespan_of_path(problem, out["path"])
        result["solved"] = result["makespan"] is not None
    return result


def summarise(runs, optimum):
    solved = [r for r in runs if r["solved"]]
    ratios = [r["makespan"] / optimum[k] for k, r in runs.items() if r["solved"]] if isinstance(runs, dict) else []
    return solved, ratios


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--seeds-m8p1", type=int, default=20, help="seeds for the success-rate target at m = 8, p = 1")
    parser.add_argument("--budget", type=float, default=5.0, help="seconds for the baseline and OMPL per run")
    parser.add_argument("--samples", type=int, default=25_000)
    parser.add_argument("--output", type=Path, default=RESULTS / "rrt.md")
    args = parser.parse_args()
    cells = CELLS[:2] if args.quick else CELLS
    has_ompl = ompl_rrt.ompl_available()
    started = time.perf_counter()
    solve_rrt(instance(2, 1, 0), samples=200)  # compile the kernel before timing anything
    rows = []
    for m, p in cells:
        seeds = args.seeds_m8p1 if (m, p) == (8, 1) and not args.quick else (2 if args.quick else args.seeds)
        others = min(seeds, 2 if args.quick else 4)  # baseline and OMPL run for a fixed budget each
        data = {"ours": {}, "baseline": {}, "ompl": {}}
        optimum = {}
        for seed in range(seeds):
            problem = instance(m, p, seed)
            exact = solve_exact(problem, time_limit=20)
            optimum[seed] = exact.makespan
            data["ours"][seed] = run_ours(problem, seed, args.samples)
            if seed < others:
                data["baseline"][seed] = run_baseline(problem, seed, args.samples, args.budget)
                if has_ompl:
                    data["ompl"][seed] = run_ompl(problem, seed, args.budget)
            print(f"m={m} p={p} seed={seed} opt={exact.makespan:.1f} ({exact.status}) " + " ".join(
                f"{name}: {'%.1f' % r['makespan'] if r['solved'] else 'none'} {r['iterations'] / r['seconds']:.0f} it/s"
                for name, runs in data.items() if seed in runs for r in [runs[seed]]
            ), flush=True)
        rows.append((m, p, optimum, data))
    lines = header(
        "Attention RRT* benchmark",
        f"Total {(time.perf_counter() - started) / 60:.1f} min. Seeded random instances (lengths 40-120, 0-4 critical "
        f"segments of 2-10, speed 1). *ours*: `solve_rrt`, {args.samples} samples, time metric, exact edge test, "
        f"shortcut + re-timing; it/s counts samples over the whole solve (smoothing included). *baseline*: "
        f"`bench/rrt_baseline.py`, the paper's Algorithms 1-3 in plain Python (box test, Euclidean cost), "
        f"{args.budget:g} s per run. *OMPL*: `ompl` RRTstar{'' if has_ompl else ' (not installed)'}, Python validity "
        f"checker and exact MotionValidator, L-inf objective, {args.budget:g} s per run. Ratios are makespan / exact "
        "optimum (CP-SAT, proven); medians over the solved seeds.",
        libraries=("ompl",),
    )
    targets, table_rows = {}, []
    for m, p, optimum, data in rows:
        cell = {}
        for name, runs in data.items():
            solved = [k for k, r in runs.items() if r["solved"]]
            cell[name] = {
                "solved": f"{len(solved)}/{len(runs)}" if runs else "-",
                "rate": len(solved) / len(runs) if runs else float("nan"),
                "its": median([r["iterations"] / r["seconds"] for r in runs.values()]),
                "nodes": median([r["nodes"] / r["seconds"] for r in runs.values()]),
                "ratio": median([runs[k]["makespan"] / optimum[k] for k in solved]),
            }
        tree = median([data["ours"][k]["tree_makespan"] / optimum[k] for k, r in data["ours"].items() if r["solved"]])
        speedup = ratio(cell["ours"]["its"], cell["ompl"]["its"])
        growth = ratio(cell["ours"]["nodes"], cell["ompl"]["nodes"])
        targets[(m, p)] = (cell, speedup, growth)
        table_rows.append([m, p, len(data["ours"]), cell["ours"]["solved"], number(cell["ours"]["its"], 0), number(cell["ours"]["nodes"], 0),
                           cell["ours"]["ratio"], tree]
                          + [x for name in ("baseline", "ompl") for x in (cell[name]["solved"], number(cell[name]["its"], 0),
                                                                            number(cell[name]["nodes"], 0), cell[name]["ratio"])]
                          + [f"{number(x, digits)}x" if x == x else "-" for x, digits in ((speedup, 2), (growth, 1))])
    lines += [""] + table(
        ["m", "p", "seeds", "ours solved", "ours it/s", "ours nodes/s", "ours makespan/opt", "ours tree/opt", "baseline solved", "baseline it/s",
         "baseline nodes/s", "baseline makespan/opt", "OMPL solved", "OMPL it/s", "OMPL nodes/s", "OMPL makespan/opt", "ours/OMPL it/s",
         "ours/OMPL nodes/s"],
        table_rows, align="r" * 18,
    )
    lines += ["", "## Targets", ""]
    if (8, 1) in targets:
        cell, speedup, growth = targets[(8, 1)]
        lines.append(
            f"- >= 5x OMPL's iterations per second at m = 8: {speedup:.2f}x at p = 1 ({'met' if speedup >= 5 else 'missed'}); "
            f"in tree nodes added per second, {growth:.1f}x."
        )
        lines.append(f"- solution in >= 95% of seeds at m = 8, p = 1 within {args.samples} samples: {cell['ours']['solved']} ({'met' if cell['ours']['rate'] >= 0.95 else 'missed'}).")
    for m, limit in ((4, 1.10), (8, 1.30)):
        ratios = [targets[(mm, pp)][0]["ours"]["ratio"] for (mm, pp) in targets if mm == m]
        if ratios:
            worst = max(ratios)
            lines.append(f"- median makespan <= {limit:.2f}x optimum at m = {m}: worst cell {worst:.3f}x ({'met' if worst <= limit else 'missed'}).")
    write("rrt", lines, output=args.output)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
