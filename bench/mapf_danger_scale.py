"""The one-shot planner at scale with danger (issue 29): dense shared maps, 4 dangerous rectangles, p = 2.

Writes bench/results/mapf_danger_scale.md. Instances: the first K rows of the shared generated
scen files (../shared/maps/scen/<map>-random-<n>.scen, n = 1..5), 8-connected, discs of radius
sqrt(2)/4, unit speeds, p = 2, and 4 random dangerous rectangles seeded by n.

The benchmark's decision (issue 29). bench/mapf.py's rectangles (sides of 2 cells up to 30% of
the map's, anywhere) cover start cells; since a robot whose start cell is dangerous is watched
from t = 0 (``Robot.starts_inside``, ``shared_map.require_parked_watched``), more than p such
robots make the instance infeasible by definition, and on every instance here every scen file
has more than 2 (10 to 79 at K = 200 and 400 on random-32-32-20, 3 to 28 on den520d at K = 100,
19 to 91 on random-64-64-20 at K = 400; the "old rectangles refused" column counts them: those
instances are refused before any search, correctly, and bench/mapf.py's danger columns, measured
before the rule, describe instances that are now infeasible). Loosening the rule to keep the old instances would
plan robots unwatched in danger at t = 0, so the rule stays and the instances change: here
each rectangle keeps bench/mapf.py's draw (same size law, same rng seeded by n) but is drawn
again, seeded, while it would cover a robot's start cell or no free cell, as the lifelong
benchmark does (bench/lifelong.py, "none on a start cell"); a size that fits nowhere after 200
positions is drawn again too. Goals may lie in danger (a robot watched on its way in), and
routes cross it freely. On a dense map this favours small rectangles (the covered share of
free cells and how many robots' shortest routes cross danger are reported per run, so the
difficulty is visible).

Each solve is ``replan_with_bodies(scenario, "joint", time_limit=T)`` in this process (what
`attnplan solve --replan joint` runs), whose plan has passed `check` with the exact collision
test; a run succeeds within 1.05x the limit. Bound = the plan's lower bound (the larger of the
longest shortest-route travel time and the operators' least work, ``routing.operator_load_bound``).

    PYTHONPATH=src python bench/mapf_danger_scale.py [--only MAP:K ...] [--scens 1,2,3]
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from attnplan.errors import AttnplanError
from attnplan.io import problem_from_data
from attnplan.model import Scenario
from attnplan.planning.shared_map import replan_with_bodies, require_parked_watched, route_bounds, shortest_robots
from attnplan.workspace.generate import scen_scenario_data
from attnplan.workspace.movingai import load_map

from results_file import header, table, write

MAPS = Path(__file__).resolve().parent.parent.parent / "shared" / "maps"
CASES = [("random-32-32-20", 200, 30.0), ("random-32-32-20", 400, 30.0), ("den520d", 100, 60.0), ("random-64-64-20", 400, 30.0)]
SCENS = (1, 2, 3, 4, 5)
RECTANGLES = 4


def free_rectangles(name: str, starts: list[tuple[int, int]], seed: int) -> list[list[int]]:
    """4 rectangles of bench/mapf.py's size law, none covering a start cell (see the docstring)."""
    grid = load_map(MAPS / f"{name}.map")
    free = ~grid.blocked
    occupied = np.zeros_like(free)
    for x, y in starts:
        occupied[y, x] = True
    rng = np.random.default_rng(seed)
    rects = []
    while len(rects) < RECTANGLES:
        w = min(grid.width, int(rng.integers(2, max(3, int(grid.width * 0.3)) + 1)))
        h = min(grid.height, int(rng.integers(2, max(3, int(grid.height * 0.3)) + 1)))
        for _ in range(200):
            x0, y0 = int(rng.integers(0, grid.width - w + 1)), int(rng.integers(0, grid.height - h + 1))
            box = (slice(y0, y0 + h), slice(x0, x0 + w))
            if not occupied[box].any() and free[box].any():
                rects.append([x0, y0, x0 + w - 1, y0 + h - 1])
                break
    return rects


