"""Plans that survive reality: nominal, margin and robust plans executed under faults.

For the Figure 4 example and a 16-robot random mission (examples/random16.yaml), plans each
with `attnplan solve` (exact): the nominal optimum, a 1 s margin, robust plans for speed noise
0.2 (quantile 0.8 and 0.95; the 16-robot mission: nominal and robust 0.95 only); and, as the
floor no plan can beat, the same robots with as many operators as robots (nobody waits). Then runs every plan `--runs` times through
`attnplan simulate` with the same seeded faults (speed noise 0.2, message loss 0.1, stalls
0.02 per step; and speed noise alone, the noise the robust plans are made for), two plans at a
time on the two cores. For Figure 4 it also computes, in a model of the drive (unit steps,
speed noise and stalls, no messages), the p95 makespan of the operator order chosen with
hindsight in every scenario: a bound on what any plan's order could reach.
Writes bench/results/robust.md.

    python bench/robust.py [--runs N] [--runs-large N] [--runs-large-noise N] [--only figure4|random16]
"""

from __future__ import annotations

import argparse
import itertools
import json
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from results_file import header, percent, ratio, table, write

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results" / "robust.md"  # read back by --only
MISSIONS = {"figure4": ROOT / "examples" / "figure4.yaml", "random16": ROOT / "examples" / "random16.yaml"}
FAULTS = {
    "all faults": ["--speed-noise", "0.2", "--message-loss", "0.1", "--stall-prob", "0.02"],
    "speed noise only": ["--speed-noise", "0.2"],
}
PLANS = {
    "nominal": [],
    "margin 1 s": ["--margin", "1"],
    "robust Q=0.8": ["--robust", "--speed-noise", "0.2", "--quantile", "0.8"],
    "robust Q=0.95": ["--robust", "--speed-noise", "0.2", "--quantile", "0.95"],
}


def attnplan(*args: str) -> str:
    done = subprocess.run([sys.executable, "-m", "attnplan", *args], capture_output=True, text=True, check=True)
    return done.stdout


# The 16-robot mission takes ten times longer per run: its key plans only.
LARGE_PLANS = ("nominal", "robust Q=0.95")


def plan_all(mission: Path, folder: Path, names) -> dict[str, dict]:
    """The named plans of the mission, written to ``folder``; name -> {path, data}."""
    plans = {}
    for name, flags in PLANS.items():
        if name not in names:
            continue
        path = folder / f"{mission.stem}-{name.replace(' ', '_').replace('=', '')}.json"
        attnplan("solve", str(mission), "--solver", "exact", "--time-limit", "10", "-o", str(path), "-q", *flags)
        plans[name] = {"path": path, "data": json.loads(path.read_text())}
    # The floor: one operator per robot, so nobody waits for one.
    data = __import__("yaml").safe_load(mission.read_text())
    data["operators"] = len(data["robots"])
    relaxed = folder / f"{mission.stem}-relaxed.yaml"
    relaxed.write_text(json.dumps(data))
    path = folder / f"{mission.stem}-floor.json"
    attnplan("solve", str(relaxed), "--solver", "exact", "-o", str(path), "-q")
    plans["floor (p = robots)"] = {"path": path, "data": json.loads(path.read_text())}
    return plans


def simulate(path: Path, faults: list[str], runs: int) -> dict:
    return json.loads(attnplan("simulate", str(path), *faults, "--runs", str(runs), "--seed", "0", "--json"))


