"""The paper's re-planning (Algorithm 4) and its ``replan`` (a time-augmented A*), as written,
plus the same outer loop with SIPP and the exact scheduler (``--replan sipp``).

Algorithm 4 walks the diagonal h_opt of the coordination space (every robot at full speed)
to its first attention obstacle z; for each robot in z it takes the times U_i at which
h_opt has it inside z's segment, asks ``replan`` for a route that avoids dangerous cells at
those times, re-routes the g = |z_A| - p robots with the shortest trajectories that got
one, and keeps the re-routing when the judged plan is shorter; otherwise the obstacle is
accepted (the robots will wait) and the walk goes on past it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace

from .. import coordination as cs
from ..errors import NoPlanFoundError
from ..model import Cell, Plan, Problem, RouteRequest, Scenario
from ..workspace.critical import routed_robot
from ..workspace.sipp import free_intervals, sipp_path
from ..workspace.timed_astar import time_augmented_astar

Interval = tuple[float, float]


def _first_obstacle(space: cs.CoordinationSpace, beyond: float) -> tuple[float, float, list[tuple[int, float, float]]] | None:
    """Along the diagonal h_opt from lambda = ``beyond``: where the first attention obstacle
    starts and ends, and (robot, lambda in, lambda out) of the robots inside it."""
    goal = space.goal
    origin = goal * beyond
    reach = float(cs.first_blocked(space, origin, goal[None])[0])
    if reach >= 1.0:
        return None
    lam = beyond + reach * (1 - beyond)
    # The robots inside just after lam, and their segments' lambda-extents on the diagonal.
    probe = lam + 1e-9
    inside = []
    for r, s, f in zip(space.segment_robot, space.segment_start, space.segment_end):
        l = space.lengths[r]
        if l > 0 and s / l < probe < f / l:
            inside.append((int(r), s / l, f / l))
    end = min(out for _, _, out in inside)  # past here at most p remain: the obstacle ends
    return lam, end, inside


def algorithm4(
    scenario: Scenario,
    problem: Problem,
    *,
    reroute: Callable[[RouteRequest, list[Interval]], list[Cell] | None],
    judge: Callable[[Problem], Plan],
    deadline: float,
    first: Plan | None = None,
) -> tuple[Problem, Plan, int]:
    """The outer loop of the paper's Algorithm 4; returns the routed problem, its judged plan,
    and how many obstacles were visited. ``first`` is ``judge(problem)`` when already known."""
    requests = {r.name: r for r in scenario.robots if isinstance(r, RouteRequest)}
    plan = judge(problem) if first is None else first
    beyond, visited = 0.0, 0
    # Each visit either moves past an obstacle or strictly shortens the plan; the cap is a
    # guard all the same, since re-routing creates new obstacles.
    limit = 4 * sum(len(r.critical) for r in problem.robots) + 10
    while time.monotonic() < deadline and visited < limit:
        space = cs.coordination_space(problem)
        found = _first_obstacle(space, beyond)
        if found is None:
            break
        visited += 1
        start, end, inside = found
        makespan_opt = float((space.lengths / space.speeds).max())  # h_opt's duration
        alternatives = []
        for r, lam_in, lam_out in inside:
            robot = problem.robots[r]
            request = requests.get(robot.name)
            if request is None:
                continue
            unsupervised = [(lam_in * makespan_opt, lam_out * makespan_opt)]
            path = reroute(request, unsupervised)
            if path is not None and tuple(path) != robot.path:
                alternatives.append((robot.length, r, path))
        g = len(inside) - scenario.operators
        chosen = sorted(alternatives)[:g]
        accepted = False
        if chosen:
            robots = list(problem.robots)
            for _, r, path in chosen:  # the new route's zones ask for their skills, counts and checks
                robots[r] = routed_robot(scenario.grid, requests[robots[r].name], path)
            candidate_problem = replace(problem, robots=tuple(robots))
            try:
                candidate = judge(candidate_problem)
            except NoPlanFoundError:
                candidate = None
            # Keep a re-routing only when it is strictly better: "not worse" lets two equally
            # good route sets take turns forever.
            if candidate is not None and candidate.makespan < plan.makespan - 1e-9:
                problem, plan, accepted = candidate_problem, candidate, True
        if not accepted:
            beyond = max(end, start + 1e-6)  # accept the obstacle: the robots will wait
        if beyond >= 1.0:
            break
    return problem, plan, visited


def paper_reroute(scenario: Scenario) -> Callable[[RouteRequest, list[Interval]], list[Cell] | None]:
    return lambda request, unsupervised: time_augmented_astar(scenario.grid, request.start, request.goal, unsupervised, speed=request.speed)[0]


def sipp_reroute(scenario: Scenario) -> Callable[[RouteRequest, list[Interval]], list[Cell] | None]:
    def reroute(request: RouteRequest, unsupervised: list[Interval]) -> list[Cell] | None:
        # The operator is free outside U_i (the paper's unsupervised times).
        free = free_intervals(unsupervised, 1, math.inf)
        timed = sipp_path(scenario.grid, request.start, request.goal, free, speed=request.speed)
        return None if timed is None else list(timed.cells)

    return reroute
