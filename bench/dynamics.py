"""Acceleration limits: exact plans against the bound that accounts for acceleration, and the
instant-stop plan re-timed to respect the limits (what modelling dynamics saves).

Missions: examples/figure4-accel.yaml (A = D = 0.5) and examples/random16-accel.yaml (16
robots, 3 operators, A = D uniform in [0.2, 2]). For each: `attnplan solve --solver exact`
(the planning core's CP-SAT over every robot's stop choices, 10 s) and greedy (the core's serial schedule,
stopping at run-up points where its relaxation waited); the exact instant plan (acceleration ignored) re-timed stopping
where it waits, as it would be executed (baseline); the bound (free runs scheduled exactly);
every plan checked. Five repetitions (median seconds). Writes bench/results/dynamics.md.

    python bench/dynamics.py [--repeats N]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

from results_file import header, median, number, percent, ratio, table, write

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = {"figure4-accel": ROOT / "examples" / "figure4-accel.yaml", "random16-accel": ROOT / "examples" / "random16-accel.yaml"}


def main() -> int:
    from attnplan.check import check_plan
    from attnplan.io import load_problem
    from attnplan.planning.planner import solve
    from attnplan.scheduling.lanes import retime_lanes

    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    began = time.perf_counter()
    rows = []
    for name, path in MISSIONS.items():
        problem = load_problem(path)
        instant = replace(problem, robots=tuple(replace(r, acceleration=None, deceleration=None) for r in problem.robots))
        results: dict[str, list] = {}
        for _ in range(args.repeats):
            for solver in ("exact", "greedy"):
                started = time.perf_counter()
                plan = solve(problem, solver, time_limit=10)
                results.setdefault(solver, []).append((plan, time.perf_counter() - started))
            started = time.perf_counter()
            nominal = solve(instant, "exact", time_limit=10)
            baseline = retime_lanes(problem, nominal, stop_at="entry", solver="instant, re-timed")
            results.setdefault("instant", []).append((baseline, time.perf_counter() - started, nominal))
        for plan, _, *rest in (r for k in results for r in results[k]):
            assert check_plan(problem, plan) == [], name
        exact = results["exact"][0][0]
        bound = max(p.lower_bound for k in ("exact", "greedy") for p, *_ in results[k])
        nominal = results["instant"][0][2]
        rows.append((name, problem, exact, results, bound, nominal))
    lines = header(
        "Acceleration limits",
        f"{args.repeats} repetitions (median seconds), {(time.perf_counter() - began):.0f} s in all. "
        "Every plan below passes `check` (speed, acceleration and deceleration limits, continuous velocity, supervision of "
        "the real motion).",
    )
    table_rows = []
    for name, problem, exact, results, bound, nominal in rows:
        spans = {k: median(p.makespan for p, *_ in results[k]) for k in results}
        table_rows.append((name, len(problem.robots), problem.operators, bound, spans["exact"], percent(ratio(spans["exact"] - bound, spans["exact"]), 2),
                           number(median(s for _, s, *_ in results["exact"]), 2), spans["greedy"], nominal.makespan, spans["instant"],
                           ratio(spans["instant"], spans["exact"])))
    lines += [""] + table(
        ["mission", "robots", "p", "bound (accounts for A)", "exact", "gap", "exact s", "greedy", "instant plan",
         "instant re-timed (stops where it waits)", "re-timed vs exact"],
        table_rows, align="lrrrrrrrrrr",
    )
    lines += [
        "",
        "The bound is the makespan bound of the robots' free runs (each robot alone, from rest to rest at full limits: no "
        "motion crosses any stretch faster), scheduled exactly by CP-SAT where that is stronger; it holds for every plan. "
        "The exact solver is exact for its stop model (stops only at a stay's run-up point or start); where its plan meets "
        "the bound it is optimal over all motions. The instant plan is the optimum with instant speed changes; executed with "
        "the limits, it stops where it waits and enters those stays from rest.",
        "",
    ]
    write("dynamics", lines)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