def hindsight_bound(mission: Path, runs: int = 4000) -> tuple[float, float, float]:
    """p95 makespan of the nominal order and of the best order per scenario (hindsight), in a
    model of the drive; one operator only (Figure 4). Returns (nominal p95, hindsight p95, ratio)."""
    from attnplan.io import load_problem
    from attnplan.model import Robustness
    from attnplan.noise import DriveNoise
    from attnplan.planning.planner import solve
    from attnplan.planning.robust import sample_piece_times

    problem = load_problem(mission)
    assert problem.operators == 1
    rng = np.random.default_rng(0)
    times = [sample_piece_times(r, Robustness(DriveNoise(0.2, stall_prob=0.02)), runs, rng) for r in problem.robots]
    names = [r.name for r in problem.robots]

    def finish(order):
        clock = [np.zeros(runs) for _ in names]
        free = np.zeros(runs)
        for i, j in order:
            free = clock[i] = np.maximum(clock[i] + times[i][:, 2 * j], free) + times[i][:, 2 * j + 1]
        return np.max([clock[i] + times[i][:, -1] for i in range(len(names))], axis=0)

    plan = solve(problem, "exact")
    count = [0] * len(names)
    nominal = []
    for a in sorted(plan.attention, key=lambda a: a.start):
        i = names.index(a.robot)
        nominal.append((i, count[i]))
        count[i] += 1
    orders = []
    for seq in set(itertools.permutations([i for i, r in enumerate(problem.robots) for _ in r.critical])):
        seen = [0] * len(names)
        order = []
        for i in seq:
            order.append((i, seen[i]))
            seen[i] += 1
        orders.append(order)
    best = np.min([finish(o) for o in orders], axis=0)
    ours = float(np.percentile(finish(nominal), 95))
    return ours, float(np.percentile(best, 95)), float(np.percentile(best, 95)) / ours


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--runs-large", type=int, default=1000, help="runs of the 16-robot mission")
    parser.add_argument("--runs-large-noise", type=int, default=200, help="runs of the 16-robot mission with speed noise only")
    parser.add_argument("--only", choices=sorted(MISSIONS))
    args = parser.parse_args()
    began = time.perf_counter()
    sections = []
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(2) as pool:
        for key, mission in MISSIONS.items():
            if args.only and key != args.only:
                continue
            small = key == "figure4"
            runs = {"all faults": args.runs if small else args.runs_large, "speed noise only": args.runs if small else args.runs_large_noise}
            plans = plan_all(mission, Path(tmp), PLANS if small else LARGE_PLANS)
            jobs = {(f, p): pool.submit(simulate, plans[p]["path"], flags, runs[f]) for f, flags in FAULTS.items() for p in plans}
            results = {k: job.result() for k, job in jobs.items()}
            sections.append(section(key, mission, plans, results, runs))
            if key == "figure4":
                ours, best, share = hindsight_bound(mission)
                sections.append(
                    f"Hindsight bound (Figure 4, one operator): in a model of the drive (unit steps, speed noise 0.2, stalls 0.02, "
                    f"no messages; 4,000 scenarios), the nominal operator order has p95 makespan {ours:.2f} s and the best of all "
                    f"{len(list(set(itertools.permutations('0001112'))))} orders chosen with hindsight in every scenario {best:.2f} s: "
                    f"ratio {share:.3f}. No plan, whatever order and timing it picks, gets its p95 below about {share:.2f}x the "
                    "nominal plan's in this model: the stays of the one operator, stalls included, are the makespan.\n"
                )
    lines = header(
        "Plans that survive reality",
        f"{(time.perf_counter() - began) / 60:.1f} min in all. Plans by `attnplan solve --solver exact "
        "--time-limit 10`; every plan runs with the same seeded faults (`--seed 0`) through `attnplan simulate` (the controller, "
        "default options: re-plan when 5 s late, greedy re-plans; a robust plan's re-plans are robust too).",
        note="two simulations at a time",
    )
    lines += [
        "",
        "Columns: planned makespan (the plan's timeline; for robust plans the robots drive slower than they can), at full speed "
        "(robots at full speed holding to the planned entries), realised mean and p95 over the completed runs, re-plans per run, "
        "held (seconds per run a robot waited for an operator, all robots: without the arbiter, capacity exceeded), held in (share "
        "of runs with any such wait), coverage (robust plans: share of fresh sampled scenarios in which capacity holds without the "
        "arbiter, as the plan states it).",
        "",
    ]
    lines += sections
    if args.only and RESULTS.exists():  # keep the other mission's section
        old = RESULTS.read_text()
        marker = f"## {args.only}"
        lines += ["## " + s for s in old.split("\n## ")[1:] if not ("## " + s).startswith(marker)]
    write("robust", lines)
    print("\n".join(lines))
    return 0


def section(key: str, mission: Path, plans: dict, results: dict, runs: int) -> str:
    nominal = plans["nominal"]["data"]["makespan"]
    lines = [f"## {key}: `{mission.relative_to(ROOT)}`", ""]
    for faults in FAULTS:
        lines += [
            f"**{faults}** (`{' '.join(FAULTS[faults])}`), {runs[faults]} runs per plan",
            "",
        ]
        base = results[(faults, "nominal")]["p95_makespan"]
        rows = []
        for name, plan in plans.items():
            r = results[(faults, name)]
            data = plan["data"]
            robust = data["stats"].get("robust", {})
            rows.append((name, data["makespan"], ratio(data["makespan"], nominal), robust.get("nominal_makespan", data["makespan"]),
                         r["mean_makespan"], r["p95_makespan"], ratio(r["p95_makespan"], base), r["replans"] / r["runs"], r["mean_held"],
                         percent(r["held_runs"] / r["runs"]), percent(robust["coverage"]) if robust else "-", r["completed"], r["violations"]))
        lines += table(
            ["plan", "planned", "vs nominal", "at full speed", "mean", "p95", "p95 vs nominal", "re-plans/run", "held s/run", "held in",
             "coverage", "completed", "violations"],
            rows, align="lrrrrrrrrrrrr",
            digits={"planned": 2, "vs nominal": 3, "at full speed": 2, "mean": 2, "p95": 2, "p95 vs nominal": 3, "re-plans/run": 2, "held s/run": 2},
        )
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