def scenario(name: str, scen: int, robots: int, old: bool = False) -> Scenario:
    """The instance; ``old``: bench/mapf.py's rectangles (which may cover starts)."""
    data = scen_scenario_data(MAPS / f"{name}.map", MAPS / "scen" / f"{name}-random-{scen}.scen", robots, 2,
                              rng=np.random.default_rng(scen), dangerous_regions=RECTANGLES if old else 0, relative_to="/")
    data["workspace"].update(map=str(MAPS / f"{name}.map"), collisions=True, connectivity=8)
    if not old:
        data["workspace"]["dangerous"] = free_rectangles(name, [tuple(r["start"]) for r in data["robots"]], scen)
    return problem_from_data(data, "<bench>")


def parked(problem: Scenario) -> int:
    return sum(1 for r in problem.robots if r.start != r.goal and problem.grid.is_dangerous(r.start))


def run(problem: Scenario, limit: float) -> dict:
    started = time.perf_counter()
    try:
        plan = replan_with_bodies(problem, "joint", time_limit=limit)
    except AttnplanError as error:
        return {"ok": False, "seconds": time.perf_counter() - started, "error": f"{type(error).__name__}: {str(error)[:80]}"}
    seconds = time.perf_counter() - started
    ok = seconds <= limit * 1.05
    return {"ok": ok, "seconds": seconds, "makespan": plan.makespan, "bound": plan.lower_bound,
            "routes": plan.stats.get("routes", ""), "error": "" if ok else "over the limit"}


def main() -> int:
    only = [a.split(":") for a in sys.argv[sys.argv.index("--only") + 1:] if ":" in a] if "--only" in sys.argv else None
    scens = tuple(int(s) for s in sys.argv[sys.argv.index("--scens") + 1].split(",")) if "--scens" in sys.argv else SCENS
    began = time.perf_counter()
    summary, details = [], []
    for name, robots, limit in CASES:
        if only is not None and [name, str(robots)] not in only:
            continue
        refused = sum(1 for scen in scens if parked(scenario(name, scen, robots, old=True)) > 2)
        runs = []
        for scen in scens:
            problem = scenario(name, scen, robots)
            require_parked_watched(problem)  # never raises here: no start is dangerous
            free = ~problem.grid.blocked
            share = float((problem.grid.dangerous & free).sum() / free.sum())
            crossing = sum(1 for r in shortest_robots(problem).values() if r.critical)
            travel = route_bounds(problem)[0][0]
            result = run(problem, limit)
            runs.append(result)
            details.append([name, str(robots), str(scen), f"{share:.1%}", str(crossing), f"{travel:.1f}", f"{result['seconds']:.1f}",
                            f"{result['makespan']:.1f}" if result["ok"] else "", f"{result['bound']:.1f}" if result["ok"] else "",
                            result.get("routes") or result["error"]])
            print(name, robots, scen, f"{share:.1%}", crossing, result, flush=True)
        done = [r for r in runs if r["ok"]]
        summary.append([name, str(robots), f"{limit:g}", f"{refused}/{len(scens)}", f"{len(done)}/{len(runs)}",
                        f"{statistics.median(r['seconds'] for r in done):.1f} (max {max(r['seconds'] for r in done):.1f})" if done else "-",
                        f"{statistics.median(r['makespan'] / r['bound'] for r in done):.2f} (max {max(r['makespan'] / r['bound'] for r in done):.2f})" if done else "-"])
        write_results(summary, details, began)
    write_results(summary, details, began)
    return 0


def write_results(summary, details, began) -> None:
    lines = header("The one-shot planner at scale with danger (issue 29)",
                   f"One run per instance, seed 0, one after another; {(time.perf_counter() - began) / 60:.1f} min in all. "
                   "Timings on 2 cores shared with other jobs: noisy.", note="shared with other jobs")
    lines += ["", "Rectangles drawn again while they would cover a start cell (the module docstring says why). "
              "`old rectangles refused` = scen files whose bench/mapf.py rectangles park more than p = 2 robots in danger "
              "(infeasible by the parked-robot rule). makespan / bound: the plan's own lower bound.", ""]
    lines += table(["map", "K", "limit s", "old rectangles refused", "solved", "s (median, max)", "makespan / bound (median, max)"],
                   summary, align="lrrrrrr")
    lines += ["", "## Every run", ""]
    lines += table(["map", "K", "scen", "danger (free cells)", "robots crossing", "travel bound", "s", "makespan", "bound",
                    "routes / error"], details, align="lrrrrrrrrl")
    write("mapf_danger_scale", lines)


if __name__ == "__main__":
    sys.exit(main())
