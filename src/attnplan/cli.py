"""Command-line interface: parse arguments, load files, call the library, write results."""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

from typing import TextIO

from . import __version__
from .check import check_plan
from .errors import (
    EXIT_EXECUTION, EXIT_INPUT, EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_INVALID_PLAN, EXIT_OK, AttnplanError, InputError, PlanCheckError,
)
from .io import MAX_MARGIN_FRACTION, load_plan, load_problem, load_tree, parse_distribution, plan_from_data, read_document, write_data, write_plan, write_tree
from .plotting import VIEWS
from .model import MAX_MAGNITUDE, MIN_MAGNITUDE, Margin, Plan, Progress, Robustness
from .noise import DriveNoise

# Solvers (OR-Tools, numba) are imported only by the commands that run them, so that
# `check`, `show` and `robot` start fast; these names mirror planning.planner.SOLVERS and
# planning.replan.REPLAN_MODES (tests/test_io_hardening.py keeps them equal).
SOLVER_NAMES = ("auto", "exact", "greedy", "lattice", "rrt")
REPLAN_MODES = ("none", "paper", "sipp", "joint")

# Robots listed one per line in the summary up to this many (more with --table).
TABLE_ROBOTS = 20


def _number(kind: type, test, wanted: str):
    """An argparse type: ``kind(text)`` that passes ``test``, else an error saying ``wanted``."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {'a whole number' if kind is int else 'a number'}: {text!r}") from None
        if not test(value):
            raise argparse.ArgumentTypeError(f"must be {wanted}, not {text!r}")
        return value

    return parse


_positive_float = _number(float, lambda v: math.isfinite(v) and v > 0, "a positive number")
_positive_int = _number(int, lambda v: v > 0, ">= 1")
_fraction = _number(float, lambda v: 0.0 <= v <= 1.0, "in [0, 1]")
_loss = _number(float, lambda v: 0.0 <= v < 1.0, "in [0, 1) (1 would lose every message)")
_seed = _number(int, lambda v: 0 <= v < 2**31, "in 0..2147483647")
_noise = _number(float, lambda v: math.isfinite(v) and v >= 0, ">= 0")
_quantile = _number(float, lambda v: 0.5 <= v < 1.0, "in [0.5, 1)")


def _margin(text: str) -> Margin:
    """``--margin``: seconds ("2", "2s") or a share of each stay ("10%")."""
    raw = text.strip()
    try:
        if raw.endswith("%"):
            value = float(raw[:-1]) / 100
            if not (math.isfinite(value) and 0 <= value <= MAX_MARGIN_FRACTION):
                raise argparse.ArgumentTypeError(f"must be between 0% and {100 * MAX_MARGIN_FRACTION:g}%, not {text!r}")
            return Margin(fraction=value)
        value = float(raw[:-1] if raw.endswith("s") else raw)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not seconds (2, 2s) or a share of each stay (10%): {text!r}") from None
    if not (math.isfinite(value) and (value == 0 or MIN_MAGNITUDE <= value <= MAX_MAGNITUDE)):
        raise argparse.ArgumentTypeError(f"must be 0 or {MIN_MAGNITUDE:g} to {MAX_MAGNITUDE:g} seconds, not {text!r}")
    return Margin(seconds=value)


class ProgressPrinter:
    """Prints improving makespan/bound to stderr once a run has taken a couple of seconds."""

    def __init__(self, stream: TextIO, *, after: float = 2.0, every: float = 1.0) -> None:
        self.stream, self.after, self.every = stream, after, every
        self.started = time.monotonic()
        self.last_print = -math.inf
        self.makespan: float | None = None
        self.bound = 0.0

    def __call__(self, progress: Progress) -> None:
        if progress.makespan is not None and (self.makespan is None or progress.makespan < self.makespan):
            self.makespan = progress.makespan
        self.bound = max(self.bound, progress.lower_bound)
        now = time.monotonic() - self.started
        if now >= self.after and now - self.last_print >= self.every and self.makespan is not None:
            self.last_print = now
            gap = (self.makespan - self.bound) / self.makespan if self.makespan else 0.0
            self.stream.write(
                f"  {now:6.1f} s  makespan {self.makespan:.3f}  bound {self.bound:.3f}  gap {100 * max(gap, 0.0):.2f}%  ({progress.solver})\n"
            )
            self.stream.flush()


def _summary(plan: Plan, *, table: bool) -> str:
    lines = []
    if table or len(plan.robots) <= TABLE_ROBOTS:
        width = max(5, *(len(r.name) for r in plan.robots))
        lines.append(f"{'robot':<{width}}  {'length':>9}  {'critical':>9}  {'waiting':>9}  {'finish':>9}")
        for k, robot in enumerate(plan.robots):
            lines.append(
                f"{robot.name:<{width}}  {robot.length:9.3f}  {robot.critical_time:9.3f}  "
                f"{plan.waiting_time(k):9.3f}  {plan.policies[k].finish_time:9.3f}"
            )
    seconds = plan.stats.get("seconds", 0.0)
    lines.append(
        f"makespan {plan.makespan:.3f}  lower bound {plan.lower_bound:.3f}  gap {100 * plan.gap:.2f}%  "
        f"status {plan.status}  solver {plan.solver}  robots {len(plan.robots)}  operators {plan.operators}  "
        f"time {seconds:.2f} s"
    )
    if plan.margin is not None:
        lines.append(f"margin {plan.margin}: every stay supervised that much before and after")
    measured = plan.stats.get("robust")
    if plan.robust is not None and isinstance(measured, dict) and "coverage" in measured:
        robust = plan.robust
        lines.append(
            f"robust to speed noise {robust.noise.speed_noise:g}: stays hold without re-planning in {100 * measured['coverage']:.1f}% "
            f"of {robust.scenarios} fresh scenarios (wanted {100 * robust.quantile:g}%); at full speed {measured['nominal_makespan']:.3f}, "
            f"{100 * robust.quantile:g}% quantile {measured['makespan_quantile']:.3f}"
        )
    return "\n".join(lines)


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


# Solver-specific flags: argparse destination -> the option of planning.application.SOLVER_OPTIONS.
SOLVER_FLAGS = {
    "workers": "workers", "samples": "samples", "steer": "steer", "gamma": "gamma", "goal_bias": "goal_bias",
    "metric": "metric", "edge_test": "edge_test", "save_tree": "on_tree", "resolution": "resolution",
}

# Library messages speak of the problem ("give it more time (a longer time limit)"); the
# command line adds the flags that give what an error asks for: (phrase, flag) per command.
# solve's apply to planning errors only (not to a problem file's, which name its fields).
SOLVE_HINTS = (
    ("time limit", "--time-limit"), ("more time", "--time-limit"), ("resolution", "--resolution"), ("samples", "--samples"),
    ("solver", "--solver"), ("re-planning", "--replan"), ("margin", "--margin"), ("robust", "--robust"),
)
RESULTS_HINTS = (("results database", "--db"),)
SWEEP_HINTS = (
    ("scheduler address", "--scheduler"), ("is not a dask scheduler", "--scheduler"), ("tcp://host:port", "--scheduler"),
    ("dask engine", "--engine"), ("worker processes", "--workers"), *RESULTS_HINTS,
)
REPORT_HINTS = (("force the overwrite", "--force"), *RESULTS_HINTS)
SIMULATE_HINTS = (("worker processes", "--workers"),)
LINK_HINTS = (("secret file", "--secret-file"),)


class _FlagHints:
    """Appends to an error the flags that give what it asks for ("(--time-limit)"). A bug
    (PlanCheckError) gets none: no flag fixes it."""

    def __init__(self, hints: tuple[tuple[str, str], ...]) -> None:
        self.hints = hints

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind, exc, traceback) -> bool:
        if isinstance(exc, AttnplanError) and not isinstance(exc, PlanCheckError) and len(exc.args) == 1:
            text = str(exc)
            flags = list(dict.fromkeys(flag for phrase, flag in self.hints if phrase in text.lower() and flag not in text))
            if flags:
                exc.args = (f"{text} ({', '.join(flags)})",)
        return False


def _reserve_options(args: argparse.Namespace):
    """The margin and the speed noise of a robust plan, from the flags."""
    robust_only = {"speed_noise": args.speed_noise, "stall_prob": args.stall_prob, "quantile": args.quantile, "scenarios": args.scenarios}
    if not args.robust:
        given = [name for name, value in robust_only.items() if value is not None]
        if given:
            raise InputError(f"--{given[0].replace('_', '-')} applies with --robust only")
        return args.margin, None
    if args.speed_noise is None:
        raise InputError("--robust needs --speed-noise F (the noise to plan for, as simulate's --speed-noise)")
    robust = Robustness(
        DriveNoise(args.speed_noise, stall_prob=args.stall_prob or 0.0), args.quantile if args.quantile is not None else 0.95,
        args.scenarios or 1000, seed=args.seed,
    )
    return args.margin, robust


def cmd_solve(args: argparse.Namespace) -> int:
    from .planning.application import PlanRequest, checked_plan, option_conflicts

    problem = load_problem(args.problem)
    for target in (args.output, args.save_tree):
        if target is not None and _same_file(Path(args.problem), Path(target)):
            raise InputError(f"{target}: is the problem file itself; refusing to overwrite it")
    if args.output is not None and args.save_tree is not None and _same_file(Path(args.output), Path(args.save_tree)):
        raise InputError(f"{args.save_tree}: is also the plan file (-o); the tree would replace the plan")
    given = {dest: option for dest, option in SOLVER_FLAGS.items() if getattr(args, dest) is not None}
    options = {option: getattr(args, dest) for dest, option in given.items()}
    if args.save_tree is not None:
        names = [r.name for r in problem.robots]
        options["on_tree"] = lambda tree, path: write_tree(tree, names, path, args.save_tree)
    margin, robust = _reserve_options(args)
    request = PlanRequest(
        problem, args.solver, args.replan, margin=margin, robust=robust, time_limit=args.time_limit, seed=args.seed,
        progress=None if args.quiet else ProgressPrinter(sys.stderr), options=options,
    )
    # The flag the user typed, rather than the option's name, in the refusal.
    flags = {option: "--" + dest.replace("_", "-") for dest, option in given.items()}
    conflict = next(iter(option_conflicts(request).items()), None)
    if conflict is not None:
        raise InputError(f"{flags[conflict[0]]} {conflict[1]}")
    with _FlagHints(SOLVE_HINTS):
        plan = checked_plan(request)
    if args.output is not None:
        write_plan(plan, args.output)
    if not args.quiet:
        print(_summary(plan, table=args.table))
        if args.output is not None:
            print(f"plan written to {args.output}")
        if args.save_tree is not None:
            print(f"tree written to {args.save_tree}")
        if "replan" in plan.stats:
            moved = [name for name, r in plan.stats["robots"].items() if r["replanned"]]
            before = plan.stats.get("makespan_without_replanning")
            change = (
                f"makespan {before:.3f} -> {plan.makespan:.3f}, saved {plan.stats['time_saved']:.3f}"
                if before is not None
                else f"makespan {plan.makespan:.3f} (the shortest routes could not be kept apart)"
            )
            print(
                f"re-planning ({plan.stats['replan']}): {change}; re-routed: {', '.join(moved) if moved else 'none'}; "
                f"schedule for these routes {plan.stats['schedule_status']} (bound {plan.stats['schedule_lower_bound']:.3f})"
            )
            if plan.robot_radius is not None:
                print(f"robots kept apart: discs of radius {plan.robot_radius:.4g}, {plan.stats.get('precedences', 0)} precedences")
    return EXIT_OK


def cmd_check(args: argparse.Namespace) -> int:
    from .lifelong import RUN_FORMAT  # no numpy: a plan's check stays light

    data = read_document(args.plan)
    if isinstance(data, dict) and data.get("format") == RUN_FORMAT:
        return _check_run(args, data)
    problem = load_problem(args.problem)
    plan = plan_from_data(data, args.plan)
    violations = check_plan(problem, plan, margin=args.margin)
    if violations:
        print(f"{args.plan}: invalid plan, {len(violations)} violation(s):")
        for violation in violations:
            print(f"  {violation}")
        return EXIT_INVALID_PLAN
    # A checker can refute a claimed bound or "optimal", never prove one: say so.
    claim = (
        f"claimed optimal by {plan.solver}: check cannot verify that, only that no claim is refuted"
        if plan.status == "optimal"
        else f"claimed lower bound {plan.lower_bound:.3f} from {plan.solver}, not verified by check"
    )
    print(
        f"{args.plan}: valid plan for {len(plan.robots)} robots and {problem.operators} operator(s), "
        f"makespan {plan.makespan:.3f} ({claim})"
    )
    return EXIT_OK


def _check_run(args: argparse.Namespace, record: dict) -> int:
    """``check PROBLEM RUN`` for a lifelong run's record: the whole horizon."""
    from .check_lifelong import check_run
    from .lifelong.problem import load_lifelong

    problem = load_lifelong(args.problem)
    try:
        violations = check_run(problem, record)
    except InputError as exc:  # the record's shape: name the file, not "run record"
        raise InputError(str(exc).replace("run record", str(args.plan), 1)) from None
    if violations:
        print(f"{args.plan}: invalid run, {len(violations)} finding(s):")
        for violation in violations:
            print(f"  {violation}")
        return EXIT_INVALID_PLAN
    finished = sum(1 for task in record["tasks"] if len(task["done"]) == len(task["errands"]))
    print(f"{args.plan}: valid run of {problem.robots} robots and {len(problem.crew)} operator(s) over {record['duration']:,} s: "
          f"{finished:,} tasks finished, {len(record['attention']):,} stays watched, no collision")
    return EXIT_OK


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be WIDTHxHEIGHT, e.g. 40x40, not {text!r}") from None
    if not (2 <= width <= 4096 and 2 <= height <= 4096):
        raise argparse.ArgumentTypeError(f"width and height must be in 2..4096, not {text!r}")
    return width, height


