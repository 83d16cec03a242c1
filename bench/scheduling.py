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
import resource
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from results_file import RESULTS, header, median, number, percent, table, write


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
# Issue 13's hard regime: p = round(total critical time / longest travel time) (0 below means
# that computed p), so neither the travel nor the load bound dominates.
BALANCED_SIZES = {m: (0,) for m in (16, 32, 64, 128, 1000)}
FAMILIES = {
    "standard": ((2.0, 10.0), SIZES),
    "dense": ((4.0, 16.0), DENSE_SIZES),
    "balanced": (None, BALANCED_SIZES),
    "switch": (None, BALANCED_SIZES),
    "speeds": (None, BALANCED_SIZES),
}
DESCRIPTIONS = {
    "standard": "critical segments 2-10 long",
    "dense": "critical segments 4-16 long",
    "balanced": "lengths 90-110, 3-6 segments of 3-12 s, p from the load",
    "switch": "balanced with a switch time of 1.5 s",
    "speeds": "balanced with lengths of one decimal and speeds in [0.5, 2] with two decimals",
}
SOLVERS = ("bound", "greedy", "exact", "plain")
# The plain model with a switch time (a Boolean per pair of stays and operator) beyond this.
PLAIN_SWITCH_TERMS = 400_000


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
    p: int  # the operators used (``operators`` is 0 where the family computes p)

    @property
    def gap(self) -> float:
        return (self.makespan - self.bound) / self.makespan if self.makespan else 0.0


def _instance(family: str, robots: int, operators: int, seed: int):
    import numpy as np

    from attnplan.instances import balanced_problem, random_problem

    segment_length = FAMILIES[family][0]
    if segment_length is None:
        rng = np.random.default_rng([robots, seed, list(FAMILIES).index(family)])
        return balanced_problem(robots, rng=rng, switch_time=1.5 if family == "switch" else 0.0, speeds=family == "speeds")
    rng = np.random.default_rng([robots, operators, seed])
    return random_problem(robots, operators, rng=rng, segment_length=segment_length)


def plain_switch_plan(problem, time_limit: float, seed: int):
    """The model users write for a switch time: optional intervals per operator, no overlap,
    and an order literal per pair of stays of different robots enforcing the switch."""
    from ortools.sat.python import cp_model

    from attnplan.scheduling.jobs import choose_scale, job_chains, scale_chains
    from attnplan.scheduling.plans import plan_from_starts

    real = job_chains(problem)
    scaled = scale_chains(real, choose_scale(real))
    chains = scaled.chains
    p, sw = chains.operators, chains.switch_time
    horizon = sum(chains.travel_time(i) for i in range(chains.robot_count)) + sw * chains.job_count
    stays = [(i, j) for i, row in enumerate(chains.durations) for j in range(len(row))]
    if len(stays) * (len(stays) - 1) // 2 * p > PLAIN_SWITCH_TERMS:
        raise RuntimeError(f"refused: over {PLAIN_SWITCH_TERMS} operator-pair terms")
    model = cp_model.CpModel()
    start = {}
    for i, row in enumerate(chains.durations):
        clock = 0
        for j, d in enumerate(row):
            clock += chains.approach[i][j]
            start[i, j] = model.new_int_var(clock, horizon, f"s{i}_{j}")
            if j:
                model.add(start[i, j] >= start[i, j - 1] + row[j - 1] + chains.approach[i][j])
            clock += d
    makespan = model.new_int_var(0, horizon, "makespan")
    for i, row in enumerate(chains.durations):
        if row:
            model.add(makespan >= start[i, len(row) - 1] + row[-1] + chains.tail[i])
        else:
            model.add(makespan >= chains.tail[i])
    on = {(s, o): model.new_bool_var(f"on{s}_{o}") for s in stays for o in range(p)}
    for s in stays:
        model.add_exactly_one(on[s, o] for o in range(p))
    for o in range(p):
        model.add_no_overlap([model.new_optional_fixed_size_interval_var(start[s], chains.durations[s[0]][s[1]], on[s, o], "") for s in stays])
    for a in range(len(stays)):
        for b in range(a + 1, len(stays)):
            (i, j), (k, l) = stays[a], stays[b]
            if i == k:
                continue
            first = model.new_bool_var("")
            for o in range(p):
                both = [on[stays[a], o], on[stays[b], o]]
                model.add(start[k, l] >= start[i, j] + chains.durations[i][j] + sw).only_enforce_if([*both, first])
                model.add(start[i, j] >= start[k, l] + chains.durations[k][l] + sw).only_enforce_if([*both, ~first])
    model.minimize(makespan)
    solver = cp_model.CpSolver()
    solver.parameters.max_time_in_seconds = time_limit
    solver.parameters.num_workers = 8
    solver.parameters.random_seed = seed
    status = solver.solve(model)
    if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        raise RuntimeError(f"no schedule ({solver.status_name(status)})")
    starts = [[solver.value(start[i, j]) / scaled.scale for j in range(len(row))] for i, row in enumerate(chains.durations)]
    operators = [next(o for o in range(p) if solver.boolean_value(on[s, o])) for s in stays]
    bound = scaled.real_bound(solver.best_objective_bound)
    return plan_from_starts(problem, starts, operator_of_stay=operators, lower_bound=bound, status="feasible", solver="plain")


