"""Robots on their own trajectories, every feature at once, solved on the planning core.

A lane problem maps into a mission (scheduling/mission.py): a chain per robot (full speed,
or velocity-continuous with its stop choices), the stays with who may watch them and how
many, the crew with its shifts and switch time. ``greedy`` is the best serial schedule (for
robots with limits, from a relaxation: they stop at the run-up point of each stay that the
relaxed schedule waited for); ``exact`` is CP-SAT over every robot's stop choices, warm
started by greedy; ``auto`` runs both within the time limit. The bound is the composed
scheduling bound (bounds.py: travel, load, windows, switch times, the operators' skills and
shifts, on the free runs of robots with limits), named in each plan.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

from .bounds import LowerBound, problem_lower_bound, team_lower_bound
from ..model import Plan, Problem, Progress
from .greedy import greedy_schedule
from .jobs import job_chains, require_operators
from .mission import (
    Schedule,
    lane_mission,
    plan_of,
    relaxed_mission,
    schedule_mission,
    schedule_order,
    serial_schedule,
    solve_mission_exact,
    waited_stops,
)


def composed_bound(problem: Problem, *, seconds: float = 0.0) -> LowerBound:
    """The scheduling bounds of docs/bounds.md at once: with named operators or segments that
    need several, the team's bound (it includes the identical-operator bounds); else those."""
    if problem.team or any(n.operators > 1 for r in problem.robots for n in r.needs):
        return team_lower_bound(problem, seconds=seconds)
    return problem_lower_bound(problem, seconds=seconds)


def _dispatch_order(problem: Problem) -> list[int]:
    """The order in which event-driven dispatch (identical operators, instant stops: a
    relaxation) starts the stays: a strong first order for the serial schedule."""
    best = greedy_schedule(job_chains(problem), time_limit=0.05, passes=12).best
    index, keys = 0, []
    for i, row in enumerate(best.starts):
        for j, start in enumerate(row):
            keys.append((start, i, j, index))
            index += 1
    return [x for *_, x in sorted(keys)]


def greedy_lanes(problem: Problem, *, time_limit: float = 1.0, seed: int = 0, steps: int | None = None, target: float = 0.0) -> Schedule:
    """The best serial schedule of the problem's mission (see the module docstring)."""
    names = [r.name for r in problem.robots]
    order = _dispatch_order(problem)
    limited = any(r.acceleration is not None for r in problem.robots)
    share = time_limit / 3 if limited else time_limit
    if not limited:
        return schedule_mission(lane_mission(problem), time_limit=share, seed=seed, target=target, steps=steps, order=order, names=names)
    relaxed = schedule_mission(relaxed_mission(problem), time_limit=share, seed=seed, target=target, steps=steps, order=order, names=names)
    candidates = [
        schedule_mission(lane_mission(problem, waited_stops(problem, relaxed)), time_limit=share, seed=seed, target=target, steps=steps, order=schedule_order(relaxed), names=names),
        schedule_mission(lane_mission(problem), time_limit=share, seed=seed, target=target, steps=steps, order=schedule_order(relaxed), names=names),
    ]
    return min(candidates, key=lambda s: s.makespan)


def solve_lanes_greedy(
    problem: Problem, *, time_limit: float = 10.0, seed: int = 0, passes: int | None = None, progress: Callable[[Progress], None] | None = None, **_: object
) -> Plan:
    """``greedy`` on the core; ``passes`` caps the local search (25 swaps a pass)."""
    require_operators(problem)
    started = time.monotonic()
    bound = composed_bound(problem)
    steps = None if passes is None else 25 * passes
    schedule = greedy_lanes(problem, time_limit=min(time_limit, max(0.2, time_limit / 10)), seed=seed, steps=steps, target=bound.value)
    if progress:
        progress(Progress("greedy", time.monotonic() - started, schedule.makespan, bound.value))
    return plan_of(problem, schedule, lower_bound=bound.value, solver="greedy", stats={"seconds": round(time.monotonic() - started, 4), "bound": bound.name, "core": "serial schedule"})