def cmd_generate(args: argparse.Namespace) -> int:
    import numpy as np

    from .workspace.generate import random_scenario_data, scen_scenario_data

    benchmark = (args.map, args.scen, args.agents)
    if any(v is not None for v in benchmark):
        if any(v is None for v in benchmark):
            raise InputError("generate: --map, --scen and --agents go together (the first AGENTS rows of a Moving AI scenario)")
        if args.robots is not None:
            raise InputError("generate: --robots is for random scenarios; a scenario file gives --agents robots")
        data = scen_scenario_data(
            args.map, args.scen, args.agents, args.operators, rng=np.random.default_rng(args.seed),
            dangerous_regions=args.dangerous if args.dangerous is not None else 0, connectivity=args.connectivity,
            collisions=args.collisions, relative_to=Path(args.output).resolve().parent,
        )
        write_data(data, args.output)
        if not args.quiet:
            print(f"scenario written to {args.output}: {args.agents} agents of {args.scen}, {args.operators} operator(s), {_bodies(args.collisions)}")
        return EXIT_OK
    if args.robots is None:
        raise InputError("generate: give --robots N (a random scenario) or --map, --scen and --agents")
    width, height = args.size
    try:
        data = random_scenario_data(
            args.robots, args.operators, rng=np.random.default_rng(args.seed), width=width, height=height,
            dangerous_regions=4 if args.dangerous is None else args.dangerous, obstacles=args.obstacles, connectivity=args.connectivity,
            collisions=args.collisions,
        )
    except ValueError as exc:
        raise InputError(f"generate: {exc}") from None
    write_data(data, args.output)
    if not args.quiet:
        print(f"scenario written to {args.output}: {args.robots} robots, {args.operators} operator(s), {width}x{height} grid, {_bodies(args.collisions)}")
    return EXIT_OK


def _bodies(collisions: bool) -> str:
    return "robots kept apart" if collisions else "robots without bodies (collisions: false)"


def cmd_table1(args: argparse.Namespace) -> int:
    from .experiments.engines import preflight
    from .experiments.store import open_store
    from .experiments.table1 import describe, run_table1, table1_config, table1_rows, write_table1
    from .plotting.table1 import save_table1_figure

    folder = Path(args.output)
    if not folder.is_dir():
        raise InputError(f"{folder}: folder does not exist")
    # The shipped table1 sweep with these options, run by the sweep machinery into a store
    # beside the tables: a second run with the same options resumes instead of starting over.
    config = table1_config(
        environments=args.environments, robots=tuple(args.robots), operators=tuple(args.operators), size=args.size,
        samples=args.samples, time_limit=args.time_limit, seed=args.seed,
    )
    preflight("local", workers=args.workers)
    started = time.monotonic()
    printer = None if args.quiet else RunsProgressBar(sys.stderr)
    with open_store(folder / "table1.sqlite") as store:
        cells, _ = run_table1(config, store, workers=args.workers, progress=printer)
    if printer:
        printer.finish()
    md, table_csv = write_table1(cells, folder, note=describe(config, time.monotonic() - started))
    figure = folder / "table1.png"
    save_table1_figure(table1_rows(cells), figure)
    if not args.quiet:
        print(md.read_text())
        print(f"written: {md}, {table_csv}, {figure} (runs in {folder / 'table1.sqlite'})")
    return 0


FIGURE_FORMATS = (".png", ".svg", ".pdf", ".gif", ".html")


def cmd_show(args: argparse.Namespace) -> int:
    from .lifelong import RUN_FORMAT

    data = read_document(args.plan)
    output = Path(args.output) if args.output else Path(args.plan).with_suffix(".png")
    kind = output.suffix.lower()
    if kind not in FIGURE_FORMATS:
        raise InputError(f"{output}: unknown figure format {kind or '(none)'!r}; the name must end in {', '.join(FIGURE_FORMATS)}")
    for source in (args.plan, args.problem, args.tree, args.compare):
        if source is not None and _same_file(Path(source), output):
            raise InputError(f"{output}: is an input file ({source}); refusing to overwrite it")
    if isinstance(data, dict) and data.get("format") == RUN_FORMAT:
        return _show_run(args, data, output)
    plan = plan_from_data(data, args.plan)
    grid = None
    if args.problem is not None:
        problem = load_problem(args.problem)
        violations = check_plan(problem, plan)
        if violations:
            raise InputError(f"{args.plan}: is not a valid plan for {args.problem} ({len(violations)} violation(s), first: {violations[0]})")
        grid = getattr(problem, "grid", None)
    tree = load_tree(args.tree) if args.tree is not None else None

    from .plotting.figures import MAX_ROBOTS, Scene, applicable_views, limit_robots, save_figure, why_not

    if len(plan.robots) > MAX_ROBOTS and not args.quiet:
        print(f"attnplan: drawing the first {MAX_ROBOTS} of {len(plan.robots)} robots", file=sys.stderr)
    other = None
    if args.compare is not None:
        other = load_plan(args.compare)
        if [r.name for r in other.robots] != [r.name for r in plan.robots]:
            raise InputError(f"{args.compare}: its robots are not those of {args.plan}; --compare needs a plan of the same robots")
        other = limit_robots(other)
    scene = Scene(limit_robots(plan), grid, tree, other)
    if tree is not None and not {r.name for r in plan.robots} <= set(tree.robots):
        raise InputError(f"{args.tree}: the tree was saved for robots {', '.join(tree.robots)}, not this plan's")
    if kind in (".gif", ".html"):
        if args.what:
            raise InputError(f"--what picks the views of .png, .svg and .pdf figures; {kind} is always the {'animation' if kind == '.gif' else 'interactive viewer'}")
        if kind == ".gif":
            from .plotting.animation import save_animation

            save_animation(scene, output)
        else:
            from .plotting.html import save_html

            save_html(scene, output)
        views = ["animation" if kind == ".gif" else "viewer"]
    else:
        available = applicable_views(scene)
        views = list(dict.fromkeys(args.what)) if args.what else available
        for view in views:
            if view not in available:
                raise InputError(f"--what {view}: does not apply: {why_not(scene, view)}")
        save_figure(scene, views, output)
    if not args.quiet:
        print(f"{', '.join(views)} written to {output}")
    return EXIT_OK


