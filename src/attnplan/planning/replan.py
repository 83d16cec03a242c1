"""Re-planning routes around dangerous regions instead of waiting for an operator (Problem 2).

``none``: shortest paths, then schedule. ``paper``: the paper's Algorithm 4 with its
time-augmented A* and Attention RRT* as the judge (``paper.py``). ``sipp``: the same outer
loop with SIPP as ``replan`` and the scheduler as the judge. ``joint`` (ours): the ``sipp`` loop, then iterated best
response: each robot in turn, latest finisher first, gets the SIPP route that arrives
earliest given the other robots' stays in the current plan; the mission is re-scheduled with
that route and the route is kept when the makespan improves. Rounds repeat while one
improves. Every step keeps a plan only when it is no worse, so ``joint`` is never worse than
``none`` or ``sipp``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

from ..errors import InputError
from ..model import Plan, Problem, Progress, RouteRequest, Scenario
from .planner import require_valid, solve
from ..workspace.critical import routed_robot
from ..workspace.routing import shortest_routes
from .paper import algorithm4, paper_reroute, sipp_reroute
from ..workspace.sipp import free_intervals, sipp_path

logger = logging.getLogger(__name__)

REPLAN_MODES = ("none", "paper", "sipp", "joint")


def replan(
    scenario: Scenario,
    mode: str = "joint",
    *,
    solver: str = "auto",
    time_limit: float = 10.0,
    seed: int = 0,
    samples: int = 25_000,
    solver_options: Mapping[str, Any] | None = None,
    progress: Callable[[Progress], None] | None = None,
) -> Plan:
    """Route and schedule ``scenario``; ``mode`` is one of :data:`REPLAN_MODES`.

    ``solver`` schedules (``paper`` always uses Attention RRT* with ``samples`` samples, as
    the paper does). The ``paper`` and ``sipp`` loops run to the end of the diagonal whatever
    ``time_limit`` says, so that they are reproducible; ``time_limit`` bounds each scheduling
    call and ``joint``'s best-response rounds, which are anytime. ``solver_options`` go to
    every scheduling call with ``solver`` (e.g. ``{"workers": 1}`` for exact, so that a run
    ending before its time limit is reproducible).

    The plan's stats record the makespan without re-planning, the time saved, and per robot
    whether it was re-planned and how much earlier it finishes.

    Robots here have no bodies (the paper's assumption): a scenario with ``collisions``
    (the default of problem files) is refused; ``planning.shared_map.replan_with_bodies``
    plans it.

    Raises
    ------
    InputError
        For an unknown mode, or a scenario whose robots must be kept apart.
    """
    if mode not in REPLAN_MODES:
        raise InputError(f"unknown re-planning mode {mode!r}; choose one of {', '.join(REPLAN_MODES)}")
    if scenario.collisions:
        raise InputError(
            "replan: this scenario's robots have bodies (workspace collisions: true, the default): plan it with "
            "attnplan.planning.shared_map.replan_with_bodies, or set collisions: false for robots that may drive through each other"
        )
    started = time.monotonic()
    deadline = started + time_limit
    problem = shortest_routes(scenario)
    extra = dict(solver_options or {})
    # Margins and robustness apply to every scheduling call, the paper's RRT* judge too.
    reserve = {k: extra[k] for k in ("margin", "robust") if k in extra}
    share = time_limit if mode == "none" else max(0.5, time_limit / 4)

    def judge(candidate: Problem) -> Plan:
        budget = max(0.2, min(share, deadline - time.monotonic()))
        if mode == "paper":
            # The paper's judge draws all its samples, whatever the clock says: that keeps the
            # mode reproducible (a time cut would depend on the machine's load).
            return solve(candidate, "rrt", time_limit=math.inf, seed=seed, samples=samples, **reserve)
        return solve(candidate, solver, time_limit=budget, seed=seed, progress=progress if candidate is problem else None, **extra)

    base = judge(problem)
    best_problem, best = problem, base
    rounds = 0
    if mode in ("paper", "sipp", "joint"):
        reroute = paper_reroute(scenario) if mode == "paper" else sipp_reroute(scenario)
        # joint starts from the sipp loop's answer, then lets every robot respond in turn to
        # all the others.
        # The loop visits every obstacle on the diagonal (finitely many) whatever the clock
        # says, so that its answer does not depend on the machine's load.
        best_problem, best, rounds = algorithm4(scenario, problem, reroute=reroute, judge=judge, deadline=math.inf, first=base)
    if mode == "joint":
        best_problem, best, more = _best_response(scenario, best_problem, best, solver, seed, deadline, extra)
        rounds += more
    finish_before = {r.name: p.finish_time for r, p in zip(base.robots, base.policies, strict=True)}
    per_robot = {}
    for old, new, policy in zip(problem.robots, best_problem.robots, best.policies, strict=True):
        per_robot[new.name] = {"replanned": old.path != new.path, "time_saved": round(finish_before[new.name] - policy.finish_time, 6)}
    # The scheduler's bound holds for the routes it was given, not for every route: over all
    # routes only the shortest paths' travel times bound the makespan.
    route_bound = max((r.travel_time for r in problem.robots), default=0.0)
    optimal = best.makespan <= route_bound * (1 + 1e-9) + 1e-9
    stats = {
        **best.stats,
        "schedule_lower_bound": best.lower_bound,
        "schedule_status": best.status,
        "seconds": round(time.monotonic() - started, 4),
        "replan": mode,
        "replan_rounds": rounds,
        "makespan_without_replanning": base.makespan,
        "time_saved": round(base.makespan - best.makespan, 6),
        "robots": per_robot,
    }
    # The plan without re-planning rides along so that figures can show before and after
    # (without its stats: its file says no more).
    before = replace(base, stats={}, robust=None) if any(r["replanned"] for r in per_robot.values()) else None
    plan = replace(
        best,
        lower_bound=best.makespan if optimal else min(route_bound, best.makespan),
        status="optimal" if optimal else "feasible",
        stats=stats,
        before=before,
    )
    return require_valid(scenario, plan, f"re-planning ({mode})")


def _best_response(scenario: Scenario, problem: Problem, plan: Plan, solver: str, seed: int, deadline: float, extra: Mapping[str, Any]):
    requests = {r.name: r for r in scenario.robots if isinstance(r, RouteRequest)}
    rounds = 0
    while time.monotonic() < deadline:
        rounds += 1
        improved = False
        order = sorted(range(len(plan.robots)), key=lambda i: -plan.policies[i].finish_time)
        for i in order:
            robot = problem.robots[i]
            request = requests.get(robot.name)
            if request is None or time.monotonic() >= deadline:
                continue
            others = [(a.start, a.end) for a in plan.attention if a.robot != robot.name]
            timed = sipp_path(scenario.grid, request.start, request.goal, free_intervals(others, scenario.operators), speed=request.speed)
            if timed is None or timed.cells == robot.path:
                continue
            # Built as every routed robot is: the new route's zones ask for their skills, counts and checks.
            routed = routed_robot(scenario.grid, request, timed.cells)
            candidate_problem = replace(problem, robots=problem.robots[:i] + (routed,) + problem.robots[i + 1 :])
            remaining = max(0.2, min(5.0, deadline - time.monotonic()))
            candidate = solve(candidate_problem, solver, time_limit=remaining, seed=seed, **extra)
            # Gains of a few milliseconds come from rounding in the scaled model, not from routes.
            if candidate.makespan < plan.makespan - max(1e-2, 1e-4 * plan.makespan):
                logger.debug("joint: %s re-routed, makespan %.3f -> %.3f", robot.name, plan.makespan, candidate.makespan)
                problem, plan, improved = candidate_problem, candidate, True
        if not improved:
            break
    return problem, plan, rounds
