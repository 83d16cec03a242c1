"""Robots that share a map: routes, a collision-free order, and operator attention, checked.

Routes first, timing second. The routes (shortest paths, for now) are timed in discrete steps
so that no two robots meet (``mapf.fixed``); the temporal plan graph of that solution
(``mapf.tpg``) gives the precedences that keep any timing collision-free; the scheduler
(``mapf.schedule``) times the graph so that at most p robots need an operator at once. The
plan then goes through the checker and the exact collision test.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Sequence
from dataclasses import replace

from ..errors import InfeasibleError, InputError, NoPlanFoundError
from ..mapf.fixed import plan_fixed_routes
from ..mapf.schedule import order_operators, schedule_graph
from ..mapf.tpg import policy_breakpoints, temporal_plan_graph
from ..model import DEFAULT_ROBOT_RADIUS, Margin, Plan, Policy, Problem, Robot, RouteRequest, Scenario
from ..scheduling.plans import assign_operators, plan_from_policies
from ..workspace.critical import critical_segments
from ..workspace.grid import Cell
from ..workspace.routing import route
from .planner import require_valid
from .robust import expand_segments

DEFAULT_RADIUS = DEFAULT_ROBOT_RADIUS


def plan_from_discrete(
    scenario: Scenario,
    names: Sequence[str],
    speeds: Sequence[float],
    paths: Sequence[Sequence[Cell]],
    *,
    time_limit: float,
    solver: str,
    attended: bool = False,
    radius: float = DEFAULT_RADIUS,
    margin: Margin | None = None,
) -> Plan:
    """Time synchronous discrete paths through their plan graph, with attention; unchecked.

    ``attended`` says the paths never have more than p robots needing an operator at a
    step: the operators' order is then read from the steps (no repair, no deadlock). With a
    ``margin`` the graph is timed with every critical segment expanded by it (not attended).
    """
    started = time.monotonic()
    graph = temporal_plan_graph(paths)
    grid = scenario.grid
    robots, critical = [], []
    for name, speed, cells in zip(names, speeds, graph.routes):
        length, segments = critical_segments(grid, cells)
        robots.append(Robot(name, length, speed, segments, tuple(cells)))
        critical.append(segments if margin is None else expand_segments(robots[-1], margin))
    if attended and margin is None:
        danger = [[bool(grid.is_dangerous(c)) for c in cells] for cells in graph.routes]
        timed = order_operators(graph, speeds, critical, danger, scenario.operators, switch_time=scenario.switch_time, radius=radius)
        named = [(o, stay) for o, stay in zip(timed.operators, timed.stays) if stay[2] > stay[1]]
    else:
        timed = schedule_graph(
            graph, speeds, critical, scenario.operators, switch_time=scenario.switch_time, time_limit=time_limit, names=names, radius=radius
        )
        stays = [s for s in timed.stays if s[2] > s[1]]
        # With a switch time each stay keeps its operator that much longer (see schedule_graph).
        padded = [(r, a, b + scenario.switch_time) for r, a, b in stays]
        named = list(zip(assign_operators(padded, scenario.operators), stays)) if stays else []
    policies = tuple(Policy(policy_breakpoints(r.path, d, r.speed)) for r, d in zip(robots, timed.departures))
    shortest = shortest_robots(scenario)
    bound = max((shortest[n].travel_time for n in names), default=0.0)
    routed = Problem(scenario.operators, tuple(robots), scenario.switch_time, robot_radius=radius)
    plan = plan_from_policies(
        routed,
        policies,
        stays=[stay for _, stay in named],
        operator_of_stay=[o for o, _ in named],
        lower_bound=bound,
        status="feasible",  # "optimal" when the makespan meets the bound
        solver=solver,
        stats={
            "seconds": round(time.monotonic() - started, 4),
            "discrete_steps": len(paths[0]) - 1 if paths else 0,
            "precedences": len(graph.precedences),
            "stay_precedences": timed.added,
            "bound": "longest shortest-route travel time",
        },
    )
    return plan if margin is None else replace(plan, margin=margin, stats={**plan.stats, "margin": {"seconds": margin.seconds, "fraction": margin.fraction}})


@functools.lru_cache(maxsize=8)  # candidates of one mission share it: one A* per robot
def shortest_robots(scenario: Scenario) -> dict[str, Robot]:
    """Each route request on its shortest route; the longest travel time among them is a
    bound no plan can beat (the route-independent bound)."""
    return {r.name: route(scenario, r) for r in scenario.robots if isinstance(r, RouteRequest)}


def plan_shared_map(
    scenario: Scenario,
    *,
    routes: Sequence[Sequence[Cell]] | None = None,
    discrete: Sequence[Sequence[Cell]] | None = None,
    radius: float = DEFAULT_RADIUS,
    time_limit: float = 30.0,
    margin: Margin | None = None,
) -> Plan:
    """A checked, collision-free, attended plan for robots sharing a map (with ``margin``:
    supervision padded around every stay).

    With ``routes`` (one per robot, e.g. from a re-planning mode) the robots keep them;
    with neither routes nor a discrete solution, their shortest routes. With a discrete solution
    (synchronous paths, e.g. from a MAPF solver, in the order of ``scenario.robots``): its
    own steps give the operators' order when they never need more than p at once; else
    its routes are re-timed with the operators in mind; if even that fails, the graph is
    timed by repair.

    Raises
    ------
    InputError
        When the scenario has fixed-trajectory robots (not supported on a shared map yet).
    InfeasibleError
        When the routes cannot be timed without two robots meeting (the pair is named).
    NoPlanFoundError
        When the operators cannot be ordered (the robots are named).
    PlanCheckError
        When the checker or the collision test rejects the plan (a bug).
    """
    requests = [r for r in scenario.robots if isinstance(r, RouteRequest)]
    if len(requests) != len(scenario.robots):
        raise InputError("robots with a fixed trajectory cannot share a map with collision avoidance yet; give them start and goal")
    names, speeds = [r.name for r in requests], [r.speed for r in requests]
    if discrete is None:
        routes = [shortest_robots(scenario)[r.name].path for r in requests] if routes is None else [[tuple(c) for c in r] for r in routes]
    else:
        routes = [[tuple(c) for k, c in enumerate(p) if k == 0 or tuple(c) != tuple(p[k - 1])] for p in discrete]
    danger = [[bool(scenario.grid.is_dangerous(c)) for c in cells] for cells in routes]
    if scenario.operators == 0 and any(len(d) > 1 and any(d) for d in danger):
        raise InfeasibleError("infeasible: routes cross dangerous cells but there are 0 operators")
    options = {"time_limit": time_limit, "solver": "shared-map", "radius": radius}
    plan = None
    if margin is not None:
        # Padded stays no longer match the discrete steps: time the graph with them instead.
        paths = discrete if discrete is not None else plan_fixed_routes(routes, names, danger=danger, operators=scenario.operators, time_limit=time_limit)
        plan = plan_from_discrete(scenario, names, speeds, paths, margin=margin, **options)
    elif discrete is not None:
        try:
            plan = plan_from_discrete(scenario, names, speeds, discrete, attended=True, **options)
        except ValueError:  # more than p need an operator at some step: re-time the routes
            plan = None
        except InfeasibleError:  # robots rotating into each other's cells: re-time the routes
            plan = None
    if plan is None and margin is None:
        try:
            paths = plan_fixed_routes(routes, names, danger=danger, operators=scenario.operators, time_limit=time_limit)
            plan = plan_from_discrete(scenario, names, speeds, paths, attended=True, **options)
        except InfeasibleError:
            if discrete is None:
                raise
            plan = plan_from_discrete(scenario, names, speeds, discrete, **options)  # repair (may be cyclic too)
    # The routed problem, with bodies: the checker then tests collisions too.
    routed = Problem(scenario.operators, plan.robots, scenario.switch_time, robot_radius=radius)
    require_valid(scenario, plan, "the shared-map planner")
    return require_valid(routed, plan, "the shared-map planner")


def replan_with_bodies(
    scenario: Scenario,
    mode: str = "joint",
    *,
    radius: float = DEFAULT_RADIUS,
    time_limit: float = 30.0,
    seed: int = 0,
    margin: Margin | None = None,
    **replan_options,
) -> Plan:
    """``--replan MODE`` for robots that share a map: candidate route sets, each kept apart
    and attended by :func:`plan_shared_map`; the plan with the smallest makespan wins.

    The candidates are, for ``joint`` first, discrete MAPF solutions (``mapf.discrete``:
    routes chosen for collisions and the operators; on an 8-connected map also a 4-connected
    one), then the shortest routes and, for a mode other than ``none``, the routes that mode
    chooses for the operators (``replan``, bodies ignored; for joint with over 50 robots
    only when the MAPF candidates gave no plan). Candidates after the first are tried only
    while time is left. A candidate whose routes cannot be kept apart drops out; when all
    do, the first reason is raised.

    Raises
    ------
    InfeasibleError, NoPlanFoundError
        When no candidate's routes can be timed (the robots in the way are named).
    """
    from .replan import REPLAN_MODES, replan

    if mode not in REPLAN_MODES:
        raise InputError(f"unknown re-planning mode {mode!r}; choose one of {', '.join(REPLAN_MODES)}")
    if scenario.team:
        raise InputError(
            "named operators (skills, shifts) are not planned for robots that share a map with bodies yet: "
            "use identical operators, or set workspace collisions: false"
        )
    if any(getattr(r, "acceleration", None) is not None for r in scenario.robots):
        raise InputError("robots with acceleration limits cannot share a map with bodies yet: set collisions: false in the workspace")
    started = time.monotonic()
    requests = [r for r in scenario.robots if isinstance(r, RouteRequest)]
    plans: dict[str, Plan] = {}
    failures: list[Exception] = []

    def left() -> float:
        return time_limit - (time.monotonic() - started)

    if mode == "joint" and len(requests) == len(scenario.robots):
        # Re-routing for collisions and operators together first, the strongest candidates:
        # discrete MAPF solutions (LaCAM, LNS, repair for the operators), timed through
        # their plan graphs. On an 8-connected map a 4-connected solution competes too: it
        # takes more steps, but straight and square moves follow each other with no lag,
        # while diagonal ones often must wait for the robot ahead (tpg.tight_lag).
        from ..mapf.discrete import solve_discrete

        grids = {"mapf": scenario.grid}
        if scenario.grid.connectivity == 8:
            grids["mapf-4"] = replace(scenario.grid, connectivity=4)
        for name, grid in grids.items():
            # The second gets what the first left when the first gave no plan.
            share = 0.35 * time_limit if plans or name == "mapf" else max(0.35 * time_limit, left() - 0.2 * time_limit)
            share = max(0.5, min(share, left() - 0.15 * time_limit))
            try:
                solution = solve_discrete(
                    grid, [r.start for r in requests], [r.goal for r in requests], time_limit=share, seed=seed,
                    operators=scenario.operators,
                )
                # Re-timing a solution that is not attended rarely succeeds where its repair did not.
                timing = left() if solution.stats.get("attended", True) else min(left(), 0.1 * time_limit)
                plans[name] = plan_shared_map(scenario, discrete=solution.paths, radius=radius, time_limit=max(0.5, timing), margin=margin)
            except (InfeasibleError, NoPlanFoundError) as exc:
                failures.append(exc)
    # The shortest routes, and the mode's routes for the operators alone (its plan ignores
    # bodies: only the routes are used), kept apart by waiting; skipped when time is out.
    candidates: dict[str, Sequence[Sequence[Cell]] | None] = {"shortest": None}
    # (For joint with many robots only when the MAPF candidates failed: the operator-only
    # re-planning loop does not keep to short time limits at that size.)
    if mode != "none" and left() > 0.2 * time_limit and (mode != "joint" or len(requests) <= 50 or not plans):
        routed = replan(replace(scenario, collisions=False), mode, time_limit=max(1.0, min(time_limit / 3, left() / 2)), seed=seed, **replan_options)
        by_name = {r.name: r.path for r in routed.robots}
        candidates[mode] = [by_name[r.name] for r in requests]
    for name, routes in candidates.items():
        if plans and left() <= 0.2 * time_limit or left() <= 0.1 * time_limit:
            break
        try:
            # A tenth of the limit stays for checking the plan (exact collision test included).
            budget = left() - 0.1 * time_limit if plans else left()
            plans[name] = plan_shared_map(scenario, routes=routes, radius=radius, time_limit=max(0.5, budget), margin=margin)
        except (InfeasibleError, NoPlanFoundError) as exc:
            failures.append(exc)
    if not plans:
        if not failures:
            raise NoPlanFoundError(f"no plan found within {time_limit:g} s: give more time (--time-limit)")
        raise failures[0]
    chosen = min(plans, key=lambda k: (plans[k].makespan, k != "shortest"))
    best, base = plans[chosen], plans.get("shortest")
    shortest = {name: robot.path for name, robot in shortest_robots(scenario).items()}
    finish_before = {} if base is None else {r.name: p.finish_time for r, p in zip(base.robots, base.policies)}
    per_robot = {
        r.name: {"replanned": r.path != shortest[r.name]}
        | ({"time_saved": round(finish_before[r.name] - p.finish_time, 6)} if r.name in finish_before else {})
        for r, p in zip(best.robots, best.policies)
    }
    stats = {
        **best.stats,
        "seconds": round(time.monotonic() - started, 4),
        "replan": mode,
        "routes": chosen,
        "collisions": "avoided",
        "schedule_lower_bound": best.lower_bound,
        "schedule_status": best.status,
        "robots": per_robot,
    }
    if base is not None:  # the shortest routes could be kept apart: what re-planning saved
        stats |= {"makespan_without_replanning": base.makespan, "time_saved": round(base.makespan - best.makespan, 6)}
    return replace(best, stats=stats)
