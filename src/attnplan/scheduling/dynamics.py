"""Robots with acceleration limits: velocity-continuous plans (docs/dynamics.md).

The model: a robot drives time-optimally from rest to rest between the points where it
stops, and it stops only at stop points before its stays, for stay j either at the
segment's start s_j (it then enters from rest) or at its run-up point max(f_{j-1}, s_j -
v^2 / 2A), from where it reaches s_j at full speed (or as fast as the room allows). A plan
chooses per robot which stop points to use (a path through them) and how long to wait at
each. ``solve_dynamic_exact`` solves this model with CP-SAT (one literal per run: stops are
decisions with their time cost); ``retime`` makes an instant-stop plan respect the limits.
The bound is the scheduling bound of the robots' free runs (bounds.py via job_chains): no
motion within the limits crosses any stretch faster, so it holds for every plan, in the
model or not.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

from ortools.sat.python import cp_model

from ..bounds import LowerBound, problem_lower_bound
from ..errors import InputError, NoPlanFoundError
from ..model import Plan, Policy, Problem, Progress, Robot
from .exact import solve_exact
from .jobs import job_chains
from .kinematics import free_run, limits, time_at
from .plans import assign_operators, plan_from_policies, policy_from_starts

# Times in the CP-SAT model are integers of this many per second, rounded outward.
SCALE = 1000


def stop_points(robot: Robot) -> list[tuple[float, str]]:
    """Where the robot may stop, in order: its start, per stay the run-up point and the
    segment's start, its goal (positions merged where they coincide)."""
    a, _ = limits(robot)
    runup = robot.speed * robot.speed / (2 * a)
    points = [(0.0, "start")]
    previous_end = 0.0
    for j, (s, f) in enumerate(robot.critical):
        for x, name in ((max(previous_end, s - runup), f"run-up {j + 1}"), (s, f"entry {j + 1}")):
            if x > points[-1][0] + 1e-9:
                points.append((x, name))
        previous_end = f
    if robot.length > points[-1][0] + 1e-9:
        points.append((robot.length, "goal"))
    return points


@dataclass(frozen=True)
class Run:
    """A rest-to-rest drive from stop point ``a`` to ``b`` (indices into ``stop_points``)."""

    a: int
    b: int
    points: list[tuple[float, float, float]]  # (t, x, v) from (0, x_a, 0)
    stays: list[tuple[int, float, float]]  # (segment, offset of entry, offset of exit)

    @property
    def duration(self) -> float:
        return self.points[-1][0]


def make_run(robot: Robot, stops: list[tuple[float, str]], a: int, b: int) -> Run:
    x0, x1 = stops[a][0], stops[b][0]
    acc, dec = limits(robot)
    points = [(t, x0 + x, v) for t, x, v in free_run(x1 - x0, robot.speed, acc, dec)]
    stays = [
        (j, time_at(points, s), time_at(points, f)) for j, (s, f) in enumerate(robot.critical) if s >= x0 - 1e-9 and f <= x1 + 1e-9
    ]
    return Run(a, b, points, stays)


def _instant_runs(starts: Sequence[float]) -> list[Run]:
    """A robot without limits as one pseudo-run whose stays' entries are its stay starts."""
    return [Run(0, 1, [], [(j, start, 0.0) for j, start in enumerate(starts)])]


def require_dynamics(problem: Problem) -> None:
    """Refuse what the model does not cover yet, with the reason."""
    if problem.switch_time > 0:
        raise InputError("robots with acceleration limits are planned without operator switch times yet (switch_time: 0)")
    if problem.robot_radius is not None:
        raise InputError("robots with acceleration limits cannot share a map with bodies yet")
    for robot in problem.robots:
        if robot.checks:
            raise InputError(f"robot {robot.name}: supervision times and acceleration limits together are not planned yet")


def _instant_robot(robot: Robot) -> bool:
    return robot.acceleration is None


def policy_of_runs(robot: Robot, runs: list[Run], departures: list[float]) -> Policy:
    """The robot's motion: each run from its departure, standing still in between."""
    points: list[tuple[float, float]] = [(0.0, 0.0)]
    speeds: list[float] = [0.0]
    for run, depart in zip(runs, departures, strict=True):
        if depart > points[-1][0] + 1e-12:
            points.append((depart, points[-1][1]))
            speeds.append(0.0)
        for t, x, v in run.points[1:]:
            points.append((depart + t, x))
            speeds.append(v)
    return Policy(tuple(points), tuple(speeds))


