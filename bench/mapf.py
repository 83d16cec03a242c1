"""Robots sharing a map with operator attention: attnplan's joint mode on the MAPF benchmark maps.

Writes bench/results/mapf.md. Instances: the first K rows of the shared generated scen files
(../shared/maps/scen/<map>-random-<n>.scen, n = 1..5), 8-connected, discs of radius sqrt(2)/4,
unit speeds; with no danger, and with 4 random dangerous rectangles (seeded by n) and p = 2.
attnplan is `replan_with_bodies(scenario, "joint")` (what `attnplan solve --replan joint` runs on
a scenario with collisions), whose plan has passed `check` with the exact collision test. Every
plan is checked again here by a second checker written apart from the solvers (sampled
positions every 0.01 s, a k-d tree for pairs closer than 2r minus what 0.01 s of driving can
hide, and the operators' capacity over the attention list). In the same run: pymapf's LaCAM on
the same start/goal pairs (4-connected, unit steps; its makespan in steps is its makespan in
seconds at unit speed), and attnplan on the 4-connected grid, like for like.

    PYTHONPATH=src python bench/mapf.py [--quick | --extra | --den520d]
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from attnplan.errors import AttnplanError
from attnplan.io import problem_from_data
from attnplan.model import Scenario
from attnplan.planning.shared_map import replan_with_bodies, shortest_robots
from attnplan.workspace.generate import scen_scenario_data

from results_file import header, table, write

MAPS = Path(__file__).resolve().parent.parent.parent / "shared" / "maps"
RADIUS = math.sqrt(2) / 4

# (map, robot counts, time limit s). The issue asks for K = 25..400 on every map; to keep each
# run under an hour on 2 cores, random-64-64-20's other counts and den520d run apart.
CASES = [
    ("random-32-32-20", (25, 50, 100, 200, 400), 30.0),
    ("random-64-64-20", (100, 400), 30.0),
]
# random-64-64-20's other counts of the issue's grid, run apart (--extra -> bench/results/mapf_extra.md).
EXTRA = [("random-64-64-20", (25, 50, 200), 30.0)]
# den520d at every count, run apart (--den520d -> bench/results/mapf_den520d.md).
DEN520D = [("den520d", (25, 50, 100, 200, 400), 60.0)]
SCENS = (1, 2, 3, 4, 5)


def scenario(name: str, scen: int, robots: int, danger: bool, connectivity: int = 8) -> Scenario:
    data = scen_scenario_data(MAPS / f"{name}.map", MAPS / "scen" / f"{name}-random-{scen}.scen", robots, 2,
                              rng=np.random.default_rng(scen), dangerous_regions=4 if danger else 0, relative_to="/")
    data["workspace"].update(map=str(MAPS / f"{name}.map"), collisions=True, connectivity=connectivity)
    return problem_from_data(data, "<bench>")


def second_opinion(plan, operators: int) -> str | None:
    """What is wrong with the plan, found without attnplan's checker, or None."""
    dt = 0.01
    times = np.arange(0.0, plan.makespan + dt, dt)
    xy = []
    for robot, policy in zip(plan.robots, plan.policies):
        points = np.array(policy.breakpoints)
        s = np.interp(times, points[:, 0], points[:, 1])  # arc length at each time
        cells = np.array(robot.path, float)
        arcs = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(cells, axis=0).T))]) if len(cells) > 1 else np.zeros(1)
        if arcs[-1] > 0:
            s = s * arcs[-1] / robot.length if robot.length > 0 else s
        xy.append(np.stack([np.interp(s, arcs, cells[:, 0]), np.interp(s, arcs, cells[:, 1])], axis=1))
        speeds = np.diff(points[:, 1]) / np.maximum(np.diff(points[:, 0]), 1e-12)
        if (speeds > robot.speed * (1 + 1e-6) + 1e-9).any():
            return f"{robot.name} drives faster than its speed"
    xy = np.stack(xy, axis=1)  # (times, robots, 2)
    hidden = 2 * dt * max(r.speed for r in plan.robots)  # two robots closing in for one sample
    for k in range(len(times)):
        pairs = cKDTree(xy[k]).query_pairs(2 * RADIUS - hidden - 1e-6)
        if pairs:
            a, b = next(iter(pairs))
            return f"{plan.robots[a].name} and {plan.robots[b].name} closer than 2r at t = {times[k]:.2f}"
    # A hand-over computed along two sums of the same durations may differ by rounding.
    events = sorted([(a.start + 1e-6, 1) for a in plan.attention] + [(a.end - 1e-6, -1) for a in plan.attention])
    active = 0
    for _, step in events:
        active += step
        if active > operators:
            return "more attention entries at once than operators"
    # Every robot strictly inside a critical segment at a sampled time is watched then.
    watched = {}
    for a in plan.attention:
        watched.setdefault(a.robot, []).append((a.start, a.end))
    for robot, policy in zip(plan.robots, plan.policies):
        points = np.array(policy.breakpoints)
        s = np.interp(times, points[:, 0], points[:, 1])
        for lo, hi in robot.critical:
            inside = times[(s > lo + 1e-6) & (s < hi - 1e-6)]
            for t in inside[:: max(1, len(inside) // 50)]:
                if not any(a - 1e-6 <= t <= b + 1e-6 for a, b in watched.get(robot.name, [])):
                    return f"{robot.name} unwatched in a critical segment at t = {t:.2f}"
    return None


def run_ours(problem: Scenario, limit: float) -> dict:
    started = time.perf_counter()
    try:
        plan = replan_with_bodies(problem, "joint", time_limit=limit)
    except AttnplanError as error:
        return {"ok": False, "seconds": time.perf_counter() - started, "error": type(error).__name__}
    seconds = time.perf_counter() - started
    verdict = second_opinion(plan, problem.operators)
    if verdict is not None:
        return {"ok": False, "seconds": seconds, "error": f"second checker: {verdict}"}
    soc = sum(p.finish_time for p in plan.policies)
    return {"ok": seconds <= limit * 1.05, "seconds": seconds, "makespan": plan.makespan, "soc": soc,
            "routes": plan.stats.get("routes", ""), "error": "" if seconds <= limit * 1.05 else "over the limit"}


def run_pymapf(problem: Scenario, limit: float) -> dict:
    import pymapf

    grid = problem.grid
    agents = [pymapf.Agent(f"r{k}", (r.start[1], r.start[0]), (r.goal[1], r.goal[0])) for k, r in enumerate(problem.robots)]
    instance = pymapf.MAPFProblem(pymapf.GridMap(grid.blocked.astype(int).tolist()), agents)
    started = time.perf_counter()
    solution = pymapf.LaCAM(time_limit=limit).solve(instance)
    seconds = time.perf_counter() - started
    if solution is None:
        return {"ok": False, "seconds": seconds, "error": "no solution"}
    paths = [[(c[1], c[0]) for c in solution.paths[f"r{k}"]] for k in range(len(agents))]
    steps = max(len(p) for p in paths) - 1
    soc = 0
    for p, r in zip(paths, problem.robots):
        soc += max((t + 1 for t in range(len(p)) if tuple(p[t]) != tuple(r.goal)), default=0)
    return {"ok": seconds <= limit * 1.05, "seconds": seconds, "makespan": float(steps), "soc": float(soc), "error": ""}


def cells(runs: list[dict], bounds: list[float], soc_bounds: list[float]) -> list[str]:
    done = [(r, b, sb) for r, b, sb in zip(runs, bounds, soc_bounds) if r["ok"]]
    errors = ", ".join(sorted({r["error"] for r in runs if not r["ok"] and r["error"]}))
    if not done:
        return [f"0/{len(runs)}", "-", "-", "-", "-", errors]
    ratios = [r["makespan"] / b for r, b, _ in done]
    return [f"{len(done)}/{len(runs)}",
            f"{statistics.median(r['seconds'] for r, _, _ in done):.1f} (max {max(r['seconds'] for r, _, _ in done):.1f})",
            f"{statistics.median(r['makespan'] for r, _, _ in done):.1f}",
            f"{statistics.median(ratios):.2f} (max {max(ratios):.2f})",
            f"{statistics.median(r['soc'] / sb for r, _, sb in done):.2f}", errors]


def write_results(rows: list[list[str]], details: list[str], began: float, done: bool, name: str = "mapf") -> None:
    lines = header(
        "Robots sharing a map: MAPF with operator attention",
        ("" if done else "(Partial: still running.) ") + f"One run per instance, seed 0, runs one after another; "
        f"{(time.perf_counter() - began) / 60:.1f} min in all.",
        libraries=("scipy", "pymapf"), note="shared with other jobs",
    )
    lines += [
        "",
        "attnplan = `replan_with_bodies(scenario, \"joint\")`: LaCAM + LNS (+ the operators' repair when there is danger) on "
        "the 8- and the 4-connected grid, timed in continuous time through each solution's temporal plan graph with tight "
        "lags, plus the shortest and the operator-only joint routes kept apart by waiting; the best checked plan wins. "
        "Makespan and sum of costs (SOC) in seconds at unit speed; bound = the longest shortest-route travel time "
        "(octile, route-independent), SOC bound = the sum of them; ratio per instance, median (max) over the scen files. "
        "Danger: 4 random dangerous rectangles (up to 30% of the sides, seeded by the scen number) and p = 2; no danger: "
        "p = 2 and no dangerous cell. pymapf = `pymapf.LaCAM(time_limit)` (0.9.0, pure Python, 4-connected) on the same "
        "pairs, no danger (it has no operators); 4-conn attnplan = attnplan on the 4-connected grid (bounds in 4-connected "
        "steps), like for like with pymapf. Success = a plan within 1.05x the limit that both checkers accept.",
        "",
    ]
    lines += table(["map", "K", "danger", "solver", "limit s", "bound (median)", "solved", "s (median, max)", "makespan (median)",
                    "makespan / bound", "SOC / bound", "failures"], rows, align="lrllrrrrrrrl")
    lines += [
        "",
        "Targets (issue 12, 2 cores): random-32-32-20 K = 200 with danger and p = 2 within 30 s in 5/5; K = 400 without "
        "danger within 30 s; makespan <= 1.5x the bound up to K = 200 and <= 2x at K = 400; den520d K = 400 without danger "
        "and K = 100 with danger within 60 s.",
        "",
        "## Every run",
        "",
    ]
    lines += table(["map", "K", "danger", "solver", "scen", "bound", "s", "makespan", "SOC", "routes / error"], details, align="lrllrrrrrl")
    write(name, lines)


def main() -> int:
    quick = "--quick" in sys.argv
    if not (MAPS / "scen").exists():
        print(f"no scen files under {MAPS}: nothing to measure")
        return 0
    began = time.perf_counter()
    extra, den = "--extra" in sys.argv, "--den520d" in sys.argv
    results = "mapf_extra" if extra else "mapf_den520d" if den else "mapf"
    cases = [("random-32-32-20", (25, 100), 30.0)] if quick else EXTRA if extra else DEN520D if den else CASES
    scens = SCENS[:2] if quick else SCENS
    summary, details = [], []
    for name, counts, limit in cases:
        for robots in counts:
            variants = [("none", 8, "attnplan"), ("none", 4, "pymapf"), ("none", 4, "attnplan 4-conn"), ("4 rects, p = 2", 8, "attnplan")]
            if name != "random-32-32-20":
                variants = [v for v in variants if v[2] != "attnplan 4-conn"]
            if name == "den520d" and robots > 100:  # danger on den520d: K <= 100 only (time)
                variants = [v for v in variants if v[0] == "none"]
            for danger, connectivity, solver in variants:
                runs, bounds, soc_bounds = [], [], []
                for scen in scens:
                    problem = scenario(name, scen, robots, danger != "none", connectivity)
                    shortest = shortest_robots(problem)
                    bounds.append(max(r.travel_time for r in shortest.values()))
                    soc_bounds.append(sum(r.travel_time for r in shortest.values()))
                    result = run_pymapf(problem, limit) if solver == "pymapf" else run_ours(problem, limit)
                    runs.append(result)
                    shown = [f"{result['seconds']:.1f}"] + ([f"{result['makespan']:.1f}", f"{result['soc']:.0f}"] if result["ok"] else ["", ""])
                    details.append([name, str(robots), danger, solver, str(scen), f"{bounds[-1]:.1f}"] + shown
                                   + [result.get("routes") or result.get("error", "")])
                    print(name, robots, danger, solver, scen, {k: v for k, v in result.items()}, flush=True)
                summary.append([name, str(robots), danger, solver, f"{limit:g}", f"{statistics.median(bounds):.1f}"]
                               + cells(runs, bounds, soc_bounds))
                write_results(summary, details, began, done=False, name=results)
    write_results(summary, details, began, done=True, name=results)
    print(f"wrote bench/results/{results}.md in {(time.perf_counter() - began) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
