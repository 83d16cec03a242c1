"""Scheduling benchmark: exact (CP-SAT, warm start + bound) vs greedy vs a plain CP-SAT model.

Writes bench/results/scheduling.md. Every run happens in a fresh process (so peak memory is
that run's own) one after the other (so runs do not compete for the 2 cores), and every
plan goes through the independent checker.

    python bench/scheduling.py             # the full table (about 15 minutes on 2 cores)
    python bench/scheduling.py --quick     # a smoke run of the small sizes
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import resource
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

RESULTS = Path(__file__).parent / "results" / "scheduling.md"

# (robots, operator counts); the paper-size and far larger instances.
SIZES = {
    8: (1, 2, 4),
    16: (1, 2, 4, 8),
    32: (2, 4, 8),
    64: (2, 4, 8),
    128: (2, 8, 16),
    1000: (10, 100),
    10000: (100, 1000),
}
# A denser family (longer critical segments) where greedy rarely meets the bound at once.
DENSE_SIZES = {8: (1, 2), 16: (2, 4), 32: (4, 8), 64: (4, 8), 128: (8, 16)}
FAMILIES = {"standard": ((2.0, 10.0), SIZES), "dense": ((4.0, 16.0), DENSE_SIZES)}
SOLVERS = ("bound", "greedy", "exact", "plain")


@dataclass
class Run:
    family: str
    robots: int
    operators: int
    seed: int
    solver: str
    makespan: float
    bound: float
    status: str
    seconds: float
    peak_mb: float
    stays: int
    valid: bool

    @property
    def gap(self) -> float:
        return (self.makespan - self.bound) / self.makespan if self.makespan else 0.0


def _instance(family: str, robots: int, operators: int, seed: int):
    import numpy as np

    from attnplan.instances import random_problem

    segment_length = FAMILIES[family][0]
    rng = np.random.default_rng([robots, operators, seed])
    return random_problem(robots, operators, rng=rng, segment_length=segment_length)


def _child(family: str, robots: int, operators: int, seed: int, solver: str, time_limit: float, queue) -> None:
    from attnplan.bounds import problem_lower_bound
    from attnplan.check import check_plan
    from attnplan.scheduling.exact import solve_exact
    from attnplan.scheduling.greedy import solve_greedy

    problem = _instance(family, robots, operators, seed)
    stays = sum(len(r.critical) for r in problem.robots)
    started = time.perf_counter()
    if solver == "bound":
        value = problem_lower_bound(problem).value
        seconds = time.perf_counter() - started
        makespan, bound, status, valid = float("nan"), value, "-", True
    else:
        if solver == "greedy":
            plan = solve_greedy(problem, time_limit=time_limit, seed=seed)
        else:
            plain = solver == "plain"
            plan = solve_exact(problem, time_limit=time_limit, seed=seed, warm_start=not plain, redundant_bound=not plain)
        seconds = time.perf_counter() - started
        valid = not check_plan(problem, plan)
        makespan, bound, status = plan.makespan, plan.lower_bound, plan.status
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    queue.put(Run(family, robots, operators, seed, solver, makespan, bound, status, seconds, peak, stays, valid))


def run_one(family: str, robots: int, operators: int, seed: int, solver: str, time_limit: float) -> Run:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    process = ctx.Process(target=_child, args=(family, robots, operators, seed, solver, time_limit, queue))
    process.start()
    run = queue.get()
    process.join()
    return run


def _fmt(x: float, digits: int = 1) -> str:
    return "-" if x != x else f"{x:.{digits}f}"


TABLE_HEAD = [
    "| robots | ops | stays | bound | greedy | greedy gap | greedy s | exact | exact bound | exact gap | exact opt | exact s | exact MB | plain | plain bound | plain gap | plain opt | plain s |",
    "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
]


def _table(runs: list[Run]) -> list[str]:
    lines = list(TABLE_HEAD)
    for m, p in sorted({(r.robots, r.operators) for r in runs}):
        rows = {s: [r for r in runs if (r.robots, r.operators, r.solver) == (m, p, s)] for s in SOLVERS}

        def med(solver, attr):
            values = [getattr(r, attr) for r in rows[solver]]
            return statistics.median(values) if values else float("nan")

        def opt(solver):
            return f"{sum(r.status == 'optimal' for r in rows[solver])}/{len(rows[solver])}" if rows[solver] else "-"

        lines.append(
            f"| {m} | {p} | {_fmt(med('greedy', 'stays'), 0)} | {_fmt(med('bound', 'bound'))} | "
            f"{_fmt(med('greedy', 'makespan'))} | {_fmt(100 * med('greedy', 'gap'), 2)}% | {_fmt(med('greedy', 'seconds'), 2)} | "
            f"{_fmt(med('exact', 'makespan'))} | {_fmt(med('exact', 'bound'))} | {_fmt(100 * med('exact', 'gap'), 2)}% | {opt('exact')} | "
            f"{_fmt(med('exact', 'seconds'), 2)} | {_fmt(med('exact', 'peak_mb'), 0)} | "
            f"{_fmt(med('plain', 'makespan'))} | {_fmt(med('plain', 'bound'))} | {_fmt(100 * med('plain', 'gap'), 2)}% | {opt('plain')} | "
            f"{_fmt(med('plain', 'seconds'), 2)} |"
        )
    return lines


def _targets(runs: list[Run], time_limit: float) -> list[str]:
    lines = []
    small = [r for r in runs if r.solver == "exact" and r.robots <= 16]
    mid = [r for r in runs if r.solver == "exact" and r.robots == 128]
    plain_mid = [r for r in runs if r.solver == "plain" and r.robots == 128]
    big = [r for r in runs if r.solver == "greedy" and r.robots == 10000 and r.operators == 100]
    if small:
        ok = sum(r.status == "optimal" and r.seconds <= 1.0 for r in small)
        lines.append(f"- m <= 16 proven optimal within 1 s: {ok}/{len(small)} runs (slowest {max(r.seconds for r in small):.2f} s).")
    if mid:
        ok = sum(r.gap <= 0.005 for r in mid)
        lines.append(
            f"- m = 128 closed to gap <= 0.5% within {time_limit:g} s: {ok}/{len(mid)} runs "
            f"(worst gap {100 * max(r.gap for r in mid):.2f}%; plain model's worst {100 * max(r.gap for r in plain_mid):.2f}%)."
        )
    for r in big:
        lines.append(
            f"- greedy, m = 10,000, p = 100 (seed {r.seed}): {r.seconds:.2f} s, {100 * r.gap:.3f}% above the lower bound, peak {r.peak_mb:.0f} MB."
        )
    return lines


def write_report(runs: list[Run], *, time_limit: float, seeds: int, elapsed: float) -> str:
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")), platform.machine())
    import ortools

    lines = [
        "# Scheduling benchmark",
        "",
        f"Written by `bench/scheduling.py` on {time.strftime('%Y-%m-%d')}: {os.cpu_count()} cores ({cpu}), "
        f"Python {platform.python_version()}, OR-Tools {ortools.__version__}. {seeds} seeded instance(s) per row up to "
        f"128 robots, 1 above (lengths 40-120, 0-4 critical segments per robot, speed 1, one decimal); time limit "
        f"{time_limit:g} s for greedy, exact and plain; each run in a fresh process, one at a time; total {elapsed / 60:.1f} min.",
        "",
        "*exact*: CP-SAT warm-started from greedy, best lower bound as a redundant constraint, horizon = greedy "
        "makespan. *plain*: the straightforward cumulative model (no warm start, no redundant bound, serial horizon; "
        "its bound is CP-SAT's own). *bound*: `attnplan.bounds.problem_lower_bound` alone. "
        "Gap = (makespan - proven bound) / makespan. Medians over the seeds; `opt` counts runs proven optimal. "
        "Peak memory is the run's whole process (Python and OR-Tools included).",
    ]
    for family, (segment_length, _) in FAMILIES.items():
        chosen = [r for r in runs if r.family == family]
        if not chosen:
            continue
        lines += ["", f"## {family.capitalize()}: critical segments {segment_length[0]:g}-{segment_length[1]:g} long", ""]
        lines += _table(chosen)
        lines += ["", "Targets:", ""] + _targets(chosen, time_limit)
    invalid = [r for r in runs if not r.valid]
    lines += ["", f"Plans rejected by the checker: {len(invalid)}."]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="sizes 8 and 16 only, one seed")
    parser.add_argument("--seeds", type=int, default=3, help="instances per (robots, operators) up to 128 robots")
    parser.add_argument("--time-limit", type=float, default=10.0)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    seeds = 1 if args.quick else args.seeds
    runs: list[Run] = []
    started = time.perf_counter()
    for family, (_, all_sizes) in FAMILIES.items():
        sizes = {m: all_sizes[m] for m in (8, 16)} if args.quick else all_sizes
        for m, operator_counts in sizes.items():
            for p in operator_counts:
                for seed in range(1, (seeds if m <= 128 else 1) + 1):
                    for solver in SOLVERS:
                        if solver == "plain" and m > 1000:
                            continue  # building the plain model alone outlasts the time limit
                        run = run_one(family, m, p, seed, solver, args.time_limit)
                        runs.append(run)
                        print(
                            f"{family:>8} m={m:>5} p={p:>4} seed={seed} {solver:>6}: makespan {_fmt(run.makespan)} bound {_fmt(run.bound)} "
                            f"{run.status} {run.seconds:.2f} s {run.peak_mb:.0f} MB{'' if run.valid else ' INVALID'}",
                            flush=True,
                        )
    report = write_report(runs, time_limit=args.time_limit, seeds=seeds, elapsed=time.perf_counter() - started)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(report)
    print(report)
    return 1 if any(not r.valid for r in runs) else 0


if __name__ == "__main__":
    sys.exit(main())