def plan_of_runs(problem: Problem, chosen: list[list[Run]], departures: list[list[float]], *, lower_bound: float, solver: str, stats: dict) -> Plan:
    """Assemble the plan: velocity-continuous policies, stays from the runs, operators named."""
    policies, stays = [], []
    for i, (robot, runs, times) in enumerate(zip(problem.robots, chosen, departures, strict=True)):
        if _instant_robot(robot):
            starts = [times[0] + off for run in runs for _, off, _ in run.stays]
            policies.append(policy_from_starts(robot, starts))
            stays += [(i, st, st + (f - s) / robot.speed) for st, (s, f) in zip(starts, robot.critical, strict=True)]
            continue
        policies.append(policy_of_runs(robot, runs, times))
        for run, depart in zip(runs, times, strict=True):
            stays += [(i, depart + entry, depart + exit_) for _, entry, exit_ in run.stays]
    return plan_from_policies(
        problem, policies, lower_bound=lower_bound, status="feasible", solver=solver, stats=stats,
        stays=stays, operator_of_stay=assign_operators(stays, problem.operators),
    )


def _all_runs(problem: Problem) -> list[tuple[list[tuple[float, str]], dict[tuple[int, int], Run]]]:
    """Per robot its stop points and every run between two of them (instant robots: one run)."""
    out = []
    for robot in problem.robots:
        if _instant_robot(robot):
            out.append(([(0.0, "start"), (robot.length, "goal")], {}))
            continue
        stops = stop_points(robot)
        runs = {(a, b): make_run(robot, stops, a, b) for a in range(len(stops)) for b in range(a + 1, len(stops))}
        out.append((stops, runs))
    return out


def solve_dynamic_exact(
    problem: Problem,
    *,
    time_limit: float = 10.0,
    seed: int = 0,
    workers: int = 8,
    progress: Callable[[Progress], None] | None = None,
) -> Plan:
    """CP-SAT over the model of the module docstring. Robots without limits keep the instant
    model (one interval per stay, waits before segments at no cost)."""
    require_dynamics(problem)
    started = time.monotonic()
    model = cp_model.CpModel()
    runs_of = _all_runs(problem)
    horizon = 0
    for robot, (stops, runs) in zip(problem.robots, runs_of, strict=True):
        longest = max((r.duration for r in runs.values()), default=0.0) * max(1, len(stops))
        horizon += math.ceil((longest + robot.length / robot.speed) * SCALE) + 1
    horizon += 1
    makespan = model.new_int_var(0, horizon, "makespan")
    intervals = []
    choice: list[dict] = []
    for i, (robot, (stops, runs)) in enumerate(zip(problem.robots, runs_of, strict=True)):
        if _instant_robot(robot):
            v = robot.speed
            ends = [0.0] + [f for _, f in robot.critical]
            starts = []
            clock = model.new_constant(0)
            for j, (s, f) in enumerate(robot.critical):
                start = model.new_int_var(0, horizon, f"s{i}_{j}")
                model.add(start >= clock + math.ceil((s - ends[j]) / v * SCALE))
                size = math.ceil((f - s) / v * SCALE)
                intervals.append(model.new_interval_var(start, size, start + size, f"i{i}_{j}"))
                clock = start + size
                starts.append(start)
            model.add(makespan >= clock + math.ceil((robot.length - ends[-1]) / v * SCALE))
            choice.append({"instant": starts})
            continue
        depart = [model.new_int_var(0, horizon, f"t{i}_{n}") for n in range(len(stops))]
        use = {}
        for (a, b), run in runs.items():
            lit = model.new_bool_var(f"y{i}_{a}_{b}")
            use[(a, b)] = lit
            model.add(depart[b] >= depart[a] + math.ceil(run.duration * SCALE)).only_enforce_if(lit)
            for j, entry, exit_ in run.stays:
                lo, hi = math.floor(entry * SCALE), math.ceil(exit_ * SCALE)
                intervals.append(model.new_optional_interval_var(depart[a] + lo, hi - lo, depart[a] + hi, lit, f"i{i}_{j}_{a}_{b}"))
            if b == len(stops) - 1:
                model.add(makespan >= depart[a] + math.ceil(run.duration * SCALE)).only_enforce_if(lit)
        last = len(stops) - 1
        for n in range(len(stops)):
            out = [use[(n, b)] for b in range(n + 1, len(stops))]
            into = [use[(a, n)] for a in range(n)]
            if n == 0:
                model.add_exactly_one(out)
            elif n == last:
                model.add_exactly_one(into)
            else:
                model.add(sum(out) == sum(into))
                model.add(sum(into) <= 1)
        model.add(depart[0] == 0)
        choice.append({"depart": depart, "use": use})
    if intervals:
        model.add_cumulative(intervals, [1] * len(intervals), problem.operators)
    model.minimize(makespan)
    solver = cp_model.CpSolver()
    solver.parameters.max_time_in_seconds = max(0.1, time_limit - (time.monotonic() - started))
    solver.parameters.num_workers = workers
    solver.parameters.random_seed = seed
    status = solver.solve(model)
    if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        raise NoPlanFoundError(f"no plan found within {time_limit:g} s for the robots with acceleration limits: give more time (--time-limit)")
    chosen, departures = [], []
    for robot, (stops, runs), c in zip(problem.robots, runs_of, choice, strict=True):
        if "instant" in c:
            starts = [solver.value(s) / SCALE for s in c["instant"]]
            chosen.append(_instant_runs(starts))
            departures.append([0.0])
            continue
        path, node = [], 0
        while node != len(stops) - 1:
            nxt = next(b for b in range(node + 1, len(stops)) if solver.boolean_value(c["use"][(node, b)]))
            path.append(runs[(node, nxt)])
            node = nxt
        chosen.append(path)
        departures.append([solver.value(c["depart"][r.a]) / SCALE for r in path])
    bound = dynamic_lower_bound(problem, time_limit=max(0.5, 0.3 * time_limit), seed=seed)
    plan = plan_of_runs(
        problem, chosen, departures, lower_bound=0.0, solver="exact",
        stats={
            "seconds": round(time.monotonic() - started, 4),
            "model": "stops at run-up points or segment starts, time-optimal runs between (docs/dynamics.md)",
            "model_status": "optimal" if status == cp_model.OPTIMAL else "feasible",
            "model_objective": solver.objective_value / SCALE,
            "bound": bound.name,
            "stops": sum(len(p) - 1 for p in chosen),
        },
    )
    return _with_bound(plan, bound.value)


