"""Soak test of plan execution: many randomised fault runs in process, a few missions over TCP.

Writes bench/results/soak.md. In process: RUNS runs (default 10,000) on a mix of plans (the
Figure 4 example, an 8-robot 40x40 workspace mission, 20 small random missions), each with
random speed noise, message loss, stalls and failures. Over TCP: a few missions of the
Figure 4 plan with one controller process and one process per robot on 127.0.0.1, one of
them with a robot killed (SIGKILL) and restarted mid-mission.

    python bench/soak.py [RUNS] [TCP_MISSIONS]
"""

from __future__ import annotations

import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from attnplan.cli import main as attnplan
from attnplan.execution.controller import ControllerOptions
from attnplan.execution.robot import FaultModel
from attnplan.execution.simulate import run_plan
from attnplan.instances import random_problem
from attnplan.io import load_plan, load_problem, write_plan
from attnplan.planning.planner import solve

RESULTS = Path(__file__).parent / "results" / "soak.md"
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def plans(folder: Path) -> list[tuple[str, object]]:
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


def in_process(runs: int, missions) -> dict:
    started = time.monotonic()
    stats = {"runs": 0, "violations": 0, "over_capacity": 0, "completed": 0, "failed": 0, "blocked": 0, "watchdog": 0,
             "unreported": 0, "replans": 0, "ratios": [], "messages": 0, "lost": 0}
    for k in range(runs):
        rng = np.random.default_rng([2027, k])
        name, plan = missions[k % len(missions)]
        faults = FaultModel(
            speed_noise=float(rng.uniform(0, 0.4)), message_loss=float(rng.uniform(0, 0.3)),
            stall_prob=float(rng.uniform(0, 0.05)), failure_prob=float(rng.choice([0.0, 0.0, 0.005])),
        )
        options = ControllerOptions(replan_threshold=float(rng.choice([3.0, 5.0, 10.0])), seed=k)
        run = run_plan(plan, faults, rng=rng, options=options)
        stats["runs"] += 1
        stats["violations"] += len(run.violations)
        stats["over_capacity"] += run.max_supervised > plan.operators
        stats["replans"] += run.execution.replans
        stats["messages"] += run.messages
        stats["lost"] += run.lost
        if run.completed:
            stats["completed"] += 1
            stats["ratios"].append(run.makespan / plan.makespan if plan.makespan > 0 else 1.0)
        else:
            stats["failed"] += bool(run.failures)
            stats["blocked"] += bool(run.execution.blocked)
            stats["watchdog"] += run.execution.aborted is not None
            reported = {f.robot for f in run.failures} | {line.split()[1] for line in run.execution.blocked} | set(run.execution.finished)
            stats["unreported"] += reported != {r.name for r in plan.robots}
    stats["seconds"] = time.monotonic() - started
    return stats


