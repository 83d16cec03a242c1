"""Draw the README's figures from the demo scenario: `make figures` (writes docs/figures/).

Runs the same commands as `make demo` through the CLI, so the pictures show what users get.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from attnplan.cli import main

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "figures"


def run(*argv: str) -> None:
    code = main([*argv])
    if code != 0:
        sys.exit(f"attnplan {' '.join(argv)} failed with exit code {code}")


def make() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as work:
        work = Path(work)
        figure4, scenario = ROOT / "examples" / "figure4.yaml", work / "scenario.yaml"
        run("solve", str(figure4), "--solver", "exact", "-o", str(work / "figure4.plan.json"), "-q")
        run("solve", str(figure4), "--solver", "rrt", "--save-tree", str(work / "tree.json"), "-o", str(work / "rrt.plan.json"), "-q")
        # The paper's robots, without bodies, as `make demo` (the before/after view needs them).
        run("generate", "--robots", "8", "--operators", "2", "--size", "40x40", "--seed", "4", "--no-collisions", "-o", str(scenario), "-q")
        run("solve", str(scenario), "--replan", "joint", "-o", str(work / "scenario.plan.json"), "-q")
        plan, problem = str(work / "scenario.plan.json"), ("--problem", str(scenario))
        run("show", plan, *problem, "--what", "replan", "-o", str(OUT / "scenario-replan.png"), "-q")
        run("show", plan, *problem, "--what", "timeline", "-o", str(OUT / "scenario-timeline.png"), "-q")
        run("show", plan, *problem, "-o", str(OUT / "scenario.gif"), "-q")
        run("show", str(work / "figure4.plan.json"), "--what", "space", "-o", str(OUT / "figure4-space.png"), "-q")
        run("simulate", str(work / "figure4.plan.json"), "--runs", "1", "--speed-noise", "0.2", "--message-loss", "0.1",
            "--stall-prob", "0.02", "--seed", "1", "--trace", str(work / "realised.plan.json"), "--json")
        run("show", str(work / "figure4.plan.json"), "--compare", str(work / "realised.plan.json"), "--what", "compare",
            "-o", str(OUT / "planned-vs-realised.png"), "-q")
        run("show", str(work / "rrt.plan.json"), "--tree", str(work / "tree.json"), "--what", "tree", "-o", str(OUT / "figure4-tree.png"), "-q")
        # Named operators: who watches whom, and the breaks (hatched).
        run("solve", str(ROOT / "examples" / "team12.yaml"), "--solver", "exact", "-o", str(work / "team12.plan.json"), "-q")
        run("show", str(work / "team12.plan.json"), "--what", "timeline", "-o", str(OUT / "team12-timeline.png"), "-q")
    from attnplan.plotting.table1 import read_table1_csv, save_table1_figure

    save_table1_figure(read_table1_csv(ROOT / "bench" / "results" / "table1.csv"), OUT / "table1.png")
    print(f"figures written to {OUT}")


if __name__ == "__main__":
    make()
