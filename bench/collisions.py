"""Collision checking speed: the checker's exact disc test on the MAPF benchmark maps.

Writes bench/results/collisions.md. For K agents of a shared scen file, every robot drives
its shortest path at full speed after a random start delay, so paths cross and many pairs
come close: the broad phase has real work and the narrow phase finds many collisions. The
issue's target is 400 robots on random-32-32-20 in at most 5 s. Medians of 5 runs.

    python bench/collisions.py
"""

from __future__ import annotations

import math
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from attnplan.check import check_collisions
from attnplan.model import Policy, Robot
from attnplan.workspace.astar import shortest_path
from attnplan.workspace.grid import path_length
from attnplan.workspace.movingai import load_map
from attnplan.workspace.scen import parse_scen, scen_agents

MAPS = Path(__file__).resolve().parent.parent.parent / "shared" / "maps"
RESULTS = Path(__file__).parent / "results" / "collisions.md"
RUNS = 5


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
    rows = []
    for name, counts in (("random-32-32-20", (100, 200, 400)), ("den520d", (100, 400))):
        for agents in counts:
            robots, policies = instance(name, agents)
            seconds, found = [], 0
            for _ in range(RUNS):
                started = time.perf_counter()
                found = len(check_collisions(robots, policies, math.sqrt(2) / 4))
                seconds.append(time.perf_counter() - started)
            rows.append((name, agents, sum(len(r.path) for r in robots), found, statistics.median(seconds), max(seconds)))
            print(rows[-1], flush=True)
    lines = [
        "# Collision checking (bench/collisions.py)",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores (shared), Python {platform.python_version()}; "
        f"median and worst of {RUNS} runs each. Robots drive shortest paths at full speed after a random delay in [0, 10] s",
        "(scen file 1, first K rows), so many pairs collide; radius sqrt(2)/4.",
        "",
        "| map | robots | path cells | colliding pairs | median s | worst s |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    lines += [f"| {n} | {k} | {c} | {f} | {m:.3f} | {w:.3f} |" for n, k, c, f, m, w in rows]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines) + "\n")
    print(f"written {RESULTS}")


if __name__ == "__main__":
    main()