def _child(family: str, robots: int, operators: int, seed: int, solver: str, time_limit: float, queue) -> None:
    from attnplan.scheduling.bounds import problem_lower_bound
    from attnplan.check import check_plan
    from attnplan.scheduling.exact import solve_exact
    from attnplan.scheduling.greedy import solve_greedy

    problem = _instance(family, robots, operators, seed)
    stays = sum(len(r.critical) for r in problem.robots)
    started = time.perf_counter()
    nan = float("nan")
    try:
        if solver == "bound":
            value = problem_lower_bound(problem).value
            makespan, bound, status, valid = nan, value, "-", True
        else:
            if solver == "greedy":
                plan = solve_greedy(problem, time_limit=time_limit, seed=seed)
            elif solver == "plain" and problem.switch_time:
                plan = plain_switch_plan(problem, time_limit, seed)
            else:
                plain = solver == "plain"
                plan = solve_exact(problem, time_limit=time_limit, seed=seed, warm_start=not plain, redundant_bound=not plain)
            valid = not check_plan(problem, plan)
            makespan, bound, status = plan.makespan, plan.lower_bound, plan.status
    except Exception as error:  # a refusal is a result of the benchmark, not its end
        makespan, bound, status, valid = nan, nan, f"refused ({error})"[:80], True
    seconds = time.perf_counter() - started
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    queue.put(Run(family, robots, operators, seed, solver, makespan, bound, status, seconds, peak, stays, valid, problem.operators))


def run_one(family: str, robots: int, operators: int, seed: int, solver: str, time_limit: float) -> Run:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    process = ctx.Process(target=_child, args=(family, robots, operators, seed, solver, time_limit, queue))
    process.start()
    run = queue.get()
    process.join()
    return run


TABLE_COLUMNS = [
    "robots", "ops", "stays", "bound", "greedy", "greedy gap", "greedy s", "exact", "exact bound", "exact gap", "exact opt", "exact s",
    "exact MB", "plain", "plain bound", "plain gap", "plain opt", "plain s",
]


