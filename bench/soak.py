"""Execution at fleet scale: speed against the code before issue 16, long soaks, TCP missions.

Writes bench/results/soak.md. Four parts, in one run:

1. Speed. Noisy runs (speed noise 0.2, message loss 0.1, stall probability 0.02) of a
   16-robot 3-operator plan (examples/random16.yaml), a 50-robot and a 200-robot plan
   (random missions, 3 operators per 16 robots, greedy plans), in one process each, by this
   code and by the code before issue 16 (commit BASELINE, taken with ``git archive``), in
   turns, REPEATS times: the medians of runs/s and their ratio.
2. The 10,000-run soak: randomised faults on a mix of plans (Figure 4, an 8-robot workspace
   mission, 20 small random missions), in one process.
3. The 1,000-run soak of the 200-robot plan, randomised faults as in 2, on two processes.
4. Over TCP on 127.0.0.1: missions of the Figure 4 plan (one controller process and one per
   robot, one robot killed with SIGKILL and restarted), and one mission of the 50-robot plan
   with 50 robot processes.

    python bench/soak.py [--runs 10000] [--big-runs 1000] [--repeats 3] [--tcp 3]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from attnplan.cli import main as attnplan
from attnplan.execution.controller import ControllerOptions
from attnplan.execution.robot import FaultModel
from attnplan.execution.simulate import run_plan
from attnplan.instances import random_problem
from attnplan.io import load_plan, load_problem, write_plan
from attnplan.planning.planner import solve

from results_file import ROOT, header, number, percent, ratio, table, write

EXAMPLES = ROOT / "examples"
BASELINE = "8f2cb38"  # main before issue 16: the code whose 1.8 runs/s the issue measured
NOISE = FaultModel(speed_noise=0.2, message_loss=0.1, stall_prob=0.02)
# Runs per measurement (new code, old code, new code on two processes): about ten seconds each.
SPEED_RUNS = {16: (60, 12, 120), 50: (20, 3, 40), 200: (5, 1, 10)}
TARGETS = {16: 20.0, 50: 5.0, 200: 1.0}

# One measurement in a fresh interpreter, of whichever code PYTHONPATH names.
_RATE = r"""
import json, sys, time
from attnplan.execution.robot import FaultModel
from attnplan.execution.simulate import simulate
from attnplan.io import load_plan
plan = load_plan(sys.argv[1])
started = time.perf_counter()
options = {"workers": int(sys.argv[3])} if len(sys.argv) > 3 else {}  # the old code has no workers
report = simulate(plan, int(sys.argv[2]), FaultModel(speed_noise=0.2, message_loss=0.1, stall_prob=0.02), seed=1, **options)
seconds = time.perf_counter() - started
s = report.summary()
print(json.dumps({"rate": len(report.runs) / seconds, "completed": s["completed"], "violations": s["violations"],
                  "mean": s["mean_makespan"], "replans": s["replans"], "messages": s["messages"],
                  "makespans": [r.makespan for r in report.runs]}))
"""


def fleet_problem(robots: int):
    if robots == 16:
        return load_problem(EXAMPLES / "random16.yaml")
    return random_problem(robots, round(3 * robots / 16), rng=np.random.default_rng(robots))


def fleet_plans(folder: Path) -> dict[int, Path]:
    out = {}
    for robots in SPEED_RUNS:
        plan = solve(fleet_problem(robots), "greedy", time_limit=5)
        out[robots] = folder / f"fleet{robots}.plan.json"
        write_plan(plan, out[robots])
    return out


def speed(folder: Path, plans: dict[int, Path], repeats: int) -> list[dict]:
    """Runs/s of this code and of BASELINE's, in turns, in fresh processes."""
    old = folder / "baseline"
    old.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", BASELINE, "src"], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(old)], input=archive, check=True)
    codes = {"new": str(ROOT / "src"), "old": str(old / "src")}
    rows = []
    for robots, path in plans.items():
        rates: dict[str, list[float]] = {"new": [], "old": [], "new2": []}
        last: dict[str, dict] = {}
        for _ in range(repeats):
            for code, runs in zip(("new", "old", "new2"), SPEED_RUNS[robots]):
                env = {**os.environ, "PYTHONPATH": codes[code.rstrip("2")]}
                workers = ["2"] if code == "new2" else []
                out = subprocess.run([sys.executable, "-c", _RATE, str(path), str(runs), *workers], env=env, check=True, capture_output=True, text=True)
                last[code] = json.loads(out.stdout)
                rates[code].append(last[code]["rate"])
                print(f"speed: {robots} robots, {code} code: {last[code]['rate']:.2f} runs/s", flush=True)
        plan = load_plan(path)
        rows.append({
            "robots": robots, "operators": plan.operators, "planned": plan.makespan, "rates": rates,
            "new": statistics.median(rates["new"]), "old": statistics.median(rates["old"]), "new2": statistics.median(rates["new2"]),
            "runs": SPEED_RUNS[robots], "last": last,
        })
    return rows