def relaxed_problem(problem: Problem) -> Problem:
    """The robots warped to the times of their free runs (speed 1, lengths in seconds):
    every plan within the limits is, stretch by stretch, no faster, so the optimum of this
    instant-stop problem bounds every plan's makespan from below."""

    chains = job_chains(problem)  # the free runs' times for robots with limits
    robots = []
    for i, robot in enumerate(problem.robots):
        clock, segments = 0.0, []
        for approach, duration in zip(chains.approach[i], chains.durations[i], strict=True):
            segments.append((clock + approach, clock + approach + duration))
            clock += approach + duration
        robots.append(Robot(robot.name, clock + chains.tail[i], 1.0, tuple(segments)))
    return Problem(problem.operators, tuple(robots), problem.switch_time)


def dynamic_lower_bound(problem: Problem, *, time_limit: float, seed: int = 0):
    """The better of the scheduling bounds of the free runs and the exact solver's proven
    bound on the relaxed problem (:func:`relaxed_problem`), as a LowerBound."""

    cheap = problem_lower_bound(problem, seconds=0)
    relaxed = solve_exact(relaxed_problem(problem), time_limit=time_limit, seed=seed, workers=1)
    if relaxed.lower_bound > cheap.value:
        return LowerBound(relaxed.lower_bound, "free runs scheduled exactly (CP-SAT bound)")
    return LowerBound(cheap.value, f"{cheap.name} of the free runs")


def _with_bound(plan: Plan, bound: float) -> Plan:
    value = min(bound, plan.makespan)
    optimal = plan.makespan <= bound * (1 + 1e-9) + 1e-9
    return replace(plan, lower_bound=plan.makespan if optimal else value, status="optimal" if optimal else "feasible")


