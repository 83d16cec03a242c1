"""Lifelong run checker speed: a synthetic valid record of ROBOTS robots over TICKS ticks.

Each robot paces its own row of a 200-column map (so nobody collides), pausing now and then;
a dangerous band of 20 columns (a weld zone for two operators) crosses every row, and two
operators of the robot's own follow it through each crossing, covering the exposure exactly
at the half-edge boundaries. Tasks are errands on the robot's walk. Times check_run on the
record in memory, and load_run + check_run through a JSON file with --file.

    python bench/check_lifelong.py [ROBOTS [TICKS]] [--file]

Writes bench/results/check_lifelong.md.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from attnplan.check_lifelong import FORMAT, check_run, load_run
from attnplan.lifelong.problem import LifelongProblem, Task
from attnplan.model import Operator
from attnplan.workspace.grid import Zone, empty_grid, with_rectangles

WIDTH = 200
BAND = (90, 109)


def synthetic(robots: int, ticks: int, seed: int = 0) -> tuple[LifelongProblem, dict]:
    rng = np.random.default_rng(seed)
    grid = with_rectangles(empty_grid(WIDTH, robots, 4), dangerous=[[BAND[0], 0, BAND[1], robots - 1]], zones=[Zone("weld", 2)])
    moves_all, attention, tasks = [], [], []
    for r in range(robots):
        # A walk of +-1 steps and waits, bounced between the row's ends.
        steps = rng.choice([1, 1, 1, 0], size=ticks)
        x = np.empty(ticks + 1, dtype=np.int64)
        x[0] = int(rng.integers(0, WIDTH))
        direction = 1
        for t in range(ticks):
            if not 0 <= x[t] + direction * steps[t] < WIDTH:
                direction = -direction
            x[t + 1] = x[t] + direction * steps[t]
        change = np.flatnonzero(np.diff(x)) + 1
        at = np.r_[0, change]
        moves_all.append([[int(t), int(x[t]), r] for t in at])
        danger = (x >= BAND[0]) & (x <= BAND[1])
        exposed = np.flatnonzero(danger)
        if len(exposed):
            cut = np.flatnonzero(np.diff(exposed) > 1)
            firsts, lasts = exposed[np.r_[0, cut + 1]], exposed[np.r_[cut, len(exposed) - 1]]
            for a, b in zip(firsts, lasts):
                low, high = max(a - 0.5, 0.0), min(b + 0.5, float(ticks))
                attention += [{"operator": f"w{2 * r}", "robot": f"r{r}", "start": low, "end": high},
                              {"operator": f"w{2 * r + 1}", "robot": f"r{r}", "start": low, "end": high}]
        for t0 in range(0, ticks - 10, 50):
            done = [t0 + 3, t0 + 10]
            tasks.append({"errands": [[int(x[d]), r] for d in done], "revealed": t0, "robot": f"r{r}", "done": done})
    tasks.sort(key=lambda task: task["revealed"])
    for k, task in enumerate(tasks):
        task["id"] = k
    team = tuple(Operator(f"w{k}", frozenset({"weld"})) for k in range(2 * robots))
    starts = tuple((m[0][1], r) for r, m in enumerate(moves_all))
    problem = LifelongProblem(grid, tuple(f"r{r}" for r in range(robots)), starts, (None,) * robots,
                              tuple(Task(tuple(map(tuple, t["errands"]))) for t in tasks), len(tasks), len(team), team)
    record = {
        "format": FORMAT, "problem": "synthetic", "duration": ticks, "seed": seed, "shift_grace": 5.0,
        "robots": [{"name": f"r{r}", "moves": m} for r, m in enumerate(moves_all)],
        "attention": attention, "tasks": tasks, "metrics": {"tasks_finished": len(tasks)},
    }
    return problem, record


def main() -> None:
    from results_file import header, write

    numbers = [int(a) for a in sys.argv[1:] if a.isdigit()]
    robots, ticks = (numbers + [400, 5000])[:2] if len(numbers) < 2 else numbers[:2]
    problem, record = synthetic(robots, ticks)
    entries = sum(len(r["moves"]) for r in record["robots"])
    lines = [f"- {robots} robots x {ticks:,} ticks: {entries:,} moves, {len(record['attention']):,} attention entries, {len(record['tasks']):,} tasks"]
    began, cpu = time.perf_counter(), time.process_time()
    found = check_run(problem, record)
    lines.append(f"- check_run: {time.perf_counter() - began:.2f} s ({time.process_time() - cpu:.2f} s of CPU), {len(found)} violations")
    assert not found, found[:5]
    if "--file" in sys.argv:
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "run.json"
            path.write_text(json.dumps(record))
            began, cpu = time.perf_counter(), time.process_time()
            loaded = load_run(path)
            read = time.perf_counter() - began
            found = check_run(problem, loaded)
            lines.append(f"- load_run: {read:.2f} s; load_run + check_run: {time.perf_counter() - began:.2f} s "
                         f"({time.process_time() - cpu:.2f} s of CPU; {path.stat().st_size / 1e6:.0f} MB)")
            assert not found, found[:5]
    print("\n".join(lines))
    write("check_lifelong", header("Checking a lifelong run's record", "One run, wall and CPU seconds.") + [""] + lines)


if __name__ == "__main__":
    main()