def _table(runs: list[Run]) -> list[str]:
    rows = []
    for m, p in sorted({(r.robots, r.operators) for r in runs}):
        chosen = {s: [r for r in runs if (r.robots, r.operators, r.solver) == (m, p, s)] for s in SOLVERS}

        def med(solver, attr):
            return median(getattr(r, attr) for r in chosen[solver])

        def opt(solver):
            if not chosen[solver]:
                return "-"
            refused = sum(r.status.startswith("refused") for r in chosen[solver])
            return f"{sum(r.status == 'optimal' for r in chosen[solver])}/{len(chosen[solver])}" + (f" ({refused} refused)" if refused else "")

        rows.append([
            m, p or number(med("greedy", "p"), 0), number(med("greedy", "stays"), 0), number(med("bound", "bound"), 1),
            number(med("greedy", "makespan"), 1), percent(med("greedy", "gap"), 2), number(med("greedy", "seconds"), 2),
            number(med("exact", "makespan"), 1), number(med("exact", "bound"), 1), percent(med("exact", "gap"), 2), opt("exact"),
            number(med("exact", "seconds"), 2), number(med("exact", "peak_mb"), 0),
            number(med("plain", "makespan"), 1), number(med("plain", "bound"), 1), percent(med("plain", "gap"), 2), opt("plain"),
            number(med("plain", "seconds"), 2),
        ])
    return table(TABLE_COLUMNS, rows, align="r" * len(TABLE_COLUMNS))


def _targets(runs: list[Run], time_limit: float) -> list[str]:
    family = runs[0].family
    if family in ("balanced", "switch", "speeds"):
        return _hard_targets(family, runs)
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


def _hard_targets(family: str, runs: list[Run]) -> list[str]:
    """Issue 13's targets for its families, each with the measured median and worst."""
    exact = [r for r in runs if r.solver == "exact"]

    def gaps(sizes, limit: float) -> str:
        chosen = [r for r in exact if r.robots in sizes]
        if not chosen:
            return "not run"
        values = [r.gap for r in chosen if r.makespan == r.makespan]
        met = sum(g <= limit for g in values)
        worst = 100 * max(values) if values else float("nan")
        return f"{met}/{len(chosen)} runs (median {100 * statistics.median(values):.3f}%, worst {worst:.3f}%)" if values else "no plan"

    if family == "balanced":
        small = [r for r in exact if r.robots == 16]
        lines = []
        if small:
            ok = sum(r.status == "optimal" and r.seconds <= 10.0 for r in small)
            lines.append(
                f"- m = 16 proven optimal within 10 s: {ok}/{len(small)} runs "
                f"(median {statistics.median(r.seconds for r in small):.2f} s; target: all, median <= 2 s)."
            )
        return lines + [f"- m = 32-128 gap <= 0.1%: {gaps((32, 64, 128), 0.001)}.", f"- m = 1,000 gap <= 0.5%: {gaps((1000,), 0.005)}."]
    if family == "switch":
        refused = sum(r.status.startswith("refused") for r in exact)
        return [
            f"- m <= 64 gap <= 2%: {gaps((16, 32, 64), 0.02)}.",
            f"- m = 128 and 1,000 gap <= 3%: {gaps((128, 1000), 0.03)}.",
            f"- exact refused: {refused} of {len(exact)} runs.",
        ]
    optimal = sum(r.status == "optimal" for r in exact if r.robots <= 128)
    return [
        f"- m <= 128 gap <= 0.1%: {gaps((16, 32, 64, 128), 0.001)}.",
        f"- proven optimal: {optimal}/{sum(r.robots <= 128 for r in exact)} runs up to m = 128.",
    ]


def write_report(runs: list[Run], *, time_limit: float, seeds: int, elapsed: float) -> list[str]:
    lines = header(
        "Scheduling benchmark",
        f"{seeds} seeded instance(s) per row up to "
        f"128 robots, 1 above in the standard and dense families (lengths 40-120, 0-4 critical segments per robot, speed 1, "
        f"one decimal), {seeds} at every size in the balanced, switch and speeds families "
        f"(`attnplan.instances.balanced_problem`; ops is the median p); time limit "
        f"{time_limit:g} s for greedy, exact and plain; each run in a fresh process, one at a time; total {elapsed / 60:.1f} min.",
    )
    lines += [
        "",
        "*exact*: CP-SAT warm-started from greedy, best lower bound as a redundant constraint, horizon = greedy "
        "makespan. *plain*: the straightforward cumulative model (no warm start, no redundant bound, serial horizon; "
        "its bound is CP-SAT's own; with a switch time, optional intervals per operator and an order literal per pair of "
        f"stays and operator, refused above {PLAIN_SWITCH_TERMS:,} terms). *bound*: `attnplan.scheduling.bounds.problem_lower_bound` alone. "
        "Gap = (makespan - proven bound) / makespan. Medians over the seeds; `opt` counts runs proven optimal. "
        "Peak memory is the run's whole process (Python and OR-Tools included).",
    ]
    for family in FAMILIES:
        chosen = [r for r in runs if r.family == family]
        if not chosen:
            continue
        lines += ["", f"## {family.capitalize()}: {DESCRIPTIONS[family]}", ""]
        lines += _table(chosen)
        lines += ["", "Targets:", ""] + _targets(chosen, time_limit)
    invalid = [r for r in runs if not r.valid]
    lines += ["", f"Plans rejected by the checker: {len(invalid)}."]
    return lines