def tcp_missions(count: int, folder: Path) -> list[dict]:
    plan = solve(load_problem(EXAMPLES / "figure4.yaml"), "auto", time_limit=5)
    write_plan(plan, folder / "f4.plan.json")
    env = {**os.environ, "ATTNPLAN_SECRET": "soak-secret"}
    out = []
    for k in range(count):
        kill = k == count - 1
        procs = []
        try:
            ctl = subprocess.Popen([sys.executable, "-m", "attnplan", "controller", str(folder / "f4.plan.json"), "--listen", "127.0.0.1:0",
                                    "--time-scale", "0.03", "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
            procs.append(ctl)
            port = int(ctl.stdout.readline().split()[2].rstrip(";").rsplit(":", 1)[1])
            started = time.monotonic()
            robots = {}
            for j, name in enumerate(("r1", "r2", "r3")):
                state = folder / f"{k}-{name}.json"
                robots[name] = subprocess.Popen([sys.executable, "-m", "attnplan", "robot", name, "--connect", f"127.0.0.1:{port}", "-q",
                                                 "--speed-noise", "0.2", "--stall-prob", "0.02", "--seed", str(10 * k + j), "--state-file", str(state)],
                                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
                procs.append(robots[name])
            if kill:
                state = folder / f"{k}-r2.json"
                while time.monotonic() - started < 60:
                    try:
                        if json.loads(state.read_text())["waypoint"] >= 15:
                            break
                    except (OSError, ValueError, KeyError):
                        pass
                    time.sleep(0.05)
                robots["r2"].send_signal(signal.SIGKILL)
                robots["r2"].wait(timeout=10)
                robots["r2"] = subprocess.Popen([sys.executable, "-m", "attnplan", "robot", "r2", "--connect", f"127.0.0.1:{port}", "-q",
                                                 "--state-file", str(state)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
                procs.append(robots["r2"])
            text, _ = ctl.communicate(timeout=120)
            wall = time.monotonic() - started
            summary = next(line for line in text.splitlines() if line.startswith("mission over"))
            realised = float(summary.split("t=")[1].split()[0])
            out.append({"mission": k + 1, "killed": kill, "code": ctl.returncode, "realised": realised, "planned": plan.makespan,
                        "wall": wall, "summary": summary})
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                p.wait(timeout=10)
    return out


def report(stats: dict, tcp: list[dict], missions, total: float) -> str:
    runs = stats["runs"]
    ratios = stats["ratios"]
    lines = [
        "# Execution soak",
        "",
        f"Written by `bench/soak.py` on {time.strftime('%Y-%m-%d')}: {os.cpu_count()} cores ({platform.processor() or platform.machine()}, shared), "
        f"Python {platform.python_version()}. Total {total / 60:.1f} min.",
        "",
        f"## In process: {runs:,} randomised fault runs (discrete-event clock)",
        "",
        f"Plans: {len(missions)} ({', '.join(n for n, _ in missions[:2])} and {len(missions) - 2} small random missions), in turn. "
        "Per run, uniformly at random: speed noise sigma in [0, 0.4] (log speed factor per step), message loss in [0, 0.3], "
        "stall probability per step in [0, 0.05] (stalls of 1..10 plan s), failure probability per step 0.005 in a third of the runs "
        "(else 0), re-plan threshold 3, 5 or 10 plan s. Messages take 0.01 plan s.",
        "",
        "| measure | value |",
        "|---|---:|",
        f"| runs | {runs:,} |",
        f"| runs over capacity (more robots supervised than operators) | {stats['over_capacity']} |",
        f"| violations (independent checker on the realised runs: capacity, unsupervised stays, operator overlaps) | {stats['violations']} |",
        f"| completed (every robot at its goal) | {stats['completed']:,} ({100 * stats['completed'] / runs:.1f}%) |",
        f"| not completed, with a robot failure reported | {stats['failed']:,} |",
        f"| of those, others blocked behind a failed robot's operator (reported) | {stats['blocked']:,} |",
        f"| stopped by the watchdog | {stats['watchdog']} |",
        f"| runs where some robot was neither at its goal nor reported | {stats['unreported']} |",
        f"| median makespan ratio realised / planned (completed runs) | {statistics.median(ratios):.3f} |" if ratios else "| median ratio | - |",
        f"| p95 makespan ratio | {float(np.percentile(ratios, 95)):.3f} |" if ratios else "| p95 ratio | - |",
        f"| re-plans per run (mean) | {stats['replans'] / runs:.2f} |",
        f"| messages, lost | {stats['messages']:,}, {stats['lost']:,} |",
        f"| runs per second | {runs / stats['seconds']:.1f} ({stats['seconds']:.0f} s) |",
        "",
        f"## Over TCP: {len(tcp)} missions of the Figure 4 plan on 127.0.0.1",
        "",
        "One controller process and three robot processes per mission, 0.03 wall s per plan s, speed noise 0.2, stall probability 0.02; "
        "in the last mission robot r2 is killed with SIGKILL at waypoint 15 and restarted from its state file.",
        "",
        "| mission | robot killed | exit code | planned makespan | realised | ratio | wall s |",
        "|---:|---|---:|---:|---:|---:|---:|",
    ]
    for m in tcp:
        lines.append(f"| {m['mission']} | {'r2' if m['killed'] else '-'} | {m['code']} | {m['planned']:.3f} | {m['realised']:.3f} | "
                     f"{m['realised'] / m['planned']:.3f} | {m['wall']:.1f} |")
    lines += ["", "Controller summaries:", ""] + [f"- {m['summary']}" for m in tcp] + [""]
    return "\n".join(lines)


def run(argv: list[str]) -> int:
    runs = int(argv[0]) if argv else 10_000
    tcp_count = int(argv[1]) if len(argv) > 1 else 3
    started = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        missions = plans(folder)
        stats = in_process(runs, missions)
        print(f"in process: {runs} runs in {stats['seconds']:.0f} s, violations {stats['violations']}", flush=True)
        tcp = tcp_missions(tcp_count, folder)
    text = report(stats, tcp, missions, time.monotonic() - started)
    RESULTS.write_text(text)
    print(text)
    return 0 if stats["violations"] == 0 and stats["over_capacity"] == 0 and stats["unreported"] == 0 else 1


if __name__ == "__main__":
    sys.exit(run(sys.argv[1:]))
