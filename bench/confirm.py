"""Confirmation before entering: 1,000 simulated runs of the 12-robot team mission
(examples/team12.yaml, its exact plan) with operators who confirm after a lognormal delay
(median 2 s, sigma 0.5), alone and with speed noise, stalls and 5% of offers never answered;
beside them the same plan run without confirmation.

Counted per run, independently of the controller: robots inside a segment before as many
operators as it needs had confirmed (the realised motion against the attention log), and
the plan checker on the realised run (capacity, attention, skills). Runs are spread over the
machine's cores. Writes bench/results/confirm.md.

    python bench/confirm.py [--runs N]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from results_file import header, table, write

ROOT = Path(__file__).resolve().parent.parent

CASES = {
    "no confirmation": dict(confirm=None, speed_noise=0.0, stall_prob=0.0, miss=0.0),
    "confirm, lognormal median 2 s": dict(confirm="lognormal:2,0.5", speed_noise=0.0, stall_prob=0.0, miss=0.0),
    "confirm + speed noise 0.1, stalls 1%, 5% offers missed": dict(confirm="lognormal:2,0.5", speed_noise=0.1, stall_prob=0.01, miss=0.05),
}


def plan_once():
    import yaml

    from attnplan.io import problem_from_data
    from attnplan.planning.planner import solve

    problem = problem_from_data(yaml.safe_load((ROOT / "examples" / "team12.yaml").read_text()))
    return solve(problem, "exact", time_limit=60, workers=2)


def chunk(job):
    from attnplan.execution.controller import ControllerOptions
    from attnplan.execution.robot import FaultModel
    from attnplan.execution.simulate import Confirmations, simulate
    from attnplan.io import parse_distribution

    plan, case, runs, seed = job
    spec = CASES[case]
    options = ControllerOptions(confirm_timeout=10.0 if spec["confirm"] else None)
    confirmations = Confirmations(parse_distribution(spec["confirm"], "confirm"), spec["miss"]) if spec["confirm"] else None
    report = simulate(plan, runs, FaultModel(speed_noise=spec["speed_noise"], stall_prob=spec["stall_prob"]), seed=seed, options=options, confirmations=confirmations)
    summary = report.summary()
    delays = [r.confirmed - r.offered for run in report.runs for r in run.execution.log if r.confirmed is not None and not r.dropped]
    return summary, report.makespans, delays, sum(run.execution.replans for run in report.runs)


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--chunk", type=int, default=25)
    args = parser.parse_args()
    began = time.perf_counter()
    plan = plan_once()
    rows = []
    with ProcessPoolExecutor(os.cpu_count()) as pool:
        for case in CASES:
            started = time.perf_counter()
            jobs = [(plan, case, min(args.chunk, args.runs - k), 1000 + k) for k in range(0, args.runs, args.chunk)]
            parts = list(pool.map(chunk, jobs))
            summaries = [p[0] for p in parts]
            spans = [x for p in parts for x in p[1]]
            delays = [x for p in parts for x in p[2]]
            total = {key: sum(s[key] for s in summaries) for key in ("runs", "completed", "violations", "unconfirmed_entries", "lapsed_offers", "overtime")}
            total["max_overtime"] = max(s["max_overtime"] for s in summaries)
            rows.append((case, total, spans, delays, sum(p[3] for p in parts), time.perf_counter() - started))
            print(case, total, flush=True)
    lines = header(
        "Confirmation before entering: 1,000 simulated runs",
        f"{args.runs} runs per case, seeded. Mission: examples/team12.yaml (12 robots, operators "
        f"ana [drone], ben [arm], cleo [drone, arm], breaks of ana 30-45 s and cleo 25-40 s); its exact plan, makespan "
        f"{plan.makespan:.3f} ({plan.status}). Confirmation timeout 10 s (then another able operator is offered the stay).",
    )
    lines += [""] + table(
        ["case", "runs", "completed", "inside unconfirmed", "capacity/attention/skill violations", "offers lapsed", "median delay (s)",
         "mean makespan", "p95 makespan", "re-plans per run", "shift overruns (longest, s)", "seconds"],
        [(case, total["runs"], total["completed"], total["unconfirmed_entries"], total["violations"], total["lapsed_offers"],
          float(np.median(delays)) if delays else None, float(np.mean(spans)) if spans else None,
          float(np.percentile(spans, 95)) if spans else None, replans / total["runs"],
          f"{total['overtime']} ({total['max_overtime']:.2f})", seconds)
         for case, total, spans, delays, replans, seconds in rows],
        align="lrrrrrrrrrrr", digits={"re-plans per run": 2, "seconds": 0},
    )
    lines += [
        "",
        "'inside unconfirmed' compares each robot's realised motion (when it left a segment's start) with the attention log "
        "(when its operators confirmed); the violations are the plan checker's on the realised run (more operators needed than "
        "there are, a stay not covered by enough operators, an operator without the segment's skill). A shift overrun is an "
        "operator kept past the end of a shift by a robot that was slower than planned, or by a stay granted within the "
        "shift grace (5 s: a stay may be planned to end when the shift ends, and a robot a little late would otherwise wait out "
        "the break): the controller never leaves a robot alone inside a segment.",
        "",
        f"{time.perf_counter() - began:.0f} s in all.",
        "",
    ]
    write("confirm", lines)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