def _show_run(args: argparse.Namespace, record: dict, output: Path) -> int:
    """``show RUN --problem PROBLEM``: a lifelong run's figure (map, throughput over time,
    operators' timeline) or its animation (.gif), once the record is checked."""
    from .check_lifelong import check_run
    from .lifelong.problem import load_lifelong

    kind = output.suffix.lower()
    if args.problem is None:
        raise InputError(f"{args.plan}: a lifelong run's record is drawn on its map: give its problem with --problem")
    if kind == ".html" or args.what or args.tree or args.compare:
        raise InputError(f"{args.plan}: a lifelong run is drawn as a figure (.png, .svg, .pdf) or an animation (.gif), without --what, --tree or --compare")
    problem = load_lifelong(args.problem)
    violations = check_run(problem, record)
    if violations:
        raise InputError(f"{args.plan}: is not a valid run of {args.problem} ({len(violations)} finding(s), first: {violations[0]})")
    from .plotting.lifelong import save_run_animation, save_run_figure

    (save_run_animation if kind == ".gif" else save_run_figure)(problem, record, output)
    if not args.quiet:
        print(f"{'animation' if kind == '.gif' else 'map, throughput and operators'} written to {output}")
    return EXIT_OK


# -- executing plans (controller, robots, simulation) ---------------------------------------


def _runnable_plan(path: str) -> Plan:
    """A plan file that the checker accepts for its own robots (so it can be executed)."""
    from .model import Problem

    plan = load_plan(path)
    violations = check_plan(Problem(plan.operators, plan.robots, plan.switch_time, team=plan.team), plan)
    if violations:
        raise InputError(f"{path}: not a valid plan ({len(violations)} violation(s), first: {violations[0]}); see attnplan check")
    return plan


def _controller_options(args: argparse.Namespace):
    from .execution.controller import ControllerOptions

    threshold = None if args.replan_threshold == 0 else args.replan_threshold
    return ControllerOptions(
        replan_threshold=threshold, replan_solver=args.replan_solver, replan_time_limit=args.replan_time_limit,
        stall_timeout=args.stall_timeout, ack_timeout=args.ack_timeout, seed=getattr(args, "seed", 0), shift_grace=args.shift_grace,
        # Operators confirm when asked to, when simulated ones are given a delay, and at the console.
        confirm_timeout=args.confirm_timeout if args.confirm or getattr(args, "confirm_delay", None) is not None or args.console is not None else None,
    )


def _confirmations(args: argparse.Namespace):
    """How simulated operators confirm (``--confirm-delay``, ``--confirm-miss``); None: at once."""
    from .execution.simulate import Confirmations

    if args.confirm_delay is None:
        return Confirmations(miss=args.confirm_miss) if args.confirm else None
    return Confirmations(parse_distribution(args.confirm_delay, "--confirm-delay"), args.confirm_miss)


def _faults(args: argparse.Namespace):
    from .execution.robot import FaultModel

    return FaultModel(
        speed_noise=args.speed_noise, message_loss=getattr(args, "message_loss", 0.0),
        stall_prob=args.stall_prob, failure_prob=args.failure_prob,
    )


def _setup_logging() -> None:
    import logging

    # ATTNPLAN_LOG_LEVEL=INFO (or DEBUG) shows more of what the controller and transports do.
    level = getattr(logging, os.environ.get("ATTNPLAN_LOG_LEVEL", "WARNING").upper(), logging.WARNING)
    logging.basicConfig(level=level, format="attnplan: %(levelname)s: %(name)s: %(message)s" if level < logging.WARNING else "attnplan: %(levelname)s: %(message)s",
                        stream=sys.stderr)
    for noisy in ("amqtt", "transitions", "aiomqtt", "asyncio"):  # their INFO is per packet
        logging.getLogger(noisy).setLevel(max(level, logging.WARNING))


def cmd_simulate(args: argparse.Namespace) -> int:
    import json

    from .execution.simulate import realised_plan

    if len(args.plan) > 1:
        return _compare_plans(args)
    args.plan = args.plan[0]
    plan = _runnable_plan(args.plan)
    if args.trace is not None and _same_file(Path(args.plan), Path(args.trace)):
        raise InputError(f"{args.trace}: is the plan file itself; refusing to overwrite it")
    if args.console is not None:
        return _simulate_live(args, plan)
    report = _simulate_runs(args, plan)
    if args.trace is not None:
        write_plan(realised_plan(plan, report.runs[0], stats={"run": 1, "seed": args.seed}), args.trace)
    summary = report.summary()
    if args.json:
        print(json.dumps(summary, allow_nan=False))
        return EXIT_OK if summary["violations"] == 0 else EXIT_INTERNAL
    runs, done = summary["runs"], summary["completed"]
    counts: dict[int, int] = {}
    for value in summary["max_supervised"]:
        counts[value] = counts.get(value, 0) + 1
    supervised = ", ".join(f"{v} in {c} run{'s' if c != 1 else ''}" for v, c in sorted(counts.items()))
    print(f"runs {runs}  completed {done} ({100 * done / runs:.1f}%)  operators {plan.operators}  violations {summary['violations']}")
    if summary["mean_makespan"] is not None:
        ratio = summary["mean_makespan"] / plan.makespan if plan.makespan > 0 else 1.0
        print(
            f"makespan planned {plan.makespan:.3f}  realised mean {summary['mean_makespan']:.3f}  p95 {summary['p95_makespan']:.3f}"
            f"  (mean/planned {ratio:.3f}; over the {done} completed runs)"
        )
    print(f"waiting {summary['mean_waiting']:.3f} per run (all robots summed, mean over all {runs} runs)  re-plans {summary['replans']} ({summary['replans'] / runs:.2f} per run)")
    print(f"most robots supervised at once: {supervised}")
    print(
        f"the arbiter held a robot for an operator in {summary['held_runs']} of {runs} runs ({summary['mean_held']:.3f} s per run): "
        "without it, capacity would have been exceeded then"
    )
    if args.confirm or args.confirm_delay is not None:
        delay = summary["median_confirm_delay"]
        print(
            f"confirmations: median delay {'-' if delay is None else f'{delay:.3f}'} s, {summary['lapsed_offers']} offer(s) lapsed and re-offered, "
            f"robots inside a segment without confirmed operators {summary['unconfirmed_entries']}, "
            f"shifts overrun {summary['overtime']} (at most {summary['max_overtime']:.3f} s)"
        )
    print(f"messages {summary['messages']}  lost {summary['lost_messages']}")
    if summary["timed_out"]:
        print(f"runs stopped at the time limit of {args.run_time_limit:g} wall seconds: {summary['timed_out']} (reported below; judged as far as they got)")
    for failure in summary["failures"][:20]:
        print(f"  run {failure['run']}: {failure['report']}")
    if len(summary["failures"]) > 20:
        print(f"  ... and {len(summary['failures']) - 20} more")
    if args.trace is not None:
        limited = any(r.acceleration is not None for r in plan.robots)
        print(f"run 1 written to {args.trace}" + (
            " (with speeds: the simulated drive moves each step at one speed, so `check` reports its speed changing at once at"
            " waypoints against the acceleration limits; docs/executing.md)" if limited else ""))
    return EXIT_OK if summary["violations"] == 0 and summary["unconfirmed_entries"] == 0 else EXIT_INTERNAL


def _simulate_runs(args: argparse.Namespace, plan: Plan, *, label: str = ""):
    """``args.runs`` runs of ``plan`` on ``args.workers`` processes, with a progress bar on
    stderr for long ones (and their rate, unless -q)."""
    from .execution.simulate import simulate
    from .experiments.sweep import SweepProgress

    started = time.monotonic()
    printer = None if args.quiet else RunsProgressBar(sys.stderr, silent=2.0)

    def progress(done: int, total: int) -> None:
        if printer is not None:
            elapsed = time.monotonic() - started
            printer(SweepProgress(done=done, total=total, skipped=0, failed=0, elapsed=elapsed, finished_now=done))

    limit = None if args.run_time_limit == 0 else args.run_time_limit
    try:
        report = simulate(
            plan, args.runs, _faults(args), seed=args.seed, options=_controller_options(args), confirmations=_confirmations(args),
            workers=args.workers, progress=progress, time_limit=limit,
        )
    finally:
        if printer is not None:
            printer.finish()
    elapsed = time.monotonic() - started
    if not args.quiet and elapsed >= 2.0:
        print(f"attnplan: {label}{args.runs} runs in {elapsed:.1f} s ({args.runs / elapsed:.2f} runs/s, {args.workers} process{'es' if args.workers > 1 else ''})",
              file=sys.stderr, flush=True)
    return report


def _console_address(text: str) -> tuple[str, int]:
    from .execution.links import parse_address

    host, port = parse_address(text)
    if not _is_loopback(host):
        print(f"attnplan: warning: --console {host} is not a loopback address: the pages travel unencrypted (tokens too)",
              file=sys.stderr, flush=True)
    return host, port


def _print_console(console) -> None:
    print("operator console (each page has its own token):", flush=True)
    for name in console.operators:
        print(f"  {name}: {console.url(name)}", flush=True)


def _simulate_live(args: argparse.Namespace, plan: Plan) -> int:
    """``simulate PLAN --console HOST:PORT``: one run in real time, followed on the pages."""
    from .execution.live import run_live_blocking

    if args.runs != 1 or args.trace is not None or args.json:
        raise InputError("--console runs one mission in real time: drop --runs, --trace and --json")
    host, port = _console_address(args.console)
    options = _controller_options(args)
    if options.confirm_timeout is None:
        from dataclasses import replace

        options = replace(options, confirm_timeout=args.confirm_timeout)  # people at the pages confirm
    confirmations = _confirmations(args) if args.confirm_delay is not None else None
    result = run_live_blocking(
        plan, host, port, on_listening=_print_console, time_scale=args.time_scale, faults=_faults(args), seed=args.seed,
        options=options, confirmations=confirmations, on_event=None if args.quiet else _print_event, linger=args.linger,
    )
    print(f"unconfirmed entries {len(result.unconfirmed)}  violations {len(result.violations)}", flush=True)
    return _print_result(result.execution, plan) if not result.violations and not result.unconfirmed else EXIT_INTERNAL