def solve_lanes_exact(
    problem: Problem, *, time_limit: float = 10.0, seed: int = 0, workers: int = 8, progress: Callable[[Progress], None] | None = None, **_: object
) -> Plan:
    """``exact`` on the core: CP-SAT over every robot's stop choices, warm started by the
    serial schedule, the composed bound as a constraint. Its status is ``optimal`` when the
    plan meets a real bound (CP-SAT's on an exact clock, or the composed one); the stats say
    whether CP-SAT proved the model of the clock it names (``model_status``)."""
    require_operators(problem)
    started = time.monotonic()
    bound = composed_bound(problem, seconds=min(2.0, 0.1 * time_limit))
    greedy = greedy_lanes(problem, time_limit=min(1.0, time_limit / 10), seed=seed, target=bound.value)
    stats: dict = {"core": "CP-SAT", "model": "every robot's stop choices; times rounded outward to the clock"}
    best, best_bound = greedy, bound
    if greedy.makespan > bound.value * (1 + 1e-9) + 1e-9:
        left = time_limit - (time.monotonic() - started)
        found, info = solve_mission_exact(
            lane_mission(problem, alternatives=True), time_limit=max(0.1, left), seed=seed, workers=workers,
            hint=greedy, horizon=greedy.makespan, lower=bound.value,
        )
        stats.update(info)
        if found is not None and found.makespan < greedy.makespan:
            best = found
        if info["bound"] > bound.value:
            best_bound = LowerBound(min(info["bound"], best.makespan), "cp-sat on an exact clock")
    else:
        stats["model_status"] = "not run: the serial schedule meets the bound"
    stats |= {"seconds": round(time.monotonic() - started, 4), "bound": best_bound.name}
    if progress:
        progress(Progress("exact", stats["seconds"], best.makespan, best_bound.value))
    return plan_of(problem, best, lower_bound=best_bound.value, solver="exact", stats=stats)


def retime_lanes(problem: Problem, instant: Plan, *, solver: str, stop_at: str = "run-up") -> Plan:
    """The plan of an instant-stop planner re-timed on the core (:func:`retime_policies`)."""
    return retime_policies(problem, instant.policies, solver=solver, stop_at=stop_at, stats={"retimed_from": instant.solver})


def retime_policies(problem: Problem, policies, *, solver: str, stop_at: str = "run-up", stats: dict | None = None) -> Plan:
    """Motion planned with instant speed changes (RRT*, lattice, an instant plan) re-timed
    on the core: every robot with limits stops before each stay it waited for (at the
    run-up point, or at the segment's start with ``stop_at="entry"``), and the stays are
    placed in the order the policies enter them, each as early as its robot and the
    operators (skills, counts, shifts, switch time) allow. The result may be later than the
    policies: they may ignore shifts or switch times.

    Raises :class:`InfeasibleError` when, in that order, a stay finds no operators."""
    started = time.monotonic()
    stops: list[list[str] | None] = []
    for robot, policy in zip(problem.robots, policies, strict=True):
        if robot.acceleration is None:
            stops.append(None)
            continue
        stops.append([stop_at if policy.departure(s) - policy.arrival(s) > 1e-9 else "fly" for s, _ in robot.critical])
    entries, index = [], 0
    for robot, policy in zip(problem.robots, policies, strict=True):
        for s, _ in robot.critical:
            entries.append((policy.departure(s), index))
            index += 1
    order = [x for _, x in sorted(entries)]
    schedule = serial_schedule(lane_mission(problem, stops), order, [r.name for r in problem.robots])
    bound = composed_bound(problem)
    stats = {
        **(stats or {}), "seconds": round(time.monotonic() - started, 4), "bound": bound.name, "stop_at": stop_at,
        "path_makespan": max((p.finish_time for p in policies), default=0.0), "core": "serial schedule in the path's order",
    }
    return plan_of(problem, schedule, lower_bound=bound.value, solver=solver, stats=stats)


# auto runs CP-SAT after the serial schedule up to this many stays: beyond it the model with
# every robot's stop choices and an interval per able operator costs more than it gains.
AUTO_EXACT_MAX_STAYS = 300


def solve_lanes_auto(
    problem: Problem, *, time_limit: float = 10.0, seed: int = 0, workers: int = 8, progress: Callable[[Progress], None] | None = None, **_: object
) -> Plan:
    """The serial schedule, then CP-SAT within the time limit when the mission is small enough."""
    stays = sum(len(r.critical) for r in problem.robots)
    if stays > AUTO_EXACT_MAX_STAYS:
        plan = solve_lanes_greedy(problem, time_limit=time_limit, seed=seed, progress=progress)
    else:
        plan = solve_lanes_exact(problem, time_limit=time_limit, seed=seed, workers=workers, progress=progress)
    return replace(plan, solver="auto", stats={**plan.stats, "chosen": plan.solver})


def solve_lanes_plain(problem: Problem, *, time_limit: float = 10.0, seed: int = 0, workers: int = 8) -> Plan:
    """CP-SAT on the core's model as a user would write it: no hint, no bound as a
    constraint, the serial schedule's makespan only as the horizon (the benchmarks' baseline)."""
    started = time.monotonic()
    greedy = greedy_lanes(problem, time_limit=0.2, seed=seed)
    found, info = solve_mission_exact(lane_mission(problem, alternatives=True), time_limit=time_limit, seed=seed, workers=workers, horizon=greedy.makespan)
    best = found if found is not None else greedy
    bound = LowerBound(info["bound"], "cp-sat on an exact clock")
    return plan_of(problem, best, lower_bound=bound.value, solver="exact", stats={**info, "seconds": round(time.monotonic() - started, 4), "bound": bound.name})
