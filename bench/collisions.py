"""Collision checking speed: the checker's exact disc test on the MAPF benchmark maps.

Writes bench/results/collisions.md. For K agents of a shared scen file, every robot drives
its shortest path after a random start delay, so paths cross and many pairs come close: the
broad phase has real work and the narrow phase finds many collisions. Two kinds of motion:
full speed (plan format 1), and with acceleration limits (format 2: speeding up at 0.5,
cruising, braking at 0.5). Side by side, in the same run: today's test (the real motion,
closest approach from a cubic's roots) and the test before issue 26 (commit 4a55d40: straight
chords between breakpoints, which misjudges format 2), with how many pairs each reports.
The target of issue 10 is 400 robots on random-32-32-20 in at most 5 s. Medians of 5 runs.

    python bench/collisions.py
"""

from __future__ import annotations

import importlib.util
import math
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from attnplan.check import check_collisions
from attnplan.model import Policy, Robot
from attnplan.scheduling.kinematics import free_run
from attnplan.workspace.astar import shortest_path
from attnplan.workspace.grid import path_length
from attnplan.workspace.movingai import load_map
from attnplan.workspace.scen import parse_scen, scen_agents

from results_file import header, ratio, table, write

MAPS = Path(__file__).resolve().parent.parent.parent / "shared" / "maps"
RUNS = 5
BEFORE = "4a55d40"  # the checker before issue 26


def checker_before():
    """check.py as it was at BEFORE, loaded beside today's (it imports only attnplan.model)."""
    source = subprocess.run(["git", "show", f"{BEFORE}:src/attnplan/check.py"], capture_output=True, text=True, check=True,
                            cwd=Path(__file__).parent).stdout
    spec = importlib.util.spec_from_loader("attnplan._check_before", loader=None)
    module = importlib.util.module_from_spec(spec)
    module.__package__ = "attnplan"
    sys.modules[spec.name] = module
    exec(compile(source, f"{BEFORE}:check.py", "exec"), module.__dict__)  # noqa: S102 - our own file from git
    return module


def profiled(policy: Policy) -> Policy:
    """The same wait, then the run at acceleration limits 0.5 (format 2)."""
    (_, _), (wait, _), (_, length) = policy.breakpoints
    run = free_run(length, 1.0, 0.5, 0.5)
    return Policy(((0.0, 0.0),) + tuple((wait + t, x) for t, x, _ in run), (0.0,) + tuple(v for *_, v in run))


def instance(name: str, agents: int, seed: int = 0):
    grid = load_map(MAPS / f"{name}.map")
    pairs = scen_agents(parse_scen((MAPS / "scen" / f"{name}-random-1.scen").read_text(), name), agents, grid, name)
    rng = np.random.default_rng(seed)
    robots, policies = [], []
    for k, (start, goal) in enumerate(pairs):
        path = shortest_path(grid, start, goal)
        length = path_length(path)
        wait = float(rng.uniform(0, 10))
        robots.append(Robot(f"a{k + 1}", length, 1.0, (), tuple(path)))
        policies.append(Policy(((0.0, 0.0), (wait, 0.0), (wait + length, length))))
    return robots, policies


def main() -> None:
    if not MAPS.is_dir():
        raise SystemExit(f"{MAPS} is not there: the benchmark maps come from ../shared/maps")
    before = checker_before()
    rows = []
    for name, counts in (("random-32-32-20", (100, 200, 400)), ("den520d", (100, 400))):
        for agents in counts:
            robots, flat = instance(name, agents)
            for motion, policies in (("full speed", flat), ("acceleration 0.5", [profiled(p) for p in flat])):
                timed = {}
                for label, test in (("today", check_collisions), ("before", before.check_collisions)):
                    seconds, found = [], 0
                    for _ in range(RUNS):
                        started = time.perf_counter()
                        found = len(test(robots, policies, math.sqrt(2) / 4))
                        seconds.append(time.perf_counter() - started)
                    timed[label] = (found, statistics.median(seconds), max(seconds))
                rows.append((name, agents, motion, sum(len(r.path) for r in robots), timed["today"], timed["before"]))
                print(rows[-1], flush=True)
    lines = header(
        "Collision checking (bench/collisions.py)",
        f"Median and worst of {RUNS} runs each. Robots drive shortest paths after a random delay in [0, 10] s "
        "(scen file 1, first K rows), so many pairs collide; radius sqrt(2)/4. At full speed (format 1), or speeding up "
        "and braking at 0.5 (format 2). Today's test follows the real motion (a cubic's roots per common piece); the "
        f"test before issue 26 ({BEFORE}) joins breakpoints with straight lines, so its pairs for format 2 are wrong.",
        note="shared",
    )
    lines += [""] + table(
        ["map", "robots", "motion", "path cells", "colliding pairs", "median s", "worst s", "before: pairs", "before: median s", "ratio"],
        [(n, k, m, c, t[0], t[1], t[2], b[0], b[1], ratio(t[1], b[1])) for n, k, m, c, t, b in rows],
        align="lrlrrrrrrr", digits={"ratio": 2},
    )
    print(f"written {write('collisions', lines)}")


if __name__ == "__main__":
    main()