def _compare_plans(args: argparse.Namespace) -> int:
    """``simulate PLAN PLAN ...``: the same seeded faults for every plan, side by side."""
    import json

    if args.trace is not None:
        raise InputError("--trace writes one run of one plan: give a single plan to trace")
    plans = [(path, _runnable_plan(path)) for path in args.plan]
    rows = []
    for path, plan in plans:
        summary = _simulate_runs(args, plan, label=f"{path}: ").summary()
        rows.append({"plan": path, **summary})
    if args.json:
        print(json.dumps(rows, allow_nan=False))
    else:
        width = max(4, *(len(r["plan"]) for r in rows))
        print(f"{args.runs} runs of each plan, the same faults for all (seed {args.seed})")
        print(f"{'plan':<{width}}  {'planned':>9}  {'mean':>9}  {'p95':>9}  {'re-plans':>8}  {'waited':>8}  {'held':>8}  {'held in':>8}  {'done':>5}  violations")
        for row in rows:
            def show(value):
                return f"{value:9.3f}" if value is not None else f"{'-':>9}"
            print(
                f"{row['plan']:<{width}}  {row['planned_makespan']:9.3f}  {show(row['mean_makespan'])}  {show(row['p95_makespan'])}  "
                f"{row['replans'] / row['runs']:8.2f}  {row['mean_waiting']:8.2f}  {row['mean_held']:8.2f}  "
                f"{100 * row['held_runs'] / row['runs']:7.1f}%  {row['completed']:5d}  {row['violations']}"
            )
        print("re-plans, waited (all robots, s) and held (s a robot waited for an operator: without the arbiter, capacity "
              "exceeded) are per run; held in: share of runs where the arbiter had to hold a robot")
    return EXIT_OK if all(r["violations"] == 0 for r in rows) else EXIT_INTERNAL


def _print_event(time_: float, text: str) -> None:
    print(f"[{time_:9.3f}] {text}", flush=True)


def _print_result(result, plan: Plan) -> int:
    finished = result.finished
    print(f"mission over at t={result.end_time:.3f} (planned makespan {plan.makespan:.3f}): "
          f"{len(finished)}/{len(plan.robots)} robots at their goal, re-plans {result.replans}, "
          f"most robots supervised at once {result.max_supervised} of {plan.operators}", flush=True)
    for line in [str(f) for f in result.failures] + list(result.blocked):
        print(f"  {line}", flush=True)
    return EXIT_OK if result.completed else EXIT_EXECUTION


def cmd_controller(args: argparse.Namespace) -> int:
    import asyncio

    from .execution.authentication import read_secret
    from .execution.links import SerialChannel, open_serial, parse_address, run_controller_serial, serve_controller
    from .execution.sessions import ControllerSession

    _setup_logging()
    plan = _runnable_plan(args.plan)
    if args.mqtt is not None:
        return _controller_mqtt(args, plan)
    if args.trace is not None:
        from .files import writable_target

        if _same_file(Path(args.plan), Path(args.trace)):
            raise InputError(f"{args.trace}: is the plan file itself; refusing to overwrite it")
        writable_target(args.trace)  # now, not after a mission on real robots that could not then be recorded
    secret = read_secret(args.secret_file)
    quiet = args.quiet
    session = ControllerSession(
        plan, secret, time_scale=args.time_scale, options=_controller_options(args),
        on_event=None if quiet else _print_event, exclusive_names=args.serial is None,
    )
    session.controller.warm_up()
    if args.serial is not None:
        if args.console is not None:
            raise InputError("--console serves the pages from the controller's event loop, which the TCP and MQTT links have; "
                             "the serial link runs a blocking loop over the port, without one: use TCP or --mqtt to follow a mission at the console")
        channel = SerialChannel(open_serial(args.serial, args.baud))
        if not quiet:
            print(f"controller on serial port {args.serial} at {args.baud} baud; waiting for robots: {', '.join(session.waiting_for)}", flush=True)
        result = run_controller_serial(session, channel, connect_timeout=args.connect_timeout)
        return _judge_realised(plan, session.realised_policies(), result, "the robots", args.trace, _print_result(result, plan), stats={"transport": "serial"})
    host, port = parse_address(args.listen)
    if not _is_loopback(host):
        print(f"attnplan: warning: --listen {host} is not a loopback address: robots on other machines can connect, "
              "and the protocol is not encrypted (use a VPN or an SSH tunnel)", file=sys.stderr, flush=True)

    def listening(bound_host: str, bound_port: int) -> None:
        print(f"listening on {bound_host}:{bound_port}; waiting for robots: {', '.join(session.waiting_for)}", flush=True)

    console, console_address = None, None
    if args.console is not None:
        from .execution.console import Console
        from .execution.live import operator_names

        console_address = _console_address(args.console)
        console = Console(operator_names(plan))
        inner = listening

        def listening(bound_host: str, bound_port: int) -> None:
            _print_console(console)
            inner(bound_host, bound_port)

    try:
        result = asyncio.run(serve_controller(
            session, host, port, on_listening=listening, connect_timeout=args.connect_timeout, console=console, console_address=console_address,
        ))
    except OSError as exc:
        raise InputError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    return _judge_realised(plan, session.realised_policies(), result, "the robots", args.trace, _print_result(result, plan), stats={"transport": "TCP"})


def _broker_link(args: argparse.Namespace):
    """The broker of ``--mqtt`` and its options (username, password, TLS)."""
    from .execution.links import parse_address
    from .execution.vda5050.mqtt import BrokerLink
    from .files import read_bytes

    host, port = parse_address(args.mqtt)
    if port == 0:
        raise InputError("--mqtt: port 0 is not a port to connect to")
    password = None
    if args.mqtt_password_file is not None:
        password = read_bytes(args.mqtt_password_file, "MQTT password file", pipes=True).decode("utf-8", "replace").strip()
    elif os.environ.get("ATTNPLAN_MQTT_PASSWORD"):
        password = os.environ["ATTNPLAN_MQTT_PASSWORD"]
    if password is not None and args.mqtt_username is None:
        raise InputError("an MQTT password needs --mqtt-username")
    for option, path in (("--mqtt-ca", args.mqtt_ca), ("--mqtt-cert", args.mqtt_cert), ("--mqtt-key", args.mqtt_key)):
        if path is not None and not os.path.isfile(path):
            raise InputError(f"{option} {path}: no such file")
    if (args.mqtt_cert is None) != (args.mqtt_key is None):
        raise InputError("--mqtt-cert and --mqtt-key go together (a client certificate and its key)")
    return BrokerLink(host, port, username=args.mqtt_username, password=password, tls=args.mqtt_tls, ca_file=args.mqtt_ca,
                      cert_file=args.mqtt_cert, key_file=args.mqtt_key, max_message_size=args.mqtt_max_message_size)


def _vda_topics(args: argparse.Namespace):
    from .execution.vda5050.messages import Topics

    try:
        return Topics(args.interface_name, args.manufacturer)
    except ValueError as exc:
        raise InputError(str(exc)) from None


def _controller_mqtt(args: argparse.Namespace, plan: Plan) -> int:
    """The controller as VDA 5050 master control through an MQTT broker."""
    import asyncio

    from .execution.vda5050.master import Vda5050Master
    from .execution.vda5050.mqtt import run_master

    if args.serial is not None:
        raise InputError("--mqtt and --serial: choose one way to reach the robots")
    if args.confirm and args.console is None:
        raise InputError("--confirm with --mqtt: operators confirm at the console; add --console HOST:PORT")
    if args.trace is not None:
        from .files import writable_target

        if _same_file(Path(args.plan), Path(args.trace)):
            raise InputError(f"{args.trace}: is the plan file itself; refusing to overwrite it")
        writable_target(args.trace)  # now, not after a mission on real AGVs that could not then be recorded
    link = _broker_link(args)
    master = Vda5050Master(plan, _vda_topics(args), options=_controller_options(args), time_scale=args.time_scale,
                           on_event=None if args.quiet else _print_event)
    master.controller.warm_up()
    console, console_address = None, None
    if args.console is not None:
        from .execution.console import Console
        from .execution.live import operator_names

        console_address = _console_address(args.console)
        console = Console(operator_names(plan))

    def connected() -> None:
        if console is not None:
            _print_console(console)
        if not args.quiet:
            print(f"VDA 5050 master control on {link} ({master.topics.topic('+', '#')}); waiting for AGVs: {', '.join(master.waiting_for)}", flush=True)

    result = asyncio.run(run_master(master, link, connect_timeout=args.connect_timeout, on_connected=connected,
                                    console=console, console_address=console_address))
    code = _print_result(result, plan)
    for report in master.reports:
        print(f"  safety: {report}", flush=True)
    # The master's safety faults (a state no honest AGV sends: forged, replayed, past what was
    # released) are violations too: the record they would have written cannot be believed.
    faults = tuple(f"safety fault: {report}" for report in master.reports)
    if master.rejected:
        print(f"  {master.rejected} malformed or foreign messages ignored", flush=True)
    return _judge_realised(plan, master.realised_policies(), result, "the AGVs", args.trace, code,
                           faults=faults, stats={"transport": "VDA 5050", "safety": master.reports})


