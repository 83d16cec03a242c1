"""Are the faster runs as good? Realised makespans of this code and of the code before issue 16.

Writes bench/results/soak_quality.md. The two codes do not make the same runs (this one polls
a robot busy past its expected end less and less often, and its simulator orders events of
the same instant differently; a run diverges from the first difference on), so the question
is whether the means differ beyond their standard errors. Noisy runs (speed noise 0.2,
message loss 0.1, stall probability 0.02), seed 1, greedy plans of bench/soak.py's 16- and
50-robot missions; also this code polling every ack timeout (query_interval 0.25 s, the old
behaviour) against its default back-off.

    python bench/soak_quality.py [RUNS_16] [RUNS_50]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results_file import ROOT, header, table, write
from soak import BASELINE, fleet_problem

from attnplan.io import write_plan
from attnplan.planning.planner import solve

_RUNS = r"""
import json, sys, time
from attnplan.execution.robot import FaultModel
from attnplan.execution.simulate import simulate
from attnplan.io import load_plan
options = {}
if len(sys.argv) > 3:
    from attnplan.execution.controller import ControllerOptions
    options["options"] = ControllerOptions(query_interval=float(sys.argv[3]))
report = simulate(load_plan(sys.argv[1]), int(sys.argv[2]), FaultModel(speed_noise=0.2, message_loss=0.1, stall_prob=0.02), seed=1, **options)
s = report.summary()
print(json.dumps({"makespans": [r.makespan for r in report.runs], "messages": s["messages"], "violations": s["violations"]}))
"""


def measure(code: str, plan: Path, runs: int, *extra: str) -> dict:
    out = subprocess.run([sys.executable, "-c", _RUNS, str(plan), str(runs), *extra], env={**os.environ, "PYTHONPATH": code},
                         check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def stats(makespans: list) -> tuple[float, float, int]:
    done = [x for x in makespans if x is not None]
    mean = sum(done) / len(done)
    var = sum((x - mean) ** 2 for x in done) / max(1, len(done) - 1)
    return mean, (var / len(done)) ** 0.5, len(done)


def run(argv: list[str]) -> int:
    counts = {16: int(argv[0]) if argv else 100, 50: int(argv[1]) if len(argv) > 1 else 20}
    started = time.monotonic()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", BASELINE, "src"], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
        codes = {"before issue 16": str(folder / "src"), "now": str(ROOT / "src"), "now, polling every 0.25 s": str(ROOT / "src")}
        for robots, runs in counts.items():
            plan = folder / f"fleet{robots}.plan.json"
            write_plan(solve(fleet_problem(robots), "greedy", time_limit=5), plan)
            for label, code in codes.items():
                result = measure(code, plan, runs, *(["0.25"] if "polling" in label else []))
                mean, error, done = stats(result["makespans"])
                rows.append((robots, label, runs, done, mean, error, result["messages"], result["violations"]))
                print(f"{robots} robots, {label}: mean {mean:.2f} +- {error:.2f}", flush=True)
    lines = header(
        "Realised makespans before and after issue 16",
        f"{(time.monotonic() - started) / 60:.1f} min in all. Noisy runs (speed noise 0.2, loss 0.1, "
        f"stalls 0.02), seed 1; 'before' is commit {BASELINE}.",
        note="shared",
    )
    lines += [""] + table(
        ["robots", "code", "runs", "completed", "mean realised makespan", "standard error", "messages", "violations"],
        [(r, label, n, done, mean, error, f"{messages:,}", violations) for r, label, n, done, mean, error, messages, violations in rows],
        align="rlrrrrrr", digits=2,
    )
    write("soak_quality", lines)
    print("\n".join(lines))
    return 0 if all(row[-1] == 0 for row in rows) else 1


if __name__ == "__main__":
    sys.exit(run(sys.argv[1:]))