def retime(problem: Problem, instant: Plan, *, stop_at: str = "run-up", solver: str = "greedy") -> Plan:
    """An instant-stop plan made to respect the limits: every robot stops before each stay
    that it waited for in ``instant`` (at the segment's start, ``stop_at="entry"``, as the
    instant plan does; or at the run-up point), and the runs are placed in the order of the
    instant plan's stays, each as early as its robot and the operators allow."""

    require_dynamics(problem)
    started = time.monotonic()
    order: list[tuple[float, int, Run]] = []
    chosen: list[list[Run]] = []
    for i, (robot, policy) in enumerate(zip(problem.robots, instant.policies, strict=True)):
        if _instant_robot(robot):
            runs = _instant_runs([])
            chosen.append(runs)
            order.append((0.0, i, runs[0]))
            continue
        stops = stop_points(robot)
        names = [n for _, n in stops]
        path = [0]
        for j, (s, _) in enumerate(robot.critical):
            waited = policy.departure(s) - policy.arrival(s) > 1e-9
            target = f"{'entry' if stop_at == 'entry' else 'run-up'} {j + 1}"
            if waited and target in names and names.index(target) > path[-1]:
                path.append(names.index(target))
        path.append(len(stops) - 1)
        runs = [make_run(robot, stops, a, b) for a, b in zip(path, path[1:])]
        chosen.append(runs)
        # A run goes where its first stay went in the instant plan; a run without stays
        # goes with the run after it (robot by robot, the runs keep their order).
        key = math.inf
        keyed = []
        for run in reversed(runs):
            key = min((policy.departure(robot.critical[j][0]) for j, _, _ in run.stays), default=key)
            keyed.append((key, i, run))
        order += keyed[::-1]
    order.sort(key=lambda item: (item[0], item[1], item[2].a))
    placed: list[tuple[float, float]] = []
    ready = [0.0] * len(problem.robots)
    departures: list[list[float]] = [[] for _ in problem.robots]
    instant_starts: dict[int, list[float]] = {}
    for _, i, run in order:
        robot = problem.robots[i]
        if _instant_robot(robot):
            starts = _place_instant(robot, placed, problem.operators)
            instant_starts[i] = starts
            continue
        depart = _earliest(ready[i], [(e, x) for _, e, x in run.stays], placed, problem.operators)
        placed += [(depart + e, depart + x) for _, e, x in run.stays]
        departures[i].append(depart)
        ready[i] = depart + run.duration
    for i, starts in instant_starts.items():
        chosen[i] = _instant_runs(starts)
        departures[i] = [0.0]
    bound = problem_lower_bound(problem, seconds=0)
    plan = plan_of_runs(
        problem, chosen, departures, lower_bound=0.0, solver=solver,
        stats={"seconds": round(time.monotonic() - started, 4), "retimed_from": instant.solver, "stop_at": stop_at, "bound": f"{bound.name} of the free runs"},
    )
    return _with_bound(plan, bound.value)


def _fits(intervals: list[tuple[float, float]], placed: list[tuple[float, float]], operators: int) -> bool:
    """Whether each interval can join ``placed`` with at most ``operators`` inside at once:
    the most placed intervals overlapping it are found at its start or at a placed start."""
    for lo, hi in intervals:
        near = [(a, b) for a, b in placed if a < hi - 1e-9 and b > lo + 1e-9]
        for moment in [lo] + [a for a, _ in near if a > lo]:
            if sum(1 for a, b in near if a <= moment + 1e-9 and b > moment + 1e-9) + 1 > operators:
                return False
    return True


def _earliest(ready: float, offsets: list[tuple[float, float]], placed: list[tuple[float, float]], operators: int) -> float:
    """The earliest departure >= ready at which all the run's stays fit under capacity."""
    if not offsets:
        return ready
    candidates = sorted({ready} | {b - e for _, b in placed for e, _ in offsets if b - e > ready})
    for t in candidates:
        if _fits([(t + e, t + x) for e, x in offsets], placed, operators):
            return t
    return max([ready] + [b for _, b in placed])  # pragma: no cover - the last end always fits


def _place_instant(robot: Robot, placed: list[tuple[float, float]], operators: int) -> list[float]:
    """Instant-stop stays of a robot without limits, each as early as capacity allows."""
    v, clock, position, starts = robot.speed, 0.0, 0.0, []
    for s, f in robot.critical:
        start = _earliest(clock + (s - position) / v, [(0.0, (f - s) / v)], placed, operators)
        placed.append((start, start + (f - s) / v))
        starts.append(start)
        clock, position = start + (f - s) / v, f
    return starts