def _judge_realised(plan, policies, result, who: str, trace: str | None, code: int, *, faults: tuple = (), stats: dict | None = None) -> int:
    """The independent check of a run as the robots reported it: capacity, supervision and
    (bodies) collisions, printed in one line; the realised run written to ``trace``; exit 4
    when the run broke the plan's promises."""
    from .execution.simulate import executed_plan, realised_collisions, realised_violations

    violations, _ = realised_violations(plan, policies, result.attention)
    violations = tuple(violations) + tuple(faults)
    collisions, closest = realised_collisions(plan, policies)
    print(f"realised run (as {who} reported it): {len(violations)} violations"
          + ("" if plan.robot_radius is None else f", {len(collisions)} collisions" + ("" if closest is None else f" (closest approach {closest:.3f})"))
          + ("" if not violations + collisions else ": " + "; ".join((violations + collisions)[:3])), flush=True)
    violations = violations + tuple(collisions)
    if trace is not None:
        write_plan(executed_plan(plan, policies, result, stats={**(stats or {}), "violations": violations}), trace)
        print(f"realised run written to {trace}", flush=True)
    return EXIT_INTERNAL if violations else code


def cmd_broker(args: argparse.Namespace) -> int:
    import asyncio
    import signal

    from .execution.links import parse_address
    from .execution.vda5050.mqtt import serve_broker

    _setup_logging()
    if args.print_acl:
        from .execution.vda5050.security import builtin_acl_text

        print(builtin_acl_text(args.interface_name, args.master_username), end="", flush=True)
        return EXIT_OK
    if args.add_user is not None:
        return _broker_add_user(args)
    policy = _broker_policy(args)
    host, port = parse_address(args.listen)
    if policy.acl is None:
        print("attnplan: warning: --allow-anonymous: no authentication and no ACL, anyone who can reach the broker can steer the AGVs "
              "(give it --password-file outside demos on loopback)", file=sys.stderr, flush=True)
    elif not _is_loopback(host) and args.tls_cert is None:
        print(f"attnplan: warning: --listen {host} is not a loopback address and the broker has no TLS: passwords and orders "
              "cross the network in the clear (add --tls-cert and --tls-key)", file=sys.stderr, flush=True)

    async def serve() -> dict[str, int]:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for number in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(number, stop.set)

        def listening(bound_host: str, bound_port: int) -> None:
            print(f"broker listening on {bound_host}:{bound_port}", flush=True)

        tls = None if args.tls_cert is None else (args.tls_cert, args.tls_key)
        return await serve_broker(host, port, policy=policy, drop=args.drop, seed=args.seed, tls=tls, client_ca=args.tls_ca,
                                  on_listening=listening, stop=stop)

    counts = asyncio.run(serve())
    if args.drop > 0:
        total = counts["dropped"] + counts["passed"]
        print(f"broker: dropped {counts['dropped']} of {total} best-effort messages", flush=True)
    return EXIT_OK


def _broker_policy(args: argparse.Namespace):
    """What ``attnplan broker`` enforces, from its options; secure unless told otherwise: no
    password file, no client CA and no --allow-anonymous is an error, not an open broker."""
    from .execution.vda5050.messages import Topics
    from .execution.vda5050.security import BrokerPolicy, builtin_acl, load_acl, load_password_file

    if args.allow_anonymous and (args.password_file or args.acl_file or args.tls_ca):
        raise InputError("--allow-anonymous is the open broker of demos (no passwords, no ACL): "
                         "it does not go with --password-file, --acl-file or --tls-ca")
    if not args.allow_anonymous and args.password_file is None and args.tls_ca is None:
        raise InputError("attnplan broker needs --password-file F (make one with --add-user NAME) or client certificates "
                         "(--tls-ca), or --allow-anonymous for an open broker on loopback")
    if (args.tls_cert is None) != (args.tls_key is None):
        raise InputError("--tls-cert and --tls-key go together (the broker's certificate and its key)")
    if args.tls_ca is not None and args.tls_cert is None:
        raise InputError("--tls-ca (client certificates) needs TLS: add --tls-cert and --tls-key")
    for option, path in (("--tls-cert", args.tls_cert), ("--tls-key", args.tls_key), ("--tls-ca", args.tls_ca)):
        if path is not None and not os.path.isfile(path):
            raise InputError(f"{option} {path}: no such file")
    try:
        Topics(args.interface_name, "attnplan")
    except ValueError as exc:
        raise InputError(str(exc)) from None
    if args.allow_anonymous:
        return BrokerPolicy(allow_anonymous=True, max_message_size=args.max_message_size)
    passwords = None if args.password_file is None else load_password_file(args.password_file)
    if passwords == {}:
        raise InputError(f"{args.password_file}: no users (add one with attnplan broker --add-user NAME --password-file F)")
    acl = load_acl(args.acl_file) if args.acl_file is not None else builtin_acl(args.interface_name, args.master_username)
    return BrokerPolicy(passwords=passwords, acl=acl, client_certificates=args.tls_ca is not None, max_message_size=args.max_message_size)


def _broker_add_user(args: argparse.Namespace) -> int:
    """``attnplan broker --add-user NAME --password-file F``: the password from
    $ATTNPLAN_MQTT_PASSWORD or the first line of stdin (never argv, which others can read)."""
    from .execution.vda5050.security import add_user

    if args.password_file is None:
        raise InputError("--add-user NAME needs --password-file F (the file to write)")
    password = os.environ.get("ATTNPLAN_MQTT_PASSWORD")
    if not password:
        if sys.stdin is None or sys.stdin.isatty():
            import getpass

            password = getpass.getpass(f"password for {args.add_user}: ")
        else:
            password = sys.stdin.readline().rstrip("\r\n")
    new = add_user(args.password_file, args.add_user, password)
    print(f"{'added' if new else 'changed the password of'} user {args.add_user} in {args.password_file}", flush=True)
    return EXIT_OK


def _is_loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: it may resolve to anything
        return False


def cmd_robot(args: argparse.Namespace) -> int:
    import asyncio

    import numpy as np

    from .execution.authentication import read_secret
    from .execution.links import SerialChannel, open_serial, parse_address, run_robot_serial, run_robot_tcp
    from .execution.sessions import RobotSession

    _setup_logging()
    if args.mqtt is not None:
        return _robot_mqtt(args)
    secret = read_secret(args.secret_file)
    session = RobotSession(
        args.name, secret, _faults(args), np.random.default_rng(args.seed), state_file=args.state_file, shared_channel=args.serial is not None
    )
    if args.serial is not None:
        run_robot_serial(session, SerialChannel(open_serial(args.serial, args.baud)), give_up=args.retry_for)
    else:
        host, port = parse_address(args.connect)
        if port == 0:
            raise InputError("--connect: port 0 is not a port to connect to")
        asyncio.run(run_robot_tcp(session, host, port, retry_for=args.retry_for))
    if not args.quiet:
        pose = session.agent.pose if session.agent is not None else None
        print(f"robot {args.name}: mission finished" + ("" if pose is None else f" at waypoint {pose.waypoint} (arc length {pose.position:.3f})"), flush=True)
    return EXIT_OK


def _robot_mqtt(args: argparse.Namespace) -> int:
    """A simulated VDA 5050 AGV through an MQTT broker."""
    import asyncio

    import numpy as np

    from .execution.vda5050.agv import SimulatedAgv
    from .execution.vda5050.mqtt import run_agv

    if args.serial is not None:
        raise InputError("--mqtt and --serial: choose one way to reach the controller")
    link = _broker_link(args)
    try:
        agv = SimulatedAgv(args.name, _vda_topics(args), _faults(args), np.random.default_rng(args.seed), state_file=args.state_file,
                           time_scale=args.time_scale)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    asyncio.run(run_agv(agv, link, retry_for=args.retry_for, linger=args.linger))
    if agv.cancelled:
        print(f"AGV {args.name}: order cancelled by master control at node {agv.last_node_id or '(none)'}", flush=True)
        return EXIT_EXECUTION
    if not args.quiet:
        print(f"AGV {args.name}: order driven to its end at node {agv.last_node_id}", flush=True)
    return EXIT_OK