def _sections(text: str) -> dict[str, str]:
    """The report's family sections by title, each up to the next section or the last line."""
    parts = text.split("\n## ")
    found = {}
    for part in parts[1:]:
        title = part.split(":", 1)[0]
        found[title] = "## " + part.split("\nPlans rejected by the checker")[0].rstrip("\n")
    return found


def _replace_sections(old: str, new: str, families: list[str], elapsed: float) -> str:
    """``old`` with the sections of ``families`` taken from ``new``, each marked as re-run."""
    fresh = _sections(new)
    for family in families:
        title = family.capitalize()
        if title not in fresh:
            continue
        rerun = fresh[title] + f"\n\n(This section re-run alone on {time.strftime('%Y-%m-%d')}, {elapsed / 60:.1f} min.)"
        current = _sections(old).get(title)
        old = old.replace(current, rerun) if current else old.replace("\nPlans rejected", "\n" + rerun + "\n\nPlans rejected")
    return old


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="sizes 8 and 16 only, one seed")
    parser.add_argument("--seeds", type=int, default=3, help="instances per (robots, operators) up to 128 robots")
    parser.add_argument("--time-limit", type=float, default=10.0)
    parser.add_argument("--output", type=Path, default=RESULTS / "scheduling.md")
    parser.add_argument("--families", nargs="+", choices=list(FAMILIES), default=list(FAMILIES))
    parser.add_argument(
        "--into", action="store_true", help="replace only these families' sections of --output (a re-run), keeping the rest"
    )
    args = parser.parse_args()
    seeds = 1 if args.quick else args.seeds
    runs: list[Run] = []
    started = time.perf_counter()
    for family in args.families:
        all_sizes = FAMILIES[family][1]
        sizes = {m: all_sizes[m] for m in (8, 16) if m in all_sizes} if args.quick else all_sizes
        for m, operator_counts in sizes.items():
            for p in operator_counts:
                for seed in range(1, (seeds if m <= 128 or FAMILIES[family][0] is None else 1) + 1):
                    for solver in SOLVERS:
                        if solver == "plain" and m > 1000:
                            continue  # building the plain model alone outlasts the time limit
                        run = run_one(family, m, p, seed, solver, args.time_limit)
                        runs.append(run)
                        print(
                            f"{family:>8} m={m:>5} p={p:>4} seed={seed} {solver:>6}: makespan {number(run.makespan, 1)} bound {number(run.bound, 1)} "
                            f"{run.status} {run.seconds:.2f} s {run.peak_mb:.0f} MB{'' if run.valid else ' INVALID'}",
                            flush=True,
                        )
    lines = write_report(runs, time_limit=args.time_limit, seeds=seeds, elapsed=time.perf_counter() - started)
    if args.into and args.output.exists():
        lines = [_replace_sections(args.output.read_text(), "\n".join(lines) + "\n", args.families, time.perf_counter() - started)]
    write("scheduling", lines, output=args.output)
    print("\n".join(lines))
    return 1 if any(not r.valid for r in runs) else 0


if __name__ == "__main__":
    sys.exit(main())