def soak_missions(folder: Path) -> list[tuple[str, object]]:
    figure4 = solve(load_problem(EXAMPLES / "figure4.yaml"), "auto", time_limit=5)
    attnplan(["generate", "--robots", "8", "--operators", "2", "--size", "40x40", "--seed", "4", "--no-collisions", "-o", str(folder / "x.yaml"), "-q"])
    attnplan(["solve", str(folder / "x.yaml"), "-o", str(folder / "x.plan.json"), "-q", "--time-limit", "5"])
    out = [("figure4", figure4), ("workspace 8 robots", load_plan(folder / "x.plan.json"))]
    rng = np.random.default_rng(11)
    for k in range(20):
        problem = random_problem(int(rng.integers(2, 7)), int(rng.integers(1, 3)), rng=rng, length=(8.0, 30.0),
                                 segment_length=(1.0, 6.0), switch_time=float(rng.choice([0.0, 0.5])))
        out.append((f"random {k + 1}", solve(problem, "greedy", time_limit=0.2)))
    return out


def _new_stats() -> dict:
    return {"runs": 0, "violations": 0, "over_capacity": 0, "completed": 0, "failed": 0, "blocked": 0, "watchdog": 0,
            "timed_out": 0, "unreported": 0, "replans": 0, "ratios": [], "messages": 0, "lost": 0}


def soak_chunk(missions, ks) -> dict:
    """Randomised fault runs number ``ks`` (each seeded by its number) of ``missions`` in turn."""
    stats = _new_stats()
    for k in ks:
        rng = np.random.default_rng([2027, k])
        name, plan = missions[k % len(missions)]
        faults = FaultModel(
            speed_noise=float(rng.uniform(0, 0.4)), message_loss=float(rng.uniform(0, 0.3)),
            stall_prob=float(rng.uniform(0, 0.05)), failure_prob=float(rng.choice([0.0, 0.0, 0.005])),
        )
        options = ControllerOptions(replan_threshold=float(rng.choice([3.0, 5.0, 10.0])), seed=k)
        run = run_plan(plan, faults, rng=rng, options=options, time_limit=300.0)
        stats["runs"] += 1
        stats["violations"] += len(run.violations)
        stats["over_capacity"] += run.max_supervised > plan.operators
        stats["replans"] += run.execution.replans
        stats["messages"] += run.messages
        stats["lost"] += run.lost
        stats["timed_out"] += run.timed_out
        if run.completed:
            stats["completed"] += 1
            stats["ratios"].append(run.makespan / plan.makespan if plan.makespan > 0 else 1.0)
        else:
            stats["failed"] += bool(run.failures)
            stats["blocked"] += bool(run.execution.blocked)
            stats["watchdog"] += run.execution.aborted is not None and not run.timed_out
            reported = {f.robot for f in run.failures} | {line.split()[1] for line in run.execution.blocked} | set(run.execution.finished)
            stats["unreported"] += reported != {r.name for r in plan.robots}
    return stats