def _add_execution_commands(commands) -> None:
    fault = argparse.ArgumentParser(add_help=False)
    fault.add_argument("--speed-noise", type=_number(float, lambda v: math.isfinite(v) and v >= 0, ">= 0"), default=0.0, metavar="F",
                       help="sigma of the log speed factor per step (default 0: as planned)")
    fault.add_argument("--stall-prob", type=_fraction, default=0.0, metavar="F", help="chance per step of a stall of 1..10 plan seconds (default 0)")
    fault.add_argument("--failure-prob", type=_fraction, default=0.0, metavar="F", help="chance per step that a robot loses the line for good (default 0)")
    control = argparse.ArgumentParser(add_help=False)
    control.add_argument("--replan-threshold", type=_number(float, lambda v: math.isfinite(v) and v >= 0, ">= 0"), default=5.0, metavar="S",
                         help="re-plan the rest of the mission when a robot is this many plan seconds late (default 5; 0: never)")
    control.add_argument("--replan-solver", choices=("greedy", "auto", "exact"), default="greedy",
                         help="solver of the re-plans (default greedy); the controller waits for it")
    control.add_argument("--replan-time-limit", type=_positive_float, default=0.05, metavar="S",
                         help="wall seconds per re-plan (default 0.05)")
    control.add_argument("--stall-timeout", type=_positive_float, default=30.0, metavar="S",
                         help="declare a robot failed after this many plan seconds without progress (default 30)")
    control.add_argument("--ack-timeout", type=_positive_float, default=0.25, metavar="S",
                         help="resend a command or query a robot after this many plan seconds without answer (default 0.25)")
    control.add_argument("--confirm", action="store_true",
                         help="a granted operator must confirm (\"I'm watching\") before the robot enters its segment")
    control.add_argument("--confirm-timeout", type=_positive_float, default=10.0, metavar="S",
                         help="with --confirm: offer another operator after this many plan seconds without confirmation (default 10)")
    control.add_argument("--shift-grace", type=_number(float, lambda v: math.isfinite(v) and v >= 0, ">= 0"), default=5.0, metavar="S",
                         help="named operators may take a stay planned to end up to S plan seconds after their shift (default 5)")
    control.add_argument("--console", metavar="HOST:PORT",
                         help="serve the live operator console here (a page per operator, each behind its own token)")

    sim = commands.add_parser("simulate", parents=[fault, control], help="run a plan through the controller and simulated robots",
                              epilog="docs: docs/executing.md; comparing plans: docs/robustness-and-dynamics.md; "
                                     "--confirm and --console: docs/operators.md")
    sim.add_argument("plan", nargs="+", help="plan file(s) (from attnplan solve); several are compared side by side")
    sim.add_argument("--runs", type=_positive_int, default=1)
    sim.add_argument("--message-loss", type=_loss, default=0.0, metavar="F", help="chance that any one message is lost (default 0)")
    sim.add_argument("--seed", type=_seed, default=0)
    sim.add_argument("--trace", metavar="FILE", help="write run 1 as a plan file (realised policies and supervision)")
    sim.add_argument("--json", action="store_true", help="print one JSON object")
    sim.add_argument("--confirm-delay", metavar="DIST",
                     help="simulated operators confirm after this delay (implies --confirm): seconds, lognormal:MEDIAN,SIGMA or uniform:LO,HI")
    sim.add_argument("--confirm-miss", type=_fraction, default=0.0, metavar="F", help="chance that an operator never answers an offer (default 0)")
    sim.add_argument("--time-scale", type=_positive_float, default=1.0, metavar="S", help="with --console: wall seconds per plan second (default 1)")
    sim.add_argument("--linger", type=_number(float, lambda v: math.isfinite(v) and v >= 0, ">= 0"), default=5.0, metavar="S",
                     help="with --console: keep the pages up this many seconds after the mission (default 5)")
    sim.add_argument("--workers", type=_positive_int, default=1, metavar="N",
                     help="run the runs on N processes (default 1); the same results whatever N")
    sim.add_argument("--run-time-limit", type=_number(float, lambda v: math.isfinite(v) and v >= 0, ">= 0"), default=300.0, metavar="S",
                     help="stop a run still going after S wall seconds and report it (default 300; 0: no limit)")
    sim.add_argument("-q", "--quiet", action="store_true", help="no progress bar; with --console, print only the final report")
    sim.set_defaults(run=cmd_simulate, flag_hints=SIMULATE_HINTS)

    # How a controller and its robots reach each other, besides TCP: the same for both.
    link = argparse.ArgumentParser(add_help=False)
    link.add_argument("--serial", metavar="DEVICE", help="use this serial port (radio modem) instead of TCP")
    link.add_argument("--baud", type=_positive_int, default=115200)
    link.add_argument("--secret-file", metavar="PATH", help="file holding the shared secret (default: $ATTNPLAN_SECRET)")
    # VDA 5050 over MQTT (instead of TCP or serial): the same for both.
    mqtt = argparse.ArgumentParser(add_help=False)
    mqtt.add_argument("--mqtt", metavar="HOST:PORT", help="speak VDA 5050 through the MQTT broker here (e.g. attnplan broker, Mosquitto)")
    mqtt.add_argument("--interface-name", default="uagv", help="VDA 5050 interfaceName, the topics' first level (default uagv)")
    mqtt.add_argument("--manufacturer", default="attnplan", help="VDA 5050 manufacturer of the AGVs (default attnplan)")
    mqtt.add_argument("--mqtt-username", metavar="NAME", help="broker username")
    mqtt.add_argument("--mqtt-password-file", metavar="PATH", help="file holding the broker password (default: $ATTNPLAN_MQTT_PASSWORD)")
    mqtt.add_argument("--mqtt-tls", action="store_true", help="TLS to the broker, verified with the system's CAs")
    mqtt.add_argument("--mqtt-ca", metavar="PATH", help="TLS to the broker, verified with this CA file")
    mqtt.add_argument("--mqtt-cert", metavar="PATH", help="client certificate for mutual TLS (with --mqtt-key)")
    mqtt.add_argument("--mqtt-key", metavar="PATH", help="the client certificate's key")
    mqtt.add_argument("--mqtt-max-message-size", type=_number(int, lambda v: 1024 <= v <= 256 << 20, "1024..268435456"), default=1 << 20,
                      metavar="BYTES", help="drop received messages larger than this unread, refuse to send them (default 1048576)")
    ctl = commands.add_parser("controller", parents=[control, link, mqtt], help="execute a plan over TCP, serial or VDA 5050 (MQTT) with robot processes",
                              epilog="docs: docs/executing.md (TCP, serial); --mqtt: docs/vda5050.md; --confirm and --console: docs/operators.md")
    ctl.add_argument("plan", help="plan file (from attnplan solve)")
    ctl.add_argument("--listen", default="127.0.0.1:7000", metavar="HOST:PORT", help="default 127.0.0.1:7000 (port 0: any free port)")
    ctl.add_argument("--time-scale", type=_positive_float, default=1.0, metavar="S", help="wall seconds per plan second (default 1)")
    ctl.add_argument("--connect-timeout", type=_positive_float, default=60.0, metavar="S", help="seconds to wait for all robots (default 60)")
    ctl.add_argument("--trace", metavar="FILE", help="write the realised run, as the robots or AGVs reported it, as a plan file (show --compare)")
    ctl.add_argument("-q", "--quiet", action="store_true", help="print only the final report")
    ctl.set_defaults(run=cmd_controller, seed=0, flag_hints=LINK_HINTS)

    bot = commands.add_parser("robot", parents=[fault, link, mqtt], help="run one simulated robot (or, with --mqtt, VDA 5050 AGV) that takes commands from a controller",
                              epilog="docs: docs/executing.md (TCP, serial); --mqtt: docs/vda5050.md")
    bot.add_argument("name", help="the robot's name in the plan")
    bot.add_argument("--connect", default="127.0.0.1:7000", metavar="HOST:PORT", help="the controller (default 127.0.0.1:7000)")
    bot.add_argument("--state-file", metavar="PATH", help="keep the robot's pose here, to resume after a restart")
    bot.add_argument("--seed", type=_seed, default=0)
    bot.add_argument("--time-scale", type=_positive_float, default=1.0, metavar="S",
                     help="with --mqtt: the controller's wall seconds per plan second, for the plan seconds of --stall-prob's stalls "
                          "(default 1; over TCP the controller tells the robot)")
    bot.add_argument("--retry-for", type=_positive_float, default=30.0, metavar="S", help="keep trying to reach the controller this long (default 30)")
    bot.add_argument("--linger", type=_number(float, lambda v: math.isfinite(v) and v >= 0, ">= 0"), default=5.0, metavar="S",
                     help="with --mqtt: keep reporting S seconds after the order is driven (default 5; a lost last state is sent again)")
    bot.add_argument("-q", "--quiet", action="store_true")
    bot.set_defaults(run=cmd_robot, flag_hints=LINK_HINTS)

    broker = commands.add_parser("broker", help="run an embedded MQTT broker (amqtt) for VDA 5050, with passwords and ACLs",
                                 epilog="docs: docs/vda5050.md")
    broker.add_argument("--listen", default="127.0.0.1:1883", metavar="HOST:PORT", help="default 127.0.0.1:1883 (port 0: any free port)")
    broker.add_argument("--password-file", metavar="F", help="Mosquitto password file (username:$7$... lines, mosquitto_passwd or --add-user)")
    broker.add_argument("--acl-file", metavar="F", help="Mosquitto acl_file (default: the built-in ACL, see --print-acl)")
    broker.add_argument("--allow-anonymous", action="store_true", help="no authentication and no ACL: an open broker, for demos on loopback")
    broker.add_argument("--master-username", default="master", metavar="NAME",
                        help="the built-in ACL's master control, who alone writes order and instantActions (default master)")
    broker.add_argument("--interface-name", default="uagv", help="VDA 5050 interfaceName of the built-in ACL's topics (default uagv)")
    broker.add_argument("--max-message-size", type=_number(int, lambda v: 1024 <= v <= 256 << 20, "1024..268435456"), default=1 << 20, metavar="BYTES",
                        help="a larger publish closes its sender's connection unread (default 1048576)")
    broker.add_argument("--tls-cert", metavar="F", help="TLS: the broker's certificate (with --tls-key)")
    broker.add_argument("--tls-key", metavar="F", help="TLS: the certificate's key")
    broker.add_argument("--tls-ca", metavar="F", help="require client certificates signed by this CA; a certificate's common name is its username")
    broker.add_argument("--add-user", metavar="NAME", help="set NAME's password in --password-file (from $ATTNPLAN_MQTT_PASSWORD or stdin) and exit")
    broker.add_argument("--print-acl", action="store_true", help="print the built-in ACL (a Mosquitto acl_file) and exit")
    broker.add_argument("--drop", type=_fraction, default=0.0, metavar="F", help="lose this share of the best-effort (QoS 0) messages (default 0)")
    broker.add_argument("--seed", type=_seed, default=0)
    broker.set_defaults(run=cmd_broker)

class RunsProgressBar:
    """A progress bar on stderr (sweeps, simulations): runs done/total, runs per second, ETA.
    Redrawn in place on a terminal; elsewhere (logs, CI) one line at most every ``every``
    seconds, and the last. Nothing at all for the first ``silent`` seconds: a short job
    needs no bar."""

    def __init__(self, stream: TextIO, *, every: float = 10.0, width: int = 24, silent: float = 0.0) -> None:
        self.stream, self.every, self.width, self.silent = stream, every, width, silent
        self.tty = stream.isatty()
        self.last_print = -math.inf
        self.drawn = False

    def __call__(self, progress) -> None:
        now = time.monotonic()
        last = progress.done >= progress.total
        if progress.elapsed < self.silent:
            return
        if not self.tty and not last and now - self.last_print < self.every:
            return
        self.last_print = now
        filled = int(self.width * progress.done / progress.total) if progress.total else self.width
        rate = progress.finished_now / progress.elapsed if progress.elapsed > 0 else 0.0
        eta = (progress.total - progress.done) / rate if rate > 0 else math.nan
        line = (
            f"[{'#' * filled}{'.' * (self.width - filled)}] {progress.done}/{progress.total} runs"
            f"  {rate:.2f} runs/s  ETA {_clock(eta)}"
            + (f"  ({progress.skipped} stored before)" if progress.skipped else "")
            + (f"  {progress.failed} failed" if progress.failed else "")
        )
        if self.tty:
            self.stream.write("\r\033[K" + line)
            self.drawn = True
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def finish(self) -> None:
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()
            self.drawn = False


