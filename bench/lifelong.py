"""A fleet that never stops: LoRR 2026 example problems, with and without danger, and the baselines.

On the League of Robot Runners' example problems (maze-example_40, random-example_400,
room-example_150, fulfill-example_2500 on warehouse_long_corridor_large; from the Start-Kit,
MAPF-Competition/Start-Kit, not copied into this repository), runs `attnplan lifelong` for
--ticks ticks of 1 s (default 5,000), as they are and with danger: random rectangles of
dangerous cells covering about 10% of the free cells (none on a start cell) and operators
2% of the robots (at least 1), seeded. Beside attnplan (planning with the operators), in the
same run and on the same seeds: (a) operators unlimited, (b) operator-unaware planning with
the runtime arbiter only, (c) plain PIBT with first-come tasks (without danger, attnplan,
(a) and (b) are one planner, so only attnplan and (c) run). Every run's record is checked by
`check_lifelong` (collisions, supervision, skills, shifts, tasks) as it finishes. Reports
throughput, latency, operator utilisation, waiting, planning time per call, the simulation's
wall time and the checker's. Runs go two at a time on the two cores (--workers).
Writes bench/results/lifelong.md (and lifelong.json).

    python bench/lifelong.py [--start-kit DIR] [--ticks N] [--only NAME ...] [--workers N]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from results_file import header, number, percent, ratio, table, write

ROOT = Path(__file__).resolve().parent.parent
MIRROR = Path("/work/.mirror/MAPF-Competition+Start-Kit/repo")  # where `fetch` put the Start-Kit here
PROBLEMS = {
    "maze-example_40": "maze.domain/maze-example_40.json",
    "random-example_400": "random.domain/random-example_400.json",
    "room-example_150": "room.domain/room-example_150.json",
    "fulfill-example_2500": "warehouse.domain/fulfill-example_2500.json",
}
DANGER_SHARE = 0.10
OPERATOR_SHARE = 0.02
MODES_DANGER = ("attention", "unlimited", "unaware", "pibt")
MODES_PLAIN = ("attention", "pibt")


def start_kit(path: Path | None) -> Path:
    """A folder holding example_problems/: the one given, or the fetched mirror exported."""
    if path is not None:
        if not (path / "example_problems").is_dir():
            sys.exit(f"bench/lifelong.py: {path} has no example_problems/ (give a Start-Kit checkout)")
        return path
    if not MIRROR.exists():
        sys.exit("bench/lifelong.py: no Start-Kit: fetch MAPF-Competition/Start-Kit, or give --start-kit DIR")
    folder = Path(tempfile.mkdtemp(prefix="startkit-"))
    archive = subprocess.run(["git", "--git-dir", str(MIRROR), "archive", "HEAD", "example_problems"], capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive.stdout, check=True)
    return folder


def danger_file(lorr: Path, seed: int) -> tuple[Path, int, float]:
    """A lifelong YAML beside ``lorr``: its map with dangerous rectangles over about 10% of
    the free cells (3 to 8 cells a side, none on a start cell, plain zones), operators 2% of
    the robots; returns (path, operators, share of free cells made dangerous)."""
    from attnplan.lifelong.problem import load_lifelong

    problem = load_lifelong(lorr)
    grid = problem.grid
    rng = np.random.default_rng(seed)
    free = ~grid.blocked
    starts = np.zeros_like(free)
    for x, y in problem.starts:
        starts[y, x] = True
    covered = np.zeros_like(free)
    rects = []
    for _ in range(100_000):
        if covered[free].sum() >= DANGER_SHARE * free.sum():
            break
        w, h = (int(v) for v in rng.integers(3, 9, size=2))
        x0, y0 = int(rng.integers(0, grid.width - w + 1)), int(rng.integers(0, grid.height - h + 1))
        if starts[y0 : y0 + h, x0 : x0 + w].any() or not free[y0 : y0 + h, x0 : x0 + w].any():
            continue
        rects.append([x0, y0, x0 + w - 1, y0 + h - 1])
        covered[y0 : y0 + h, x0 : x0 + w] = True
    operators = max(1, round(OPERATOR_SHARE * problem.robots))
    path = lorr.with_name(lorr.stem + "-danger.yaml")
    path.write_text(json.dumps({"lorr": lorr.name, "operators": operators, "workspace": {"dangerous": rects}}))
    return path, operators, float((covered & free).sum() / free.sum())


def one_run(job: tuple[str, str, str, int, int, str]) -> dict:
    """One checked run (in a worker process): its metrics and the wall seconds it took."""
    name, variant, path, ticks, seed, mode = job
    from attnplan.check_lifelong import check_run
    from attnplan.lifelong.problem import load_lifelong
    from attnplan.lifelong.run import run_lifelong, unlimited

    problem = load_lifelong(path)
    started = time.perf_counter()
    result = run_lifelong(problem, ticks, seed=seed, mode=mode)
    simulated = time.perf_counter() - started
    started = time.perf_counter()
    findings = check_run(unlimited(problem) if mode == "unlimited" else problem, result.record)
    checked = time.perf_counter() - started
    collisions = sum(1 for f in findings if f.startswith(("collision:", "swap:")))
    return {
        "problem": name, "variant": variant, "mode": mode, "seed": seed, "robots": problem.robots, "operators": len(problem.crew),
        **result.metrics, "collisions": collisions, "violations": len(findings) - collisions, "findings": findings[:5],
        "simulate_s": simulated, "check_s": checked,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--start-kit", type=Path, help="a Start-Kit checkout (default: the fetched mirror, exported)")
    parser.add_argument("--ticks", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", nargs="+", choices=list(PROBLEMS), help="these problems only")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("-o", "--output", type=Path)
    args = parser.parse_args()
    kit = start_kit(args.start_kit) / "example_problems"
    jobs, zones = [], {}
    for name in args.only or PROBLEMS:
        lorr = kit / PROBLEMS[name]
        for mode in MODES_PLAIN:
            jobs.append((name, "as it is", str(lorr), args.ticks, args.seed, mode))
        path, operators, share = danger_file(lorr, args.seed)
        zones[name] = {"operators": operators, "dangerous_share": share}
        for mode in MODES_DANGER:
            jobs.append((name, "with danger", str(path), args.ticks, args.seed, mode))
    # The largest first, so that the two workers finish together.
    jobs.sort(key=lambda job: -int(job[0].rsplit("_", 1)[1]))
    started = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        runs = list(pool.map(one_run, jobs))
    total = time.perf_counter() - started
    lines = header(
        "A fleet that never stops: lifelong runs under the operators' attention",
        f"LoRR 2026 example problems from the Start-Kit, {args.ticks:,} ticks of 1 s, seed {args.seed}, one run per row, "
        f"{args.workers} runs at a time on the machine's cores (planning times are per call, measured inside the run). "
        "With danger: random rectangles over about 10% of the free cells (none on a start), operators 2% of the robots (at least 1). "
        "Every run's record was checked by `check_lifelong`.",
        libraries=("numpy", "numba", "scipy"),
    )
    lines += ["", "## Targets", ""]
    worst = max((r["plan_time_p99"] for r in runs if r["robots"] <= 400), default=None)
    worst_large = max((r["plan_time_p99"] for r in runs if r["robots"] > 400), default=None)
    sim400 = [r["simulate_s"] for r in runs if r["robots"] == 400]
    rows = [
        ("0 collisions, 0 attention violations, every record valid for `check`",
         f"{sum(r['collisions'] for r in runs)} collisions, {sum(r['violations'] for r in runs)} other findings in {len(runs)} runs"),
        ("planning time per call p99 <= 1 s at 400 robots", f"worst p99 {number(worst, 4)} s (at most 400 robots)"),
        ("planning time per call p99 <= 5 s at 2,500 robots", f"worst p99 {number(worst_large, 4)} s"),
        ("5,000 ticks of 400 robots simulated in <= 10 minutes on one core",
         f"{number(max(sim400, default=None), 1)} s for {args.ticks:,} ticks (slowest of the 400-robot runs)" if sim400 else "-"),
    ]
    beats, near = [], []
    for name in args.only or PROBLEMS:
        got = {r["mode"]: r for r in runs if r["problem"] == name and r["variant"] == "with danger"}
        if len(got) == len(MODES_DANGER):
            beats.append(got["attention"]["tasks_finished"] >= got["unaware"]["tasks_finished"])
            near.append(ratio(got["attention"]["tasks_finished"], got["unlimited"]["tasks_finished"]))
    rows.append(("throughput with attention >= baseline (b) on every instance", f"{sum(beats)} of {len(beats)} instances"))
    rows.append(("within 10% of (a) where the operators' load allows it",
                 ", ".join(f"{n}: {percent(x)} of (a)" for n, x in zip(args.only or PROBLEMS, near))))
    lines += table(["target", "measured"], rows)
    lines += ["", "## Runs", ""]
    text = {"attention": "attnplan", "unlimited": "(a) unlimited", "unaware": "(b) unaware", "pibt": "(c) plain PIBT"}
    lines += table(
        ["problem", "danger", "robots", "operators", "planner", "tasks", "tasks/h", "latency p50", "p95", "operators busy",
         "waiting (robot-s)", "plan p50 ms", "p99 ms", "max ms", "collisions", "violations", "simulated s", "check s"],
        [
            (r["problem"], r["variant"], r["robots"], r["operators"] if r["variant"] == "with danger" else "-", text[r["mode"]], r["tasks_finished"],
             number(r["throughput_per_hour"], 0), number(r["latency_p50"], 0), number(r["latency_p95"], 0),
             percent(r["operator_utilisation"]) if r["variant"] == "with danger" else "-", r["waiting_for_operator"],
             number(1000 * r["plan_time_p50"], 2), number(1000 * r["plan_time_p99"], 2), number(1000 * r["plan_time_max"], 1),
             r["collisions"], r["violations"], number(r["simulate_s"], 1), number(r["check_s"], 1))
            for r in sorted(runs, key=lambda r: (list(PROBLEMS).index(r["problem"]), r["variant"], list(text).index(r["mode"])))
        ],
    )
    lines += ["", "Zones: " + "; ".join(f"{n}: {z['operators']} operator(s), {percent(z['dangerous_share'])} of the free cells dangerous" for n, z in zones.items()) + ".",
              "", f"{total / 60:.1f} min in all."]
    write("lifelong", lines, data={"runs": runs, "zones": zones}, output=args.output)
    return 0


if __name__ == "__main__":
    sys.exit(main())
