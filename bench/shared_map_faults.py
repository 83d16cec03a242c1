"""1,000 fault runs of a 50-robot shared-map plan: no collision, no attention violation.

Generates the first 50 rows of random-32-32-20-random-1.scen with 4 dangerous rectangles and
p = 2 (`attnplan generate`), plans it with `attnplan solve --replan joint`, and executes the
plan 1,000 times in `attnplan simulate` with speed noise 0.2, 10% message loss and stalls
(probability 0.02 per step). The controller keeps the plan's move order (a robot enters a cell
only once the robots ordered before it have left it) and at most p grants; the simulator's
independent check counts collisions (exact disc test on the realised motion), the minimum
separation and attention violations. Writes bench/results/shared_map_faults.md.

    python bench/shared_map_faults.py [--runs N]
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results_file import header, number, table, write

MAPS = Path(__file__).resolve().parent.parent.parent / "shared" / "maps"


def attnplan(*args: str) -> str:
    done = subprocess.run([sys.executable, "-m", "attnplan", *args], capture_output=True, text=True, check=True)
    return done.stdout


def main() -> int:
    runs = int(sys.argv[sys.argv.index("--runs") + 1]) if "--runs" in sys.argv else 1000
    if not (MAPS / "scen").exists():
        print(f"no scen files under {MAPS}: nothing to measure")
        return 0
    began = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        scenario, plan = Path(folder) / "scenario.yaml", Path(folder) / "plan.json"
        attnplan("generate", "--map", str(MAPS / "random-32-32-20.map"), "--scen", str(MAPS / "scen" / "random-32-32-20-random-1.scen"),
                 "--agents", "50", "--dangerous", "4", "--operators", "2", "--seed", "1", "-o", str(scenario))
        solved = attnplan("solve", str(scenario), "--replan", "joint", "--time-limit", "30", "-o", str(plan))
        faults = ["--speed-noise", "0.2", "--message-loss", "0.1", "--stall-prob", "0.02"]
        started = time.perf_counter()
        report = json.loads(attnplan("simulate", str(plan), *faults, "--runs", str(runs), "--seed", "0", "--json"))
        seconds = time.perf_counter() - started
    lines = header(
        "Executing a 50-robot shared-map plan under faults",
        f"{runs} runs in {seconds:.0f} s, {(time.perf_counter() - began) / 60:.1f} min in all.",
        note="shared with other jobs",
    )
    lines += [
        "",
        "Scenario: the first 50 rows of `random-32-32-20-random-1.scen`, 4 random dangerous rectangles (seed 1), p = 2, "
        "discs of radius sqrt(2)/4; plan: `attnplan solve --replan joint` (" + solved.strip().splitlines()[0] + "). "
        f"Faults: `{' '.join(faults)}`.",
        "",
    ]
    lines += table(
        ["runs", "completed", "collisions", "min separation (2r = 0.707)", "attention violations", "max supervised", "planned makespan",
         "mean realised", "p95 realised", "re-plans", "messages lost"],
        [(report["runs"], report["completed"], report["collisions"], number(report["min_separation"], 4), report["violations"],
          max(report["max_supervised"]), number(report["planned_makespan"], 1), number(report["mean_makespan"], 1),
          number(report["p95_makespan"], 1), report["replans"], f"{report['lost_messages']} of {report['messages']}")],
        align="r" * 11,
    )
    lines += ["", "Target (issue 12): 0 collisions and 0 attention violations in 1,000 fault runs."]
    write("shared_map_faults", lines)
    print(f"wrote bench/results/shared_map_faults.md: {report['collisions']} collisions, {report['violations']} violations in {report['runs']} runs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