def _clock(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--:--"
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    return f"{hours}:{rest // 60:02d}:{rest % 60:02d}" if hours else f"{rest // 60}:{rest % 60:02d}"


LIFELONG_KEYS = (
    "tasks_finished", "throughput_per_hour", "latency_p50", "latency_p95", "operator_utilisation", "waiting_for_operator",
    "plan_time_p50", "plan_time_p99", "plan_time_max", "collisions", "violations",
)


def cmd_lifelong(args: argparse.Namespace) -> int:
    """Runs of a lifelong problem (and, with --baselines, the three baselines on the same seeds)."""
    import json
    import statistics

    from .lifelong.problem import load_lifelong
    from .lifelong.run import MODE_TEXT, checked_run, write_run

    problem = load_lifelong(args.problem)
    modes = ["attention"] + (["unlimited", "unaware", "pibt"] if args.baselines else [])
    results: dict[str, list[dict]] = {}
    first_record = None
    for mode in modes:
        for k in range(args.runs):
            started = time.monotonic()

            def progress(tick: int, finished: int, mode=mode, k=k, started=started) -> None:
                if not args.quiet:
                    rate = finished * 3600.0 / tick if tick else 0.0
                    print(f"\r  {mode} run {k + 1}/{args.runs}  tick {tick:,}/{args.duration:,}  tasks {finished:,}  {rate:,.0f} tasks/h  "
                          f"{time.monotonic() - started:.0f} s", end="", file=sys.stderr, flush=True)

            run = checked_run(problem, args.duration, seed=args.seed + k, mode=mode, plan_time_limit=args.plan_time_limit, progress=progress)
            if not args.quiet:
                print(file=sys.stderr, flush=True)
            results.setdefault(mode, []).append(run.metrics)
            if first_record is None:
                first_record = run.record
    if args.output:
        write_run(first_record, args.output)

    def summary(runs: list[dict]) -> dict:
        out = {}
        for key in LIFELONG_KEYS:
            values = [r[key] for r in runs if r[key] is not None]
            out[key] = (statistics.median(values) if len(values) > 1 else values[0]) if values else None
        return out

    mine = summary(results["attention"])
    if args.json:
        data = {**mine, "runs": args.runs, "duration": args.duration, "per_run": results["attention"]}
        if args.baselines:
            data["baselines"] = {mode: summary(results[mode]) for mode in modes[1:]}
        print(json.dumps(data))
    else:
        rows = [("attention", mine)] + [(mode, summary(results[mode])) for mode in modes[1:]]
        print(f"{args.problem}: {problem.robots} robots, {problem.operators} operator(s), {args.duration:,} s"
              + (f", median of {args.runs} runs" if args.runs > 1 else ""))
        for mode, m in rows:
            latency = "-" if m["latency_p50"] is None else f"{m['latency_p50']:.0f}/{m['latency_p95']:.0f} s"
            print(f"  {MODE_TEXT[mode]}: {m['tasks_finished']:,} tasks, {m['throughput_per_hour']:,.0f} tasks/h, latency p50/p95 {latency}, "
                  f"operators busy {100 * m['operator_utilisation']:.0f}%, waiting for an operator {m['waiting_for_operator']:,} robot-s, "
                  f"planning p99 {1000 * m['plan_time_p99']:.1f} ms (max {1000 * m['plan_time_max']:.1f}), "
                  f"{m['collisions']} collisions, {m['violations']} violations")
        if args.output:
            print(f"run written to {args.output}")
    return EXIT_EXECUTION if any(m["collisions"] or m["violations"] for runs in results.values() for m in runs) else EXIT_OK


def cmd_sweep(args: argparse.Namespace) -> int:
    import signal

    from .experiments.engines import preflight
    from .experiments.store import open_store
    from .experiments.sweep import SweepInterrupted, expand_runs, load_sweep, resolve_config, run_sweep

    # Everything that can be refused is refused before the database is opened (or created).
    config = load_sweep(resolve_config(args.config))
    runs = expand_runs(config)
    preflight(args.engine, workers=args.workers, scheduler=args.scheduler)
    printer = None if args.quiet else RunsProgressBar(sys.stderr)

    def terminate(signum, frame):  # SIGTERM (a batch scheduler's stop) ends like Ctrl-C
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        with open_store(args.db) as store:
            try:
                outcome = run_sweep(config, store, engine=args.engine, workers=args.workers, scheduler=args.scheduler,
                                    retry_failed=args.retry_failed, progress=printer, runs=runs)
            except SweepInterrupted as stop:
                if printer:
                    printer.finish()
                print(
                    f"attnplan: interrupted; {stop.stored} of {stop.total} runs are stored in {args.db}; "
                    "run the same command again to resume",
                    file=sys.stderr,
                )
                return EXIT_INTERRUPTED
    finally:
        signal.signal(signal.SIGTERM, previous)
    if printer:
        printer.finish()
    if not args.quiet:
        print(
            f"sweep {config.name}: {outcome.total} runs, {outcome.skipped} already stored, {outcome.stored} new "
            f"({outcome.failed} failed)"
            + (f", {outcome.stored_elsewhere} stored meanwhile by another driver" if outcome.stored_elsewhere else "")
            + f" in {outcome.seconds:.1f} s; results in {args.db}"
        )
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    from .experiments.report import savings_csv, savings_table, summarize, summary_csv, summary_markdown, write_report
    from .experiments.store import open_store

    with open_store(args.db, create=False) as store:
        names = store.sweeps()
        if args.sweep is not None and args.sweep not in names:
            raise InputError(f"{args.db}: no sweep named {args.sweep!r}; stored: {', '.join(names) or 'none'}")
        runs = store.runs(args.sweep)
    if not runs:
        raise InputError(f"{args.db}: no runs stored" + (f" for sweep {args.sweep!r}" if args.sweep else ""))
    title = f"Sweep {args.sweep}" if args.sweep else f"Sweeps {', '.join(names)}"
    if args.output is not None:
        folder = Path(args.output)
        if folder.exists() and not folder.is_dir():
            raise InputError(f"{folder}: is not a folder")
        if not folder.is_dir():
            raise InputError(f"{folder}: folder does not exist")
        written = write_report(runs, folder, title=title, figures=not args.no_figures, force=args.force)
    groups, savings = summarize(runs), savings_table(runs)
    if args.format == "csv":
        print(summary_csv(groups), end="")
        if savings:
            print()
            print(savings_csv(savings), end="")
    else:
        print(summary_markdown(groups, savings, title=title), end="")
    if args.output is not None:
        print(f"written: {', '.join(str(p) for p in written)}", file=sys.stderr)
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="attnplan",
        description="Plan multi-robot missions so that p operators can supervise every critical segment.",
        epilog="docs: README.md (start here), then one page per road in docs/; COMMAND --help names its page",
    )
    parser.add_argument("--version", action="version", version=f"attnplan {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    solve_parser = commands.add_parser(
        "solve", help="compute a plan for a problem file",
        epilog="docs: docs/scheduling.md (solvers); workspaces and --replan: docs/workspaces.md; robots with bodies: "
        "docs/shared-maps.md; --margin and --robust: docs/robustness-and-dynamics.md; files: docs/formats.md",
    )
    solve_parser.add_argument("problem", help="problem file (YAML, or JSON by extension)")
    solve_parser.add_argument("-o", "--output", help="write the plan (JSON) here")
    solve_parser.add_argument("--solver", choices=SOLVER_NAMES, default="auto", help="default: auto")
    solve_parser.add_argument("--time-limit", type=_positive_float, default=10.0, metavar="S", help="seconds (default 10)")
    solve_parser.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    solve_parser.add_argument("--workers", type=_positive_int, help="exact: CP-SAT search workers (default 8)")
    solve_parser.add_argument("--samples", type=_positive_int, help="rrt: samples to draw (default 25000, the paper's)")
    solve_parser.add_argument("--steer", type=_positive_float, metavar="S", help="rrt: longest edge (default: a quarter of the longest trajectory)")
    solve_parser.add_argument("--gamma", type=_positive_float, help="rrt: rewiring radius = min(steer, gamma (log n / n)^(1/d)) (default: twice the longest trajectory)")
    solve_parser.add_argument("--goal-bias", type=_fraction, metavar="F", help="rrt: share of samples at the goal (default 0.05)")
    solve_parser.add_argument("--metric", choices=("time", "euclidean"), help="rrt: edge cost, time (makespan, default) or the paper's euclidean")
    solve_parser.add_argument("--edge-test", choices=("exact", "box"), help="rrt: exact edge test (default) or the paper's bounding box")
    solve_parser.add_argument("--save-tree", metavar="FILE", help="rrt: write the tree (JSON) for plotting")
    solve_parser.add_argument("--resolution", type=_positive_float, help="lattice: cut every this many length units (default 1)")
    solve_parser.add_argument(
        "--replan", choices=REPLAN_MODES,
        help="workspace problems: none = shortest paths, robots wait for operators; joint (default) = re-route robots "
        "around dangerous regions when that ends the mission earlier; paper = the paper's Algorithm 4 (Attention RRT* judges); "
        "sipp = its loop with SIPP and the solver",
    )
    reserve = solve_parser.add_argument_group("plans that survive reality (docs/robust.md)")
    reserve.add_argument("--margin", type=_margin, metavar="S|P%",
                         help="pad every stay's supervision by S seconds (or P%% of the stay) on both sides")
    reserve.add_argument("--robust", action="store_true", help="plan for speed noise: stays hold without re-planning with probability --quantile")
    reserve.add_argument("--speed-noise", type=_noise, metavar="F", help="--robust: sigma of the log speed factor per step, as simulate's")
    reserve.add_argument("--stall-prob", type=_fraction, metavar="F", help="--robust: chance per step of a stall of 1..10 s (default 0)")
    reserve.add_argument("--quantile", type=_quantile, metavar="Q", help="--robust: wanted probability (default 0.95)")
    reserve.add_argument("--scenarios", type=_positive_int, metavar="N", help="--robust: speed scenarios sampled (default 1000)")
    solve_parser.add_argument("--table", action="store_true", help="list every robot in the summary, however many")
    solve_parser.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    solve_parser.set_defaults(run=cmd_solve)

    generate_parser = commands.add_parser(
        "generate", help="write a random workspace scenario (the paper's Section V), or one from a Moving AI .scen file",
        epilog="docs: docs/workspaces.md; --map and --scen, robots with bodies: docs/shared-maps.md",
    )
    generate_parser.add_argument("--robots", type=_positive_int, help="robots of a random scenario")
    generate_parser.add_argument("--operators", type=_number(int, lambda v: v >= 0, ">= 0"), required=True)
    generate_parser.add_argument("--size", type=_size, default=(40, 40), metavar="WxH", help="grid size (default 40x40)")
    generate_parser.add_argument("--map", help="a Moving AI .map file (with --scen and --agents)")
    generate_parser.add_argument("--scen", help="a Moving AI .scen file: its first --agents rows become the robots")
    generate_parser.add_argument("--agents", type=_positive_int, help="how many rows of --scen")
    generate_parser.add_argument(
        "--dangerous", type=_number(int, lambda v: v >= 0, ">= 0"), help="dangerous rectangles (default 4; 0 with --scen)"
    )
    generate_parser.add_argument("--obstacles", type=_number(int, lambda v: v >= 0, ">= 0"), default=4, help="blocked rectangles (default 4)")
    generate_parser.add_argument("--connectivity", type=int, choices=(4, 8), default=8)
    generate_parser.add_argument(
        "--collisions", action=argparse.BooleanOptionalAction, default=True,
        help="robots are bodies kept apart (default; no two share a start or a goal cell); "
        "--no-collisions: the paper's robots, which may drive through each other",
    )
    generate_parser.add_argument("--seed", type=_seed, default=0)
    generate_parser.add_argument("-o", "--output", required=True, help="scenario file to write (YAML, or JSON by extension)")
    generate_parser.add_argument("-q", "--quiet", action="store_true")
    generate_parser.set_defaults(run=cmd_generate)

    experiment_parser = commands.add_parser("experiment", help="run an experiment protocol", epilog="docs: docs/sweeps.md")
    experiments = experiment_parser.add_subparsers(dest="experiment", required=True, metavar="EXPERIMENT")
    table1 = experiments.add_parser("table1", help="the paper's Table I (the shipped table1 sweep): re-planning savings over 2/4/8 robots and 1/2/4/8 operators",
                                    epilog="docs: docs/workspaces.md (Table I), docs/sweeps.md (the table1 sweep)")
    table1.add_argument("--environments", type=_positive_int, default=10, help="random environments per cell (default 10, the paper's)")
    table1.add_argument("--robots", type=_positive_int, nargs="+", default=[2, 4, 8])
    table1.add_argument("--operators", type=_positive_int, nargs="+", default=[1, 2, 4, 8])
    table1.add_argument("--size", type=_size, default=(40, 40), metavar="WxH")
    table1.add_argument("--samples", type=_positive_int, default=25_000, help="Attention RRT* samples (default 25000, the paper's)")
    table1.add_argument("--time-limit", type=_positive_float, default=10.0, metavar="S", help="seconds per scheduling call")
    table1.add_argument("--seed", type=_seed, default=0, help="environment k of a cell is seed SEED + k (default 0)")
    table1.add_argument("--workers", type=_positive_int, help="worker processes (default: one per core)")
    table1.add_argument("-o", "--output", default=".", help="folder for table1.md, table1.csv, table1.png and table1.sqlite (default: here)")
    table1.add_argument("-q", "--quiet", action="store_true")
    table1.set_defaults(run=cmd_table1)

    sweep = experiments.add_parser(
        "sweep", help="run every combination of a grid of scenarios x solvers x seeds into a results database (resumable)",
        epilog="docs: docs/sweeps.md",
    )
    sweep.add_argument("config", help="sweep configuration (YAML), or the name of a shipped one: table1")
    sweep.add_argument("--engine", choices=("local", "dask"), default="local", help="local process pool (default) or dask.distributed")
    sweep.add_argument("--scheduler", metavar="ADDRESS", help="dask: a running scheduler, e.g. tcp://host:8786 (default: a LocalCluster)")
    sweep.add_argument("--workers", type=_positive_int, help="worker processes (default: one per core); with dask, of the LocalCluster")
    sweep.add_argument("--db", default="results.sqlite", help="results database (SQLite; default results.sqlite)")
    sweep.add_argument("--retry-failed", action="store_true", help="run again the runs stored as failed (default: a failure is a result)")
    sweep.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no summary")
    sweep.set_defaults(run=cmd_sweep, flag_hints=SWEEP_HINTS)
    report = experiments.add_parser("report", help="summary tables and figures of a results database", epilog="docs: docs/sweeps.md")
    report.add_argument("--db", default="results.sqlite", help="results database (default results.sqlite)")
    report.add_argument("--sweep", help="only this sweep's runs (default: every run stored)")
    report.add_argument("--format", choices=("markdown", "csv"), default="markdown", help="what to print (default markdown)")
    report.add_argument("-o", "--output", metavar="FOLDER", help="also write summary.md, summary.csv, savings.csv and figures here")
    report.add_argument("--no-figures", action="store_true", help="with -o: tables only")
    report.add_argument("--force", action="store_true", help="with -o: write even into a folder whose report files attnplan did not write")
    report.set_defaults(run=cmd_report, flag_hints=REPORT_HINTS)

    show_parser = commands.add_parser("show", help="draw a plan: figures (.png/.svg/.pdf), an animation (.gif) or an interactive page (.html)",
                                      epilog="docs: docs/figures.md")
    show_parser.add_argument("plan", help="plan file (JSON) written by solve, or a lifelong run's record (with --problem)")
    show_parser.add_argument("--problem", help="its problem file: draws the map of a workspace problem")
    show_parser.add_argument("-o", "--output", help="file to write; the extension picks the format (default: the plan's name with .png)")
    show_parser.add_argument("--what", nargs="+", choices=VIEWS, metavar="VIEW",
                             help=f"views for .png/.svg/.pdf, any of {', '.join(VIEWS)} (default: every view that applies)")
    show_parser.add_argument("--tree", help="an Attention RRT* tree saved by solve --save-tree (adds the tree view)")
    show_parser.add_argument("--compare", metavar="PLAN", help="a second plan of the same robots, e.g. a realised run: adds the compare view (both timelines)")
    show_parser.add_argument("-q", "--quiet", action="store_true")
    show_parser.set_defaults(run=cmd_show)

    lifelong = commands.add_parser(
        "lifelong", help="run a fleet whose tasks keep arriving (LoRR problem files or attnplan's lifelong YAML)",
        epilog="docs: docs/lifelong.md",
    )
    lifelong.add_argument("problem", help="a LoRR 2026 problem file (.json) or a lifelong YAML")
    lifelong.add_argument("--duration", type=_number(int, lambda v: v >= 1, ">= 1"), required=True, metavar="T", help="seconds (ticks) to run")
    lifelong.add_argument("--seed", type=int, default=0)
    lifelong.add_argument("--runs", type=_number(int, lambda v: v >= 1, ">= 1"), default=1, help="runs on seeds SEED, SEED+1, ... (medians reported)")
    lifelong.add_argument("--plan-time-limit", type=_number(float, lambda v: v > 0, "> 0"), default=1.0, metavar="S",
                          help="planning budget per call (default 1 s, as LoRR); calls past it are counted")
    lifelong.add_argument("--baselines", action="store_true", help="also run (a) unlimited operators, (b) operator-unaware planning, (c) plain PIBT")
    lifelong.add_argument("--json", action="store_true", help="print one JSON object")
    lifelong.add_argument("-o", "--output", metavar="RUN", help="write run 1's record here (check it with: attnplan check PROBLEM RUN)")
    lifelong.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    lifelong.set_defaults(run=cmd_lifelong)

    check_parser = commands.add_parser("check", help="verify a plan (or a lifelong run's record) against its problem (exit 1 if invalid)", epilog="docs: docs/check.md")
    check_parser.add_argument("problem")
    check_parser.add_argument("plan", help="a plan file, or the record of `attnplan lifelong -o RUN`")
    check_parser.add_argument("--margin", type=_margin, metavar="S|P%", help="also require every stay supervised this much before and after (default: the plan's own margin)")
    check_parser.set_defaults(run=cmd_check)
    _add_execution_commands(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``attnplan`` command; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        with _FlagHints(getattr(args, "flag_hints", ())):
            return args.run(args)
    except AttnplanError as exc:
        print(f"attnplan: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("attnplan: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # The reader of our output stopped (`attnplan solve ... | head`): files are already
        # written, so this is no failure; point stdout at /dev/null so the exit stays quiet.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except RecursionError:
        # Input nesting is bounded when files are read (io.MAX_DEPTH); this is the last line
        # of defence, and it must not exit 1, which means "invalid plan" for check.
        print("attnplan: input nested too deeply", file=sys.stderr)
        return EXIT_INPUT
    except Exception as exc:  # a bug: one line by default, the traceback on request
        if os.environ.get("ATTNPLAN_DEBUG"):
            raise
        print(f"attnplan: internal error: {type(exc).__name__}: {_one_line(str(exc))}; please report this bug "
              "(ATTNPLAN_DEBUG=1 shows the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


def _one_line(text: str, limit: int = 300) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
