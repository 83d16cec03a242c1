"""Problem -> checked plan: the solver registry, the ``auto`` strategy, and the run-time check."""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from collections.abc import Callable
from typing import Any

from ..check import check_plan
from ..errors import InputError, PlanCheckError
from ..model import Margin, Plan, Problem, Progress, Robustness, Scenario
from .robust import solve_robust, solve_with_margin
from ..scheduling.exact import solve_exact
from ..scheduling.greedy import solve_greedy
from ..scheduling.lattice import solve_lattice
from ..scheduling.rrt import solve_rrt
from ..scheduling.jobs import require_operators
from ..scheduling.lanes import retime_lanes, solve_lanes_auto, solve_lanes_exact, solve_lanes_greedy

logger = logging.getLogger(__name__)

# auto runs CP-SAT after greedy only up to this many stays; beyond it CP-SAT rarely beats
# greedy within a normal time limit, while building the model costs seconds.
AUTO_EXACT_MAX_STAYS = 5000


def solve_auto(
    problem: Problem,
    *,
    time_limit: float = 10.0,
    seed: int = 0,
    progress: Callable[[Progress], None] | None = None,
) -> Plan:
    """Greedy first; then CP-SAT within the remaining time when the instance is small enough
    and greedy has not already proven optimality. Returns the better plan."""
    require_operators(problem)
    started = time.monotonic()
    stays = sum(len(r.critical) for r in problem.robots)
    greedy = solve_greedy(problem, time_limit=min(time_limit, max(0.5, time_limit / 10)), seed=seed, progress=progress)
    remaining = time_limit - (time.monotonic() - started)
    if greedy.status == "optimal" or stays > AUTO_EXACT_MAX_STAYS or remaining <= 0.2:
        return _as_auto(greedy, greedy.lower_bound, started)
    exact = solve_exact(problem, time_limit=remaining, seed=seed, progress=progress)
    best = exact if exact.makespan <= greedy.makespan else greedy
    # Both bounds are proven, so the better one holds for either plan.
    return _as_auto(best, max(exact.lower_bound, greedy.lower_bound), started)


def _as_auto(plan: Plan, lower_bound: float, started: float) -> Plan:
    optimal = abs(plan.makespan - lower_bound) <= 1e-9 * max(1.0, plan.makespan)
    return replace(
        plan,
        lower_bound=plan.makespan if optimal else lower_bound,
        status="optimal" if optimal else plan.status,
        solver="auto",
        stats={**plan.stats, "seconds": round(time.monotonic() - started, 4), "chosen": plan.solver},
    )


# The solvers that treat robot-robot collisions as coordination-space obstacles.
BODY_SOLVERS = ("lattice", "rrt")

SOLVERS: dict[str, Callable[..., Plan]] = {
    "auto": solve_auto,
    "exact": solve_exact,
    "greedy": solve_greedy,
    "lattice": solve_lattice,
    "rrt": solve_rrt,
}


def uses_core(problem: Problem) -> bool:
    """Whether the problem needs the planning core's general model (scheduling/mission.py):
    robots with acceleration limits or checks, named operators, segments that need
    several, or robots that start inside a segment (parked in a dangerous start cell: watched
    from t = 0, however late they depart). The specialised solvers above stay the fastest on
    what they cover: identical operators, instant speed changes, stays that begin where the
    robot enters its segment and end where it leaves it (a checked robot is watched until it
    has clearly left its check, which the core times)."""
    return bool(problem.team) or any(
        r.acceleration is not None or r.checks or r.starts_inside or any(n.operators > 1 for n in r.needs) for r in problem.robots
    )


CORE_SOLVERS: dict[str, Callable[..., Plan]] = {"auto": solve_lanes_auto, "exact": solve_lanes_exact, "greedy": solve_lanes_greedy}


def _solve_once(problem: Problem, solver: str, options: dict[str, Any]) -> Plan:
    """One solver on one problem, unchecked. RRT* and lattice search the coordination space
    with instant speed changes (the matching test for named operators); robots with
    acceleration limits, or that start inside a segment (which the coordination space, where
    a robot at 0 is at the boundary, does not see), then have their plan re-timed on the core."""
    if solver in BODY_SOLVERS:
        if any(r.acceleration is not None or r.starts_inside for r in problem.robots):
            # The search's own plan is of the instant, unparked robots; the core re-times it.
            instant = replace(problem, robots=tuple(replace(r, acceleration=None, deceleration=None, starts_inside=False) for r in problem.robots))
            return retime_lanes(problem, SOLVERS[solver](instant, **options), solver=solver)
        return SOLVERS[solver](problem, **options)
    if uses_core(problem):
        known = {k: v for k, v in options.items() if k in ("time_limit", "seed", "workers", "progress", "passes")}
        return CORE_SOLVERS[solver](problem, **known)
    return SOLVERS[solver](problem, **options)


def require_valid(problem: Problem | Scenario, plan: Plan, what: str) -> Plan:
    """``plan`` when the checker accepts it; else :class:`PlanCheckError` (a bug, exit 4)."""
    violations = check_plan(problem, plan)
    if violations:
        listing = "; ".join(str(v) for v in violations[:5])
        raise PlanCheckError(
            f"internal error: {what} produced a plan that the checker rejects ({len(violations)} violation(s): {listing}); please report this bug"
        )
    return plan


def solve(problem: Problem, solver: str = "auto", *, margin: Margin | None = None, robust: Robustness | None = None, **options: Any) -> Plan:
    """Run the named solver and the independent checker on its plan.

    ``margin`` pads every stay's supervision; ``robust`` plans for speed noise (both in
    :mod:`attnplan.planning.robust`). The checker judges the plan on ``problem`` itself.

    Raises
    ------
    PlanCheckError
        When the checker rejects the solver's plan: a bug in attnplan, never bad input.
    """
    if isinstance(problem, Scenario):
        raise InputError("a workspace problem needs routes first: use attnplan.planning.replan.replan(scenario, mode)")
    if solver not in SOLVERS:
        raise InputError(f"unknown solver {solver!r}; choose one of {', '.join(sorted(SOLVERS))}")
    if problem.robot_radius is not None and solver not in BODY_SOLVERS:
        raise InputError(
            f"the {solver} solver does not keep robots that share a map apart; use {' or '.join(BODY_SOLVERS)} "
            "(or plan the workspace with collisions, which times routes through a plan graph)"
        )
    if solver in ("rrt", "lattice") and any(r.checks for r in problem.robots):
        named = ", ".join(r.name for r in problem.robots if r.checks)
        raise InputError(f"the {solver} solver does not plan supervision times (robots {named}): use exact, greedy or auto")
    if solver in BODY_SOLVERS and problem.robot_radius is not None and any(r.starts_inside for r in problem.robots):
        # Its re-timing on the core (see _solve_once) would not keep the bodies apart.
        named = ", ".join(r.name for r in problem.robots if r.starts_inside)
        raise InputError(
            f"the {solver} solver does not keep robots apart that start inside a critical segment (robots {named}): "
            "plan the workspace with collisions, which times routes through a plan graph"
        )

    def plain(candidate: Problem) -> Plan:
        return _solve_once(candidate, solver, options)

    plan_for = plain
    if robust is not None:
        plan_for = lambda candidate: solve_robust(candidate, robust, plain)  # noqa: E731
    if margin is not None and (margin.seconds > 0 or margin.fraction > 0):
        robust_or_plain = plan_for
        plan_for = lambda candidate: solve_with_margin(candidate, margin, robust_or_plain)  # noqa: E731
    return require_valid(problem, plan_for(problem), f"the {solver} solver")
