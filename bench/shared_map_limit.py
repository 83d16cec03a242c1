"""Does `attnplan solve --time-limit T` on a shared map keep its limit, quiet and under load?

The cases: bench/compose.py's 200-robot shared map with every feature (`scale_missions`'s
scale-map: bodies, limits on half the robots, six named operators with skills, one on a
break, switch time 1) with `--solver greedy` and `--solver auto`, and examples/site.yaml
(auto), each with `--time-limit 10`. Each is solved `--repeats` times (medians) on a quiet
machine and with two busy-loop processes beside it (the load: `python -c 'while 1: pass'`,
one per core of the 2-core machine), by the old code (a clean export of `--old`, b0e217c,
before the deadline was a cap) and by the new (the working tree, or a clean export of
`--new`). Seconds are wall seconds of `attnplan solve` (starting Python and the final
independent check included); a solve still running after `--timeout` seconds is killed and
counted at that time. The last plan of each case is given to `attnplan check`. Writes
bench/results/shared_map_limit.md.

    python bench/shared_map_limit.py [--repeats N] [--old REV] [--new REV] [--timeout S] [-o PATH]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from results_file import RESULTS, ROOT, header, median, number, table, write

LIMIT = 10.0
OLD = "b0e217c"
BUSY = "while 1: pass"


def export(revision: str, folder: Path) -> Path:
    """``revision``'s src/ exported into ``folder`` (a clean copy: no half-made edits)."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", revision, "src"], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder / "src"


def solve(source: Path, problem: Path, solver: str, plan: Path, timeout: float) -> tuple[float, float | None, str, float | None]:
    """(wall seconds, makespan, message, the plan's own seconds) of one `attnplan solve` with
    ``source`` on the path; the plan's seconds run from the planner's start to the end of its
    final check (Python's start-up, reading the problem and writing the plan left out)."""
    env = {**os.environ, "PYTHONPATH": str(source)}
    command = [sys.executable, "-m", "attnplan", "solve", str(problem), "--solver", solver, "--time-limit", f"{LIMIT:g}", "-o", str(plan), "-q"]
    plan.unlink(missing_ok=True)
    started = time.perf_counter()
    try:
        done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=timeout)
    except subprocess.TimeoutExpired:
        return timeout, None, f"killed after {timeout:g} s", None
    seconds = time.perf_counter() - started
    if done.returncode != 0:
        lines = [line for line in done.stderr.splitlines() if line.strip()]
        return seconds, None, f"exit {done.returncode}: {lines[-1] if lines else ''}", None
    data = json.loads(plan.read_text())
    return seconds, data["makespan"], "", (data.get("stats") or {}).get("seconds")


def check(source: Path, problem: Path, plan: Path) -> str:
    if not plan.exists():
        return "-"
    env = {**os.environ, "PYTHONPATH": str(source)}
    done = subprocess.run([sys.executable, "-m", "attnplan", "check", str(problem), str(plan)], capture_output=True, text=True, env=env)
    return "valid" if done.returncode == 0 else f"exit {done.returncode}"


class Load:
    """Two busy loops beside the solves (one per core), stopped on exit."""

    def __enter__(self):
        self.processes = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(2)]
        return self

    def __exit__(self, *exc):
        for p in self.processes:
            p.kill()
            p.wait()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--old", default=OLD, help=f"the old code's commit (default {OLD})")
    parser.add_argument("--new", help="the new code's commit (default: the working tree's src/)")
    parser.add_argument("--timeout", type=float, default=45.0, help="kill a solve after this many seconds (default 45)")
    parser.add_argument("-o", "--output", type=Path, default=RESULTS / "shared_map_limit.md")
    args = parser.parse_args()
    began = time.perf_counter()
    sys.path.insert(0, str(ROOT / "bench"))
    from compose import scale_missions

    rows, raw = [], []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "old").mkdir()
        versions = {"old": export(args.old, folder / "old")}
        if args.new:
            (folder / "new").mkdir()
            versions["new"] = export(args.new, folder / "new")
        else:
            versions["new"] = ROOT / "src"
        scale = dict(scale_missions())["scale-map"]
        problem = folder / "scale-map.yaml"
        problem.write_text(yaml.safe_dump(scale, sort_keys=False, default_flow_style=None))
        cases = [("scale-map-greedy", problem, "greedy"), ("scale-map-auto", problem, "auto"), ("site", ROOT / "examples" / "site.yaml", "auto")]
        for version, source in versions.items():  # numba's cache for a fresh export, untimed
            solve(source, ROOT / "examples" / "site.yaml", "auto", folder / "warm-up.json", 120)
        for condition in ("quiet", "loaded"):
            for version, source in versions.items():
                for label, path, solver in cases:
                    plan = folder / f"{label}-{version}-{condition}.json"
                    runs = []
                    load = os.getloadavg()[0]  # what else ran on the machine (other work shares it)
                    with Load() if condition == "loaded" else contextlib.nullcontext():
                        for _ in range(args.repeats):
                            runs.append(solve(source, path, solver, plan, args.timeout))
                    valid = check(source, path, plan)
                    seconds = [r[0] for r in runs]
                    makespans = [r[1] for r in runs if r[1] is not None]
                    messages = sorted({r[2] for r in runs if r[2]})
                    own = [r[3] for r in runs if r[3] is not None]
                    rows.append((label, condition, version, median(seconds), max(seconds), max(own) if own else None,
                                 median(makespans) if makespans else None,
                                 " / ".join(number(m) for m in makespans) or "-", f"{len(makespans)} of {len(runs)}", valid,
                                 "; ".join(messages) or "", load))
                    raw.append({"case": label, "condition": condition, "version": version, "runs": runs, "check": valid})
                    print(f"{label} {condition} {version}: {rows[-1][3]:.2f} s (max {rows[-1][4]:.2f}, planner {rows[-1][5]}), makespans {rows[-1][7]} {rows[-1][10]}", flush=True)
    old_name = f"old = `{args.old}` (clean export)"
    new_name = f"new = `{args.new}` (clean export)" if args.new else "new = the working tree"
    lines = header(
        "Shared maps keep their time limit",
        f"`attnplan solve --time-limit {LIMIT:g}` on bench/compose.py's 200-robot shared map (`scale_missions`, greedy and auto) and "
        f"examples/site.yaml (auto), {args.repeats} solves per row; {old_name}, {new_name}. Loaded: two busy-loop processes "
        "(`python -c 'while 1: pass'`) beside the solves. Seconds are wall seconds of `attnplan solve`, starting Python (about 1 s) "
        f"and the final independent check included; a solve still running after {args.timeout:g} s is killed and counted at that time. "
        "`max planner s`: the plan's own `stats.seconds` (from the planner's start to the end of its final check; Python's start-up, "
        "reading the problem and writing the plan left out), the largest of the row. The last plan of each row is given to `attnplan check`. `load before`: the machine's 1-minute load average when the row "
        "began (other work shares the machine; above 0 the quiet rows were not quite quiet).",
        note="shared with other work",
    )
    lines += [""] + table(
        ["case", "machine", "code", "median s", "max s", "max planner s", "median makespan", "makespans", "planned", "check", "refusals", "load before"],
        rows, digits={"median s": 2, "max s": 2, "max planner s": 2, "median makespan": 3, "load before": 2},
    )
    lines += ["", f"{time.perf_counter() - began:.0f} s in all.", ""]
    write("shared_map_limit", lines, data=raw, output=args.output)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