def soak(runs: int, missions, workers: int = 1, progress_every: int = 1000) -> dict:
    started = time.monotonic()
    if workers <= 1:
        stats = _new_stats()
        for first in range(0, runs, progress_every):
            _merge(stats, soak_chunk(missions, range(first, min(runs, first + progress_every))))
            print(f"soak: {stats['runs']}/{runs} runs, {stats['runs'] / (time.monotonic() - started):.1f} runs/s", flush=True)
    else:
        stats = _new_stats()
        size = max(1, min(25, runs // (8 * workers)))
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(soak_chunk, missions, range(first, min(runs, first + size))) for first in range(0, runs, size)]
            for future in as_completed(futures):
                _merge(stats, future.result())
                if stats["runs"] % progress_every < size:
                    print(f"soak: {stats['runs']}/{runs} runs, {stats['runs'] / (time.monotonic() - started):.2f} runs/s", flush=True)
    stats["seconds"] = time.monotonic() - started
    stats["workers"] = workers
    return stats


def _merge(into: dict, part: dict) -> None:
    for key, value in part.items():
        into[key] += value


def tcp_mission(plan_path: Path, folder: Path, tag: str, *, time_scale: float, kill: str | None = None, kill_at: int = 15,
                timeout: float = 600.0) -> dict:
    """One mission over TCP on 127.0.0.1: a controller process and one process per robot."""
    plan = load_plan(plan_path)
    env = {**os.environ, "ATTNPLAN_SECRET": "soak-secret"}
    procs = []
    try:
        ctl = subprocess.Popen([sys.executable, "-m", "attnplan", "controller", str(plan_path), "--listen", "127.0.0.1:0",
                                "--time-scale", str(time_scale), "-q", "--connect-timeout", "300"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        procs.append(ctl)
        port = int(ctl.stdout.readline().split()[2].rstrip(";").rsplit(":", 1)[1])
        started = time.monotonic()
        robots = {}

        def robot(name: str, seed: int | None) -> subprocess.Popen:
            faults = ["--speed-noise", "0.2", "--stall-prob", "0.02", "--seed", str(seed)] if seed is not None else []
            return subprocess.Popen([sys.executable, "-m", "attnplan", "robot", name, "--connect", f"127.0.0.1:{port}", "-q",
                                     "--retry-for", "300", "--state-file", str(folder / f"{tag}-{name}.json"), *faults],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)

        for j, r in enumerate(plan.robots):
            robots[r.name] = robot(r.name, 10 * j + len(tag))
            procs.append(robots[r.name])
        if kill is not None:
            state = folder / f"{tag}-{kill}.json"
            while time.monotonic() - started < timeout:
                try:
                    if json.loads(state.read_text())["waypoint"] >= kill_at:
                        break
                except (OSError, ValueError, KeyError):
                    pass
                time.sleep(0.05)
            robots[kill].send_signal(signal.SIGKILL)
            robots[kill].wait(timeout=10)
            robots[kill] = robot(kill, None)  # restarted from its state file
            procs.append(robots[kill])
        text, _ = ctl.communicate(timeout=timeout)
        wall = time.monotonic() - started
        summary = next(line for line in text.splitlines() if line.startswith("mission over"))
        realised = float(summary.split("t=")[1].split()[0])
        return {"robots": len(plan.robots), "killed": kill, "code": ctl.returncode, "realised": realised, "planned": plan.makespan,
                "wall": wall, "summary": summary, "time_scale": time_scale}
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)


def soak_rows(stats: dict) -> list[str]:
    runs, ratios = stats["runs"], stats["ratios"]
    return table(["measure", "value"], [
        ("runs", f"{runs:,}"),
        ("runs over capacity (more robots supervised than operators)", stats["over_capacity"]),
        ("violations (independent checker on the realised runs: capacity, unsupervised stays, operator overlaps)", stats["violations"]),
        ("completed (every robot at its goal)", f"{stats['completed']:,} ({percent(stats['completed'] / runs)})"),
        ("not completed, with a robot failure reported", f"{stats['failed']:,}"),
        ("of those, others blocked behind a failed robot's operator (reported)", f"{stats['blocked']:,}"),
        ("stopped by the watchdog", stats["watchdog"]),
        ("stopped at the run time limit (300 wall s)", stats["timed_out"]),
        ("runs where some robot was neither at its goal nor reported", stats["unreported"]),
        ("median makespan ratio realised / planned (completed runs)", statistics.median(ratios)) if ratios else ("median ratio", "-"),
        ("p95 makespan ratio", float(np.percentile(ratios, 95))) if ratios else ("p95 ratio", "-"),
        ("re-plans per run (mean)", number(stats["replans"] / runs, 2)),
        ("messages, lost", f"{stats['messages']:,}, {stats['lost']:,}"),
        (f"runs per second ({stats['workers']} process{'es' if stats['workers'] > 1 else ''})", f"{runs / stats['seconds']:.2f} ({stats['seconds']:.0f} s)"),
    ], align="lr")


def report(rows, small: dict, big: dict, tcp: list[dict], missions, repeats: int, total: float) -> list[str]:
    lines = header("Execution at fleet scale: speed, soaks, TCP", f"Total {total / 60:.1f} min.", note="shared and noisy: compare the ratios")
    lines += [
        "",
        f"## Speed: this code against the code before issue 16 ({BASELINE}), same run",
        "",
        "Noisy runs: speed noise 0.2 (log speed factor per step), message loss 0.1, stall probability 0.02 per step "
        "(stalls of 1..10 plan s), re-plan threshold 5 s; greedy plans; seed 1. Each measurement is a fresh process "
        f"running the same plan file with one code or the other, in turns, {repeats} times; medians of runs/s. The targets "
        "are for one process; the last column is this code on two processes (`simulate --workers 2`, spawn included).",
        "",
    ]
    lines += table(
        ["robots", "operators", "planned makespan", "runs per measurement (new, old, new x2)", "old runs/s", "new runs/s", "ratio", "target",
         "met", "new, 2 processes"],
        [(r["robots"], r["operators"], number(r["planned"], 1), ", ".join(map(str, r["runs"])), number(r["old"], 2), number(r["new"], 2),
          number(ratio(r["new"], r["old"]), 1), f"{TARGETS[r['robots']]:g}", "yes" if r["new"] >= TARGETS[r["robots"]] else "no",
          number(r["new2"], 2)) for r in rows],
        align="rrrrrrrrlr",
    )
    lines += ["", "Every measurement (runs/s, in the order run):", ""]
    for r in rows:
        shown = "; ".join(f"{code} {', '.join(f'{x:.2f}' for x in r['rates'][code])}" for code in ("new", "old", "new2"))
        lines.append(f"- {r['robots']} robots: {shown}")
    lines += ["", "Last measurement of each: both codes must give valid runs. Their runs are not the same runs: the new code polls "
              "a robot busy past its expected end less and less often, and its simulator orders events at the same instant "
              "differently, and a run diverges from the first such difference on. The mean makespans are over the runs both codes "
              "made (the same seeds); a single run says nothing about bias (docs/executing.md compares 100, 20 and 6 runs):", ""]
    for r in rows:
        common = min(len(r["last"]["new"]["makespans"]), len(r["last"]["old"]["makespans"]))
        for code in ("new", "old", "new2"):
            m = r["last"][code]
            spans = [x for x in m["makespans"][:common] if x is not None]
            mean = f"{statistics.mean(spans):.2f}" if spans else "-"
            lines.append(f"- {r['robots']} robots, {code}: {m['completed']} of {len(m['makespans'])} completed, {m['violations']} violations, "
                         f"mean makespan of the first {common} run(s) {mean}, {m['replans']} re-plans, {m['messages']:,} messages")
    lines += [
        "",
        f"## Soak: {small['runs']:,} randomised fault runs (discrete-event clock, this code)",
        "",
        f"Plans: {len(missions)} ({', '.join(n for n, _ in missions[:2])} and {len(missions) - 2} small random missions), in turn. "
        "Per run, uniformly at random: speed noise sigma in [0, 0.4], message loss in [0, 0.3], "
        "stall probability per step in [0, 0.05] (stalls of 1..10 plan s), failure probability per step 0.005 in a third of the runs "
        "(else 0), re-plan threshold 3, 5 or 10 plan s. Messages take 0.01 plan s.",
        "",
        *soak_rows(small),
        "",
        f"## Soak: {big['runs']:,} randomised fault runs of the 200-robot plan",
        "",
        "The plan of the speed table's 200-robot row, faults drawn per run as above.",
        "",
        *soak_rows(big),
        "",
        "## Over TCP on 127.0.0.1",
        "",
        "One controller process and one process per robot (speed noise 0.2, stall probability 0.02); in the Figure 4 mission "
        "marked so, robot r2 is killed with SIGKILL at waypoint 15 and restarted from its state file.",
        "",
    ]
    lines += table(
        ["mission", "robots (processes)", "robot killed", "exit code", "wall s per plan s", "planned makespan", "realised", "ratio", "wall s"],
        [(k + 1, m["robots"], m["killed"] or "-", m["code"], f"{m['time_scale']:g}", m["planned"], m["realised"],
          ratio(m["realised"], m["planned"]), number(m["wall"], 1)) for k, m in enumerate(tcp)],
        align="rrlrrrrrr",
    )
    lines += ["", "Controller summaries:", ""] + [f"- {m['summary']}" for m in tcp]
    return lines


def run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10_000)
    parser.add_argument("--big-runs", type=int, default=1_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tcp", type=int, default=3, help="Figure 4 missions over TCP (the last with a robot killed)")
    args = parser.parse_args(argv)
    started = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        plans = fleet_plans(folder)
        rows = speed(folder, plans, args.repeats)
        missions = soak_missions(folder)
        small = soak(args.runs, missions)
        big = soak(args.big_runs, [("200 robots", load_plan(plans[200]))], workers=2, progress_every=100)
        write_plan(missions[0][1], folder / "f4.plan.json")
        tcp = [tcp_mission(folder / "f4.plan.json", folder, f"f4-{k}", time_scale=0.03, kill="r2" if k == args.tcp - 1 else None)
               for k in range(args.tcp)]
        tcp.append(tcp_mission(plans[50], folder, "fleet50", time_scale=0.2))
    lines = report(rows, small, big, tcp, missions, args.repeats, time.monotonic() - started)
    raw = {"speed": rows, "soak": {k: v for k, v in small.items() if k != "ratios"}, "soak_200": {k: v for k, v in big.items() if k != "ratios"}, "tcp": tcp}
    write("soak", lines, data=raw)
    print("\n".join(lines))
    clean = all(s["violations"] == 0 and s["over_capacity"] == 0 and s["unreported"] == 0 for s in (small, big))
    return 0 if clean and all(m["code"] == 0 for m in tcp) else 1


if __name__ == "__main__":
    sys.exit(run(sys.argv[1:]))
