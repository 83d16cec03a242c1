"""One mission, every feature (issue 27): combinations planned, checked and run under faults.

Part 1, the small cases: the 10 missions of examples/compose/ (the corridor's 20x9 floor with
3 robots with bodies: plain, + acceleration 0.5, + switch time 1.5, + typed robots and skilled
operators, + a shift break, + a lane robot beside them; the Figure 4 lanes: + acceleration,
+ acceleration and switch time, + acceleration and a named operator, + two named operators
with shifts), each with no flag, `--margin 1` and `--robust --speed-noise 0.2`: 30 cases.
Part 2, the same 10 missions with `--solver exact --time-limit 10` (the target: proven
optimal within 10 s at up to 6 robots). Part 3, a 20-mission random mix of three to six
features on 8 to 50 robots (seeded; see `mix_mission`).

Every case is planned with `attnplan solve` (solver auto unless stated; 10 s, 30 s for the
mix's 50-robot missions), the plan given to `attnplan check`, and run `--runs` times by
`attnplan simulate` with the issue's faults (speed noise 0.2, message loss 0.1, stalls 0.02,
seed 0): violations, collisions, realised makespan mean and p95. The CLI is the interface
(it is stable while the planning layer is being unified); a refusal (any non-zero exit of
`solve`) is recorded with its one-line message. Cases run one after another (the two cores
are shared). Writes bench/results/compose.md.

    python bench/compose.py [--runs N] [--cases small|mix|all] [--quick] [-o PATH] [--keep DIR] [--at REV]
                            [--time-limit S] [--time-limit-large S] [--repeats N] [--workers N]

`--quick` (10 runs a case) keeps the time limits, so its refusals and plans are the real
run's; `--quick --cases small --time-limit 3` is a faster smoke test. `--at HEAD` measures
the last commit's src/ rather than a working tree other engineers are editing.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from results_file import RESULTS, ROOT, header, median, number, percent, table, write

EXAMPLES = ROOT / "examples" / "compose"
FLAGS = {
    "no flag": [],
    "--margin 1": ["--margin", "1"],
    "--robust --speed-noise 0.2": ["--robust", "--speed-noise", "0.2"],
}
FAULTS = ["--speed-noise", "0.2", "--message-loss", "0.1", "--stall-prob", "0.02"]
QUICK_RUNS = 10
SMALL_TIME_LIMIT = 10.0
EXACT_SECONDS = 10.0  # the target: proven optimal within 10 s
LARGE_TIME_LIMIT = 30.0  # the mix's 50-robot missions (the gap target: auto, 30 s)
EXACT_ROBOTS = 6  # the target: exact proven optimal on every mission of at most 6 robots

# The mix: the features a mission draws from (bodies and lanes are who drives; margin and
# robust are solve's flags, at most one of them, as in the 30 cases).
FEATURES = (
    "bodies", "lanes", "acceleration", "switch time", "skills", "shifts",
    "k-operator segments", "checks", "margin", "robust",
)
MIX_SIZES = (8, 16, 24, 32, 50)  # robots of mission k: MIX_SIZES[k % 5], so 4 missions at 50
MIX_SEED = 27
TYPES = ("agv", "forklift", "drone")


@dataclass
class Case:
    """One planning case and everything measured about it."""

    label: str
    problem: Path
    flags: list[str]
    robots: int
    time_limit: float
    solver: str = "auto"
    features: tuple[str, ...] = ()
    # measured
    solved: bool = False
    message: str = ""
    makespan: float | None = None
    bound: float | None = None
    status: str = ""
    plan_solver: str = ""
    stats_status: dict[str, str] = field(default_factory=dict)
    seconds: list[float] = field(default_factory=list)
    solver_seconds: float | None = None
    check_ok: bool | None = None
    check_message: str = ""
    sim: dict | None = None
    sim_message: str = ""

    @property
    def gap(self) -> float | None:
        if self.makespan is None or self.bound is None:
            return None
        return max(0.0, (self.makespan - self.bound) / self.makespan) if self.makespan > 0 else 0.0


ENV = dict(os.environ)


def attnplan(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "attnplan", *args], capture_output=True, text=True, env=ENV)


def git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True).stdout.strip()


def measured_source(revision: str | None, folder: Path) -> Path:
    """The src/ folder measured: the working tree's, or ``revision``'s exported into ``folder``
    (other engineers' half-made edits in the shared tree then change nothing), put first on
    the path of this process and of every `attnplan` it starts."""
    if revision is None:
        return ROOT / "src"
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", revision, "src"], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    source = folder / "src"
    ENV["PYTHONPATH"] = os.pathsep.join(filter(None, [str(source), os.environ.get("PYTHONPATH")]))
    sys.path.insert(0, str(source))
    return source


def one_line(done: subprocess.CompletedProcess) -> str:
    """The last non-empty line of stderr (attnplan's one-line message), else of stdout."""
    for stream in (done.stderr, done.stdout):
        lines = [line.strip() for line in stream.splitlines() if line.strip()]
        if lines:
            return lines[-1].removeprefix("attnplan: ")
    return f"exit {done.returncode}"


def run_case(case: Case, folder: Path, runs: int, repeats: int, workers: int, simulate: bool = True) -> Case:
    """Solve (``repeats`` times: median seconds), check, simulate; a refusal is recorded."""
    plan = folder / f"{case.label}.json"
    solve_args = ["solve", str(case.problem), "--solver", case.solver, "--time-limit", f"{case.time_limit:g}", "-o", str(plan), "-q", *case.flags]
    for _ in range(repeats):
        started = time.perf_counter()
        done = attnplan(*solve_args)
        case.seconds.append(time.perf_counter() - started)
        if done.returncode != 0:
            case.message = f"exit {done.returncode}: {one_line(done)}"
            return case
    case.solved = True
    data = json.loads(plan.read_text())
    case.makespan, case.bound = data["makespan"], data["lower_bound"]
    case.status, case.plan_solver = data.get("status", ""), data.get("solver", "")
    stats = data.get("stats") or {}
    case.stats_status = {k: str(v) for k, v in stats.items() if k.endswith("status")}
    case.solver_seconds = stats.get("seconds")
    done = attnplan("check", str(case.problem), str(plan))
    case.check_ok = done.returncode == 0
    case.check_message = one_line(done)
    if simulate and runs > 0:
        done = attnplan("simulate", str(plan), *FAULTS, "--runs", str(runs), "--seed", "0", "--workers", str(workers), "--json", "-q")
        try:
            case.sim = json.loads(done.stdout.strip().splitlines()[-1])
        except (IndexError, json.JSONDecodeError):
            case.sim_message = f"exit {done.returncode}: {one_line(done)}"
    return case


def warm_up(folder: Path) -> None:
    """Solve and run two examples untimed, so that numba's compiled kernels (A*, MAPF, the
    controller's) are in their cache before the first timed case (a fresh export has none)."""
    for example in ("corridor.yaml", "figure4.yaml"):
        plan = folder / f"warm-up-{example}.json"
        attnplan("solve", str(ROOT / "examples" / example), "-o", str(plan), "-q")
        attnplan("simulate", str(plan), *FAULTS, "--runs", "1", "--json", "-q")


# -- at scale -----------------------------------------------------------------------------


SCALE_ROBOTS = 200


def scale_missions() -> list[tuple[str, dict]]:
    """Two 200-robot missions with every feature: lanes (limits on half, checks, two-operator
    segments, typed robots and six named operators with skills, one on a break, switch time
    1) and a 48x48 shared map (bodies, limits on half, the same team, switch time 1)."""
    from attnplan.workspace.generate import random_scenario_data

    rng = np.random.default_rng(200)
    team = [{"name": f"o{k}", "skills": ["agv", "lift"] if k % 2 else ["agv"], **({"available": [[0, 40], [60, 100000]]} if k == 0 else {})} for k in range(6)]
    lanes = []
    for i in range(SCALE_ROBOTS):
        length = int(rng.integers(40, 80))
        cuts = sorted(int(x) for x in rng.choice(np.arange(3, length - 3), size=4, replace=False))
        first = {"span": [cuts[0], cuts[1]], "operators": 2} if rng.random() < 0.1 else [cuts[0], cuts[1]]
        second = {"span": [cuts[2], cuts[3]], "skill": "lift", "supervision": {"extra": [1, 2]}} if rng.random() < 0.3 else [cuts[2], cuts[3]]
        robot = {"name": f"r{i + 1}", "length": length, "type": "agv", "critical": [first, second]}
        if i % 2:
            robot["acceleration"] = 0.5
        lanes.append(robot)
    data = random_scenario_data(SCALE_ROBOTS, 6, rng=rng, width=48, height=48, dangerous_regions=6, collisions=True)
    for i, robot in enumerate(data["robots"]):
        robot["type"] = "agv"
        if i % 2:
            robot["acceleration"] = 0.5
    data |= {"operators": team, "switch_time": 1.0}
    return [("scale-lanes", {"operators": team, "switch_time": 1.0, "robots": lanes}), ("scale-map", data)]


def scale_table(cases: list[Case], keys: dict[str, str]) -> list[str]:
    return table(
        ["mission", "solver", "result", "makespan", "bound", "gap", "seconds", "check"],
        [(c.label, c.solver, result_of(c, keys), c.makespan, c.bound, percent(c.gap), seconds_of(c), check_of(c)) for c in cases],
        align="lllrrrrl", digits=PLANNED,
    )


# -- the mix ------------------------------------------------------------------------------


def draw_features(rng: np.random.Generator) -> tuple[str, ...]:
    """Three to six features, uniformly among the sets a mission can carry: someone drives
    (bodies or lanes), and at most one of margin and robust (solve's flags)."""
    while True:
        chosen = set(rng.choice(FEATURES, int(rng.integers(3, 7)), replace=False).tolist())
        if not chosen & {"bodies", "lanes"}:
            continue
        if {"margin", "robust"} <= chosen:
            continue
        return tuple(f for f in FEATURES if f in chosen)


def mix_mission(k: int, seed: int = MIX_SEED) -> tuple[dict, list[str], tuple[str, ...], int]:
    """Mission k of the mix: (problem data, solve flags, features, robots).

    Robots: MIX_SIZES[k % 5]; with bodies and lanes, half each (bodies get the odd one).
    Bodies: `attnplan.workspace.generate.random_scenario_data` on a 40x40 grid (4 dangerous
    and 4 blocked rectangles, routes that cross danger). Lanes: `attnplan.instances.random_problem`
    (lengths 40-120, 1-3 segments of 2-10). Operators: ceil(robots / 8), at least 2 (3 with
    skills). Acceleration: per robot uniform in [0.3, 2]. Switch time: uniform in [0.5, 2].
    Skills: robots typed agv/forklift/drone at random, operator i watches types i and i+1
    (mod 3), so every type has two operators. Shifts: named operators, operator i off from
    10 + 10 i to 18 + 10 i s. k-operator segments: a lane segment needs 2 operators with
    chance 0.15, a dangerous rectangle (a zone) with chance 0.5. Checks: a lane segment ending
    before the goal, or a zone, has supervision extra [1, 3] s with chance 0.25 (one check
    for all, so that overlapping zones never conflict). Each at least once on lanes and on
    the map: the first segment or rectangle that can carry it when chance gave none.
    Margin 1 s; robust: speed noise 0.2.
    """
    from attnplan.instances import random_problem
    from attnplan.io import problem_to_data
    from attnplan.workspace.generate import random_scenario_data

    rng = np.random.default_rng([seed, k])
    features = draw_features(rng)
    has = set(features)
    robots = MIX_SIZES[k % len(MIX_SIZES)]
    lanes = robots // 2 if {"bodies", "lanes"} <= has else (robots if "lanes" in has else 0)
    bodies = robots - lanes
    operators = max(3 if "skills" in has else 2, math.ceil(robots / 8))
    data: dict = {"operators": operators}
    entries: list[dict] = []
    if bodies:
        data.update(random_scenario_data(bodies, operators, rng=rng, width=40, height=40))
        entries += data.pop("robots")
        zones = [{"rect": rect} for rect in data["workspace"]["dangerous"]]
        for key, wanted, chance, value in (("operators", "k-operator segments", 0.5, 2), ("supervision", "checks", 0.25, {"extra": [1, 3]})):
            if wanted in has:
                for zone in zones:
                    if rng.random() < chance:
                        zone[key] = value
                if not any(key in zone for zone in zones):
                    zones[0][key] = value
        data["workspace"]["dangerous"] = [zone if len(zone) > 1 else zone["rect"] for zone in zones]
    if lanes:
        problem = random_problem(lanes, operators, rng=rng, length=(40.0, 120.0), segments=(1, 3))
        for robot in problem_to_data(problem)["robots"]:
            robot["name"] = "l" + robot["name"].removeprefix("r")
            critical = []
            for start, finish in robot["critical"]:
                segment: dict = {"span": [start, finish]}
                if "k-operator segments" in has and rng.random() < 0.15:
                    segment["operators"] = 2
                if "checks" in has and finish < robot["length"] and rng.random() < 0.25:
                    segment["supervision"] = {"extra": [1, 3]}
                critical.append(segment if len(segment) > 1 else [start, finish])
            robot["critical"] = critical
            entries.append(robot)
        lane_entries = entries[bodies:]
        # A drawn feature is present: the first segment that can carry it does when chance gave none.
        for key, wanted, fits in (
            ("operators", "k-operator segments", lambda robot, s: True),
            ("supervision", "checks", lambda robot, s: s[1] < robot["length"]),
        ):
            if wanted in has and lane_entries and not any(isinstance(s, dict) and key in s for r in lane_entries for s in r["critical"]):
                robot, i = next((r, i) for r in lane_entries for i, s in enumerate(r["critical"]) if fits(r, s if isinstance(s, list) else s["span"]))
                segment = robot["critical"][i] if isinstance(robot["critical"][i], dict) else {"span": robot["critical"][i]}
                segment[key] = 2 if key == "operators" else {"extra": [1, 3]}
                robot["critical"][i] = segment
    for robot in entries:
        if "acceleration" in has:
            robot["acceleration"] = round(float(rng.uniform(0.3, 2.0)), 2)
        if "skills" in has:
            robot["type"] = TYPES[int(rng.integers(len(TYPES)))]
    if "switch time" in has:
        data["switch_time"] = round(float(rng.uniform(0.5, 2.0)), 1)
    if has & {"skills", "shifts"}:
        team = []
        for i in range(operators):
            person: dict = {"name": f"op{i + 1}"}
            if "skills" in has:
                person["skills"] = [TYPES[i % 3], TYPES[(i + 1) % 3]]
            if "shifts" in has:
                person["available"] = [[0, 10 + 10 * i], [18 + 10 * i, 100000]]
            team.append(person)
        data["operators"] = team
    data["robots"] = entries
    flags = FLAGS["--margin 1"] if "margin" in has else FLAGS["--robust --speed-noise 0.2"] if "robust" in has else []
    return data, flags, features, robots


# -- report -------------------------------------------------------------------------------


def seconds_of(case: Case) -> str:
    return number(median(case.seconds), 2)


def refusal_keys(cases: list[Case]) -> dict[str, str]:
    """Message -> a letter, in order of first appearance (one key for all tables)."""
    keys: dict[str, str] = {}
    for case in cases:
        if not case.solved and case.message not in keys:
            keys[case.message] = chr(ord("a") + len(keys)) if len(keys) < 26 else str(len(keys))
    return keys


def refused(case: Case) -> bool:
    """A refusal proper: bad input (exit 2) or no plan (exit 3); any other exit is an error."""
    return not case.solved and case.message.startswith(("exit 2:", "exit 3:"))


def result_of(case: Case, keys: dict[str, str]) -> str:
    if case.solved:
        return f"{case.status} ({case.plan_solver})"
    return f"**{'refused' if refused(case) else 'error'}** [{keys[case.message]}]"


def check_of(case: Case) -> str:
    if case.check_ok is None:
        return "-"
    return "valid" if case.check_ok else f"**invalid**: {case.check_message}"


def sim_cells(case: Case) -> list[str]:
    if not case.solved:
        return ["-"] * 5
    if case.sim is None:
        return [case.sim_message or "-"] + ["-"] * 4
    s = case.sim
    return [f"{s['completed']}/{s['runs']}", str(s["violations"]), str(s["collisions"]), number(s["mean_makespan"], 2), number(s["p95_makespan"], 2)]


SIM_COLUMNS = ["completed", "violations", "collisions", "realised mean", "p95"]
PLANNED = {"makespan": 3, "bound": 3}  # a plan file's numbers, whole ones included


def legend(keys: dict[str, str]) -> list[str]:
    if not keys:
        return []
    return ["", "## Refusals and errors", "", "The one-line message of `attnplan solve`, keyed as in the tables (exit 2: bad input, "
            "exit 3: no plan, exit 4: an internal error):", ""] + [f"- [{key}] {message}" for message, key in keys.items()]


def small_table(cases: list[Case], keys: dict[str, str]) -> list[str]:
    return table(
        ["mission", "flags", "result", "makespan", "bound", "gap", "s", "check", *SIM_COLUMNS],
        [[c.problem.stem, " ".join(c.flags) or "no flag", result_of(c, keys), c.makespan, c.bound, percent(c.gap), seconds_of(c), check_of(c),
          *sim_cells(c)] for c in cases],
        align="lllrrrrl" + "r" * len(SIM_COLUMNS), digits=PLANNED,
    )


def exact_table(cases: list[Case], keys: dict[str, str]) -> list[str]:
    rows = []
    for c in cases:
        stats = ", ".join(f"{k} {v}" for k, v in c.stats_status.items()) or "-"
        met = "yes" if c.solved and c.status == "optimal" and statistics.median(c.seconds) <= EXACT_SECONDS else "**no**"
        rows.append((c.problem.stem, c.robots, result_of(c, keys), c.makespan, c.bound, percent(c.gap), seconds_of(c),
                     number(c.solver_seconds, 2), stats, check_of(c), met))
    return table(
        ["mission", "robots", "result", "makespan", "bound", "gap", "s", "solver's own s", "stats: status", "check", "optimal within 10 s"],
        rows, align="lrlrrrrrlll", digits=PLANNED,
    )


def mix_table(cases: list[Case], keys: dict[str, str]) -> list[str]:
    return table(
        ["#", "robots", "features", "time limit", "result", "makespan", "bound", "gap", "s", "check", *SIM_COLUMNS],
        [[c.label.removeprefix("mix-"), c.robots, ", ".join(c.features), f"{c.time_limit:g}", result_of(c, keys), c.makespan, c.bound,
          percent(c.gap), seconds_of(c), check_of(c), *sim_cells(c)] for c in cases],
        align="rrlrlrrrrl" + "r" * len(SIM_COLUMNS), digits=PLANNED,
    )


def targets(small: list[Case], exact: list[Case], mix: list[Case]) -> list[str]:
    planned = small + mix
    rows = []
    if planned:
        failed = [c for c in planned if not c.solved]
        rows.append(("0 refusals", f"{len(failed)} of {len(planned)} cases not planned ({sum(not c.solved for c in small)} of {len(small)} small, "
                     f"{sum(not c.solved for c in mix)} of {len(mix)} mix): {sum(map(refused, failed))} refused (exit 2 or 3), "
                     f"{len(failed) - sum(map(refused, failed))} errors"))
        solved = [c for c in planned if c.solved]
        rows.append(("every plan valid for `check`", f"{sum(bool(c.check_ok) for c in solved)} of {len(solved)} plans valid"))
        ran = [c for c in solved if c.sim is not None]
        runs = sum(c.sim["runs"] for c in ran)
        rows.append(("0 violations, 0 collisions in every simulated run", f"{sum(c.sim['violations'] for c in ran)} violations, "
                     f"{sum(c.sim['collisions'] for c in ran)} collisions in {runs} runs of {len(ran)} plans"
                     + (f"; {len(solved) - len(ran)} plan(s) not simulated" if len(ran) < len(solved) else "")))
        incomplete = [c.label for c in ran if c.sim["completed"] < c.sim["runs"]]
        rows.append(("(every run completes)", f"{sum(c.sim['completed'] for c in ran)} of {runs} runs completed"
                     + (f"; runs that did not complete (a robot failed or blocked under the faults): {', '.join(incomplete)}" if incomplete else "")))
    if exact:
        small_ones = [c for c in exact if c.robots <= EXACT_ROBOTS]
        met = sum(c.solved and c.status == "optimal" and statistics.median(c.seconds) <= EXACT_SECONDS for c in small_ones)
        rows.append((f"exact proven optimal within 10 s, missions of at most {EXACT_ROBOTS} robots",
                     f"{met} of {len(small_ones)} (`--solver exact --time-limit 10`, no flag)"))
    large = [c for c in mix if c.robots >= 50]
    if large:
        gaps = [c.gap for c in large if c.solved and c.gap is not None]
        worst = f"worst {percent(max(gaps))}" if gaps else "none solved"
        rows.append(("gap <= 5% on the mix at 50 robots (auto, 30 s)", f"{sum(g <= 0.05 for g in gaps)} of {len(large)} missions; {worst}"))
    return table(["target", "measured"], rows, align="ll")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200, help="simulated runs per case (default 200)")
    parser.add_argument("--cases", choices=("small", "mix", "scale", "all"), default="all")
    parser.add_argument("--quick", action="store_true", help=f"a smoke test: {QUICK_RUNS} runs per case (unless --runs is given)")
    parser.add_argument("--repeats", type=int, default=1, help="solves per case (median seconds; default 1)")
    parser.add_argument("--time-limit", type=float, default=SMALL_TIME_LIMIT, metavar="S",
                        help=f"solve's time limit for the small cases and the mix below 50 robots (default {SMALL_TIME_LIMIT:g})")
    parser.add_argument("--time-limit-large", type=float, default=LARGE_TIME_LIMIT, metavar="S",
                        help=f"solve's time limit for the mix's 50-robot missions (default {LARGE_TIME_LIMIT:g})")
    parser.add_argument("--workers", type=int, default=1, help="processes per `attnplan simulate` (default 1)")
    parser.add_argument("--mix-seed", type=int, default=MIX_SEED)
    parser.add_argument("--keep", type=Path, help="keep the mix's problem files and every plan in this folder")
    parser.add_argument("--at", metavar="REV", help="measure attnplan's src/ as committed at REV (a clean export), not the working tree")
    parser.add_argument("-o", "--output", type=Path, default=RESULTS / "compose.md")
    args = parser.parse_args()
    runs = args.runs if not args.quick or "--runs" in sys.argv else QUICK_RUNS
    if args.at:  # resolved once: commits land while the benchmark runs
        args.at = git("rev-parse", "--verify", f"{args.at}^{{commit}}") or parser.error(f"--at {args.at}: no such commit")
    began = time.perf_counter()
    small: list[Case] = []
    exact: list[Case] = []
    mix: list[Case] = []
    scale: list[Case] = []
    missions = sorted(EXAMPLES.glob("*.yaml"))

    def report(case: Case) -> None:
        result = f"{case.status} {number(case.makespan)} (bound {number(case.bound)})" if case.solved else case.message
        sim = "" if case.sim is None else f"; {case.sim['violations']} violations, {case.sim['collisions']} collisions"
        print(f"{case.label}: {result}; {seconds_of(case)} s{'' if case.check_ok in (None, True) else '; CHECK FAILED'}{sim}", flush=True)

    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        measured_source(args.at, Path(tmp))
        warm_up(Path(tmp))
        if args.cases in ("small", "all"):
            from attnplan.io import load_problem

            for mission in missions:
                count = len(load_problem(mission).robots)
                for name, flags in FLAGS.items():
                    slug = {"no flag": "plain", "--margin 1": "margin", "--robust --speed-noise 0.2": "robust"}[name]
                    case = Case(f"{mission.stem}-{slug}", mission, flags, count, args.time_limit)
                    small.append(run_case(case, folder, runs, args.repeats, args.workers))
                    report(case)
                case = Case(f"{mission.stem}-exact", mission, [], count, args.time_limit, solver="exact")
                exact.append(run_case(case, folder, 0, args.repeats, args.workers, simulate=False))
                report(case)
        if args.cases in ("mix", "all"):
            import yaml

            for k in range(20):
                data, flags, features, count = mix_mission(k, args.mix_seed)
                problem = folder / f"mix-{k + 1:02d}.yaml"
                problem.write_text(f"# bench/compose.py mix mission {k + 1} (seed {args.mix_seed}): {', '.join(features)}\n"
                                   + yaml.safe_dump(data, sort_keys=False, default_flow_style=None))
                limit = args.time_limit_large if count >= 50 else args.time_limit
                case = Case(f"mix-{k + 1:02d}", problem, flags, count, limit, features=features)
                mix.append(run_case(case, folder, runs, args.repeats, args.workers))
                report(case)

        if args.cases in ("scale", "all"):
            import yaml

            for label, data in scale_missions():
                problem = folder / f"{label}.yaml"
                problem.write_text(f"# bench/compose.py {label}: {SCALE_ROBOTS} robots, every feature\n" + yaml.safe_dump(data, sort_keys=False, default_flow_style=None))
                for solver in ("greedy", "auto"):
                    case = Case(f"{label}-{solver}", problem, [], SCALE_ROBOTS, 10.0, solver=solver)
                    scale.append(run_case(case, folder, 0, args.repeats, args.workers, simulate=False))
                    report(case)

    code = f"at commit {git('rev-parse', '--short', args.at)} (`--at`: a clean export of its src/)" if args.at else None
    lines = header("One mission, every feature (issue 27)" + (" — QUICK RUN (smoke test)" if args.quick else ""), code=code,
                   note="shared with other work")
    lines += [
        "",
        f"Every case is planned by `attnplan solve` (solver auto unless stated; time limit {args.time_limit:g} s, "
        f"{args.time_limit_large:g} s for the mix's 50-robot missions), "
        f"its plan given to `attnplan check`, and run {runs} times by `attnplan simulate {' '.join(FAULTS)} --seed 0`. "
        f"Seconds are wall seconds of `attnplan solve` (about 1 s of it is starting Python and importing), "
        f"{'the median of ' + str(args.repeats) + ' solves' if args.repeats > 1 else 'one solve'}; gap = (makespan - bound) / makespan. "
        "Two examples are solved and run untimed first (numba's compile cache). A case not planned is any non-zero exit of `solve`: refused (exit 2, bad input; 3, no plan) or an error (exit 4, a bug), "
        "with its message under \"Refusals and errors\".",
    ]
    if args.quick:
        lines += ["", f"**This is a quick run** (`--quick`: {runs} simulated runs per case, not the issue's 200): a smoke test of today's "
                  "refusals, not the measurement."]
    keys = refusal_keys(small + exact + mix + scale)
    lines += ["", "## Targets", ""] + targets(small, exact, mix)
    if small:
        lines += ["", "## The 30 small cases (examples/compose/)", "",
                  "10 missions x {no flag, `--margin 1`, `--robust --speed-noise 0.2`}; what each mission adds is its file's first comment.", ""]
        lines += small_table(small, keys)
    if exact:
        lines += ["", "## The 10 missions with `--solver exact --time-limit 10`", "",
                  f"No flag, time limit {args.time_limit:g} s. `stats: status` lists the plan's stats keys ending in `status` (the CP-SAT model's own verdict where the solver "
                  "records one). Target: `optimal` within 10 s for every mission of at most 6 robots.", ""]
        lines += exact_table(exact, keys)
    if mix:
        lines += ["", f"## The random mix (20 missions, seed {args.mix_seed})", "",
                  "Three to six features per mission, drawn uniformly among the sets a mission can carry (`bench/compose.py`'s `mix_mission` "
                  "says how each is generated): bodies (a 40x40 grid with 4 dangerous and 4 blocked rectangles), lanes (random fixed "
                  "trajectories), acceleration, switch time, skills (typed robots, named operators with two skills each), shifts (a break "
                  "per named operator, staggered), k-operator segments (2 operators) and supervision checks (extra [1, 3] s) on lane "
                  "segments and on the map's dangerous rectangles (zones), margin (`--margin 1`) or robust (`--robust "
                  "--speed-noise 0.2`), at most one of the two. Robots 8, 16, 24, 32, 50 in turn; operators ceil(robots / 8), at least 2 (3 with skills).", ""]
        lines += mix_table(mix, keys)
    if scale:
        lines += ["", f"## At scale: {SCALE_ROBOTS} robots with every feature, time limit 10 s", "",
                  "`bench/compose.py`'s `scale_missions`: lanes (limits on half the robots, checks, two-operator segments, typed robots, six "
                  "named operators with skills, one on a break, switch time 1) and a 48x48 shared map (bodies, limits on half, the same team). "
                  "Target: greedy under 10 s. Seconds include starting Python.", ""]
        lines += scale_table(scale, keys)
    lines += legend(keys)
    lines += ["", f"{time.perf_counter() - began:.0f} s in all.", ""]
    write("compose", lines, output=args.output)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
