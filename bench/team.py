"""Operators who are people: the 12-robot mission of examples/team12.yaml (3 named operators
with different skills, two of them with a break, one segment needing two arm operators),
and a larger random team mission, planned by every solver; the same missions with
identical operators beside them.

Solvers: exact (CP-SAT with an optional interval per compatible operator, warm start and
bounds), CP-SAT's plain model of the same (no hint, no bound: what a user would write),
greedy (serial schedules and local search), RRT* (Hall's matching test, 10 s; the 12-robot
mission only). Every plan is checked. Three repetitions (median seconds). Writes
bench/results/team.md.

    python bench/team.py [--repeats N] [--time-limit S]
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

from results_file import header, table, write

ROOT = Path(__file__).resolve().parent.parent


def team30():
    """30 robots, 5 operators (three skills, two breaks), segments needing two operators."""
    from attnplan.io import problem_from_data

    rng = random.Random(30)
    skills = ["drone", "arm", "rover"]
    operators = [
        {"name": "ana", "skills": ["drone", "rover"], "available": [[0, 60], [80, 10000]]},
        {"name": "ben", "skills": ["arm"]},
        {"name": "cleo", "skills": ["drone", "arm"], "available": [[0, 100], [120, 10000]]},
        {"name": "dev", "skills": ["rover"]},
        {"name": "eli", "skills": ["arm", "rover"]},
    ]
    robots = []
    for i in range(30):
        length, position, critical = rng.randint(50, 90), rng.randint(3, 10), []
        while len(critical) < 3 and position + 8 < length - 3:
            width = rng.randint(2, 7)
            entry = [position, position + width]
            if rng.random() < 0.1:
                entry = {"span": entry, "operators": 2}
            critical.append(entry)
            position += width + rng.randint(5, 18)
        robots.append({"name": f"r{i + 1}", "type": skills[i % 3], "length": length, "critical": critical})
    return problem_from_data({"operators": operators, "robots": robots})


def identical(problem):
    """The same mission with as many identical, always available operators (counts kept)."""
    return replace(problem, team=(), robots=tuple(replace(r, type=None, needs=tuple(replace(n, skill=None) for n in r.needs)) for r in problem.robots))


def main() -> int:
    import yaml

    from attnplan.check import check_plan
    from attnplan.io import problem_from_data
    from attnplan.planning.planner import require_valid, solve
    from attnplan.scheduling.lanes import solve_lanes_plain

    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--time-limit", type=float, default=30.0)
    args = parser.parse_args()
    began = time.perf_counter()
    missions = {
        "team12 (examples/team12.yaml)": problem_from_data(yaml.safe_load((ROOT / "examples" / "team12.yaml").read_text())),
        "team30 (random, seed 30)": team30(),
    }
    lines = header(
        "Operators who are people: skills, shifts, segments needing two",
        f"{args.repeats} repetitions (median makespan and seconds), time limit "
        f"{args.time_limit:g} s for CP-SAT, 10 s for RRT*. Every plan passes `check` (skills, counts, shifts, capacity).",
    )
    columns = ["mission", "operators", "solver", "makespan", "bound", "status", "seconds"]
    digits = {"makespan": 3, "bound": 3, "seconds": 2}
    rows = []
    for name, problem in missions.items():
        runs = {
            "exact": lambda p: solve(p, "exact", time_limit=args.time_limit, workers=2),
            "CP-SAT plain model": lambda p: require_valid(p, solve_lanes_plain(p, time_limit=args.time_limit, workers=2), "plain"),
            "greedy": lambda p: solve(p, "greedy", time_limit=1.0),
        }
        if len(problem.robots) <= 12:
            runs["rrt"] = lambda p: solve(p, "rrt", time_limit=10.0)
        for label, team in (("named (skills, shifts)", problem), (f"{problem.operators} identical", identical(problem))):
            for solver, run in runs.items():
                if solver == "rrt" and not team.team:
                    continue  # needs switch time 0 and count 1 without a team; the named case is the point
                results = []
                for _ in range(args.repeats):
                    started = time.perf_counter()
                    plan = run(team)
                    results.append((plan, time.perf_counter() - started))
                    assert check_plan(team, plan) == [], (name, solver)
                spans = statistics.median(p.makespan for p, _ in results)
                bound = max(p.lower_bound for p, _ in results)
                statuses = sorted({p.status for p, _ in results})
                seconds = statistics.median(s for _, s in results)
                rows.append((name, label, solver, spans, bound, "/".join(statuses), seconds))
                print(table(columns, rows[-1:], digits=digits)[-1], flush=True)
    lines += [""] + table(columns, rows, align="lllrrlr", digits=digits)
    lines += [
        "",
        "Named operators: a stay needs operators with the robot's type and the segment's skill, as many as the segment asks "
        "for, each on shift for all of it. Identical operators: the same robots, segments and counts, any operator for any "
        "segment, always on: the makespan the team would reach without skills and breaks. `optimal` is proven (CP-SAT on an "
        "exact clock, or a plan meeting the bound of docs/bounds.md's per-skill load and shift arguments); the plain model "
        "is CP-SAT on the same variables without the serial schedule's hint and without the bound as a constraint.",
        "",
        f"{time.perf_counter() - began:.0f} s in all.",
        "",
    ]
    write("team", lines)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
