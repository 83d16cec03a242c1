"""Robots that share a map: routes, a collision-free order, and operator attention, checked.

Routes first, timing second. The routes are timed in discrete steps so that no two robots
meet (``mapf.fixed``, or a MAPF solution); the temporal plan graph of that solution
(``mapf.tpg``) gives the precedences that keep any timing collision-free. The graph then maps
into the planning core (``scheduling.mission``): per robot a chain of legs (a move per cell at
full speed; for a robot with acceleration limits, rest-to-rest runs between the cells where it
stops), its stays on the legs (a robot held inside a segment keeps its operators), the graph's
precedences between legs, and the operators as the team (named people with skills, shifts and
counts, or p identical ones). Robots with a fixed trajectory (lanes) share the operators as
chains of their own, with no precedences: they have no body on the map. The core's serial
schedules (over priority orders, the discrete solution's own order of entries first, and a
local search) time it; for identical operators the graph is also timed as before
(``mapf.schedule``: the operators' order read from the steps, or repair) and the shorter plan
wins. Every plan then goes through the checker and the exact collision test.

Decisions:

- A robot with acceleration limits drives rest-to-rest runs (``kinematics.free_run``): it
  stops at its start, its goal, where the discrete solution waits, and wherever a precedence
  into the middle of a run would close a cycle of legs; before its stays it stops at the cell
  before each, at none, or where that second choice's schedule held it, whichever plans
  shorter. A precedence between legs with such motion is strict: the follower reaches the
  start of its move only once the leader has reached the end of its own (the resource is
  free), which keeps discs apart whatever the speed profile. Between two robots at full speed
  (no checks, not reserved) the tight lags stay.
- At a check the robot stands, still watched, for the check's reserved time; its stay ends a
  few checker tolerances after it drives on (a run from rest takes a moment to leave it).
- With the exact solver, CP-SAT (``scheduling.mission.solve_mission_exact``) times the
  missions of at most :data:`EXACT_ROBOTS` robots, warm-started from the serial schedules:
  optimal for the model it states (these routes, their plan graph, these stops).
- A robust plan (``robust=Robustness``) reserves each leg its quantile time under the noise
  (sampled per executed step, as ``planning.robust`` does for lanes; one factor per leg, the
  largest over its prefixes, so that a run stays velocity-continuous and every point inside
  it is reserved too) and drives it that much slower; every precedence is then strict on the
  reserved times, so that holding to the planned entries and keeping the plan graph's order
  (what the controller does) keeps the operators' schedule whenever every leg ends within its
  reservation: no robot then waits for another beyond the plan (a robot with limits passes a
  precedence's target inside a run only after the leader's reserved arrival; stopping there
  everywhere instead cost 40% more on the corridor). The level is the lowest at which the
  schedule holds, simulated on sampled scenarios, in the wanted share; the stats report it
  measured on fresh ones.
"""

from __future__ import annotations

import bisect
import functools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..errors import InfeasibleError, InputError, NoPlanFoundError
from ..mapf.fixed import plan_fixed_routes
from ..mapf.schedule import (
    cell_arcs,
    graph_precedences,
    leg_of,
    leg_stops,
    legs_along,
    order_operators,
    schedule_graph,
    stays_along,
)
from ..mapf.tpg import TemporalPlanGraph, policy_breakpoints, temporal_plan_graph
from ..model import DEFAULT_ROBOT_RADIUS, Cell, Margin, Operator, Plan, Policy, Problem, Robot, RouteRequest, Robustness, Scenario
from ..scheduling.jobs import StayNeed, crew
from ..scheduling.kinematics import free_run, limits
from ..scheduling.mission import (
    Chain,
    Leg,
    Mission,
    Schedule,
    lane_chain,
    plan_of,
    schedule_mission,
    schedule_order,
    solve_mission_exact,
)
from ..scheduling.plans import assign_operators, plan_from_policies
from ..waypoints import route_for
from ..workspace.critical import routed_robot
from ..workspace.routing import operator_load_bound, route
from .planner import require_valid
from .robust import expand_segments, robust_outcome, sample_step_times

DEFAULT_RADIUS = DEFAULT_ROBOT_RADIUS
# The most robots whose shared-map mission the exact solver times (CP-SAT after the greedy).
EXACT_ROBOTS = 8
# The work a serial-schedule search of one mission may do, in legs plus precedences timed
# (summed over its swaps): a serial schedule costs about a microsecond per unit on one core of
# the 2-core machine of bench/, so a search stops by its steps, not its time limit, and its
# answer does not depend on the machine's speed (at 200 robots: a dozen swaps, on small
# missions the 30 per stay they always had).
SWAP_WORK = 300_000
# Neighbourhoods the discrete MAPF search tries per second of the time limit (the deadline
# only caps it): at 200 robots on a 48x48 map about a third of its share of the limit.
MAPF_NEIGHBOURHOODS_PER_SECOND = 50


# --- The shared map as a mission of the planning core. ---


@dataclass(frozen=True)
class SharedMission:
    """A shared-map mission in the core's terms and what is needed to read it back.

    ``robots`` are the plan's robots in the scenario's order (routed requests and lanes;
    chain i is robot i), ``stops`` per robot the arc lengths where its legs begin and end,
    ``segments`` per robot the stretches its stays cover (segment j of a stay), ``anchors``
    per precedence the arcs it ties (None for a tight lag), ``body`` per robot its index in
    the plan graph (None for a lane), ``keys`` per stay (mission order) when the discrete
    solution enters it (its step; a lane's, its time at full speed).
    """

    mission: Mission
    robots: tuple[Robot, ...]
    stops: tuple[tuple[float, ...], ...]
    segments: tuple[tuple[tuple[float, float], ...], ...]
    anchors: tuple[tuple[float, float] | None, ...]
    body: tuple[int | None, ...]
    keys: tuple[float, ...]

    def order(self) -> list[int]:
        """The stays in the order the discrete solution enters them (each robot's in chain order)."""
        return sorted(range(len(self.keys)), key=lambda k: (self.keys[k], self.mission.stays[k].robot, k))


def stay_segments(robot: Robot, margin: Margin | None) -> tuple[tuple[float, float], ...]:
    """The stretches the robot's stays cover: its critical segments, widened by ``margin``."""
    return robot.critical if margin is None else expand_segments(robot, margin)


def segment_needs(robot: Robot, segments: Sequence[tuple[float, float]], team: Sequence[Operator]) -> list[StayNeed]:
    """Who may watch each of ``segments`` (the robot's critical segments, or wider ones
    merging several) and how many at once: an operator with every skill any segment inside
    asks for, the largest count among them.

    Raises
    ------
    InfeasibleError
        When fewer operators can watch a stay than it needs (named, with the skills).
    """
    out = []
    for j, (lo, hi) in enumerate(segments):
        inside = [k for k, (s, f) in enumerate(robot.critical) if lo - 1e-9 * max(1.0, lo) <= s and f <= hi + 1e-9 * max(1.0, hi)]
        skills = frozenset().union(*(robot.skills_for(k) for k in inside)) if inside else frozenset(x for x in (robot.type,) if x)
        count = max((robot.need(k).operators for k in inside), default=1)
        able = tuple(o for o, person in enumerate(team) if person.can_watch(skills))
        if len(able) < count:
            what = f" with the skill(s) {', '.join(sorted(skills))}" if skills else ""
            raise InfeasibleError(
                f"infeasible: robot {robot.name}'s critical segment {j + 1} needs {count} operator(s){what}, "
                f"but only {len(able)} can watch it"
            )
        out.append(StayNeed(able, count))
    return out


def _wanted_stops(path: Sequence[Cell], arcs: Sequence[float], segments, approach: Sequence[bool]) -> list[float]:
    """Where a robot with acceleration limits stops besides its start and goal: the cells its
    discrete path waits in, and the cell before each stay with ``approach`` (to wait for its
    operators outside the segment)."""
    wanted, k = set(), 0
    for a, b in zip(path, path[1:]):
        if tuple(a) == tuple(b):
            wanted.add(arcs[k])
        else:
            k += 1
    for (s, _), stop in zip(segments, approach, strict=True):
        before = [x for x in arcs if x < s - 1e-9 * max(1.0, s)]
        if stop and before:
            wanted.add(before[-1])
    return sorted(wanted)


def shared_mission(
    scenario: Scenario,
    graph: TemporalPlanGraph,
    paths: Sequence[Sequence[Cell]] | None,
    *,
    radius: float,
    margin: Margin | None = None,
    stretch: Sequence[Sequence[float] | None] | None = None,
    stops: Sequence[Sequence[float]] | None = None,
    robust: bool = False,
    approach: Sequence[Sequence[bool] | None] | None = None,
) -> SharedMission:
    """The scenario's robots on the graph's routes (requests, in order) and their lanes, as
    one mission (module docstring). ``stretch`` per robot and leg slows legs down (a robust
    plan's reservations); ``stops`` reuses the legs of an earlier call; ``robust`` makes
    every precedence strict (on the reserved times: no tight lags, which assume full speed);
    ``approach`` says per robot with limits and stay whether it stops before it: at the cell
    before it on the map, at its run-up point on a lane (default: before every stay)."""
    requests = [r for r in scenario.robots if isinstance(r, RouteRequest)]
    routed = {r.name: routed_robot(scenario.grid, r, cells) for r, cells in zip(requests, graph.routes, strict=True)}
    robots = tuple(routed[r.name] if isinstance(r, RouteRequest) else r for r in scenario.robots)
    problem = Problem(scenario.operators, robots, scenario.switch_time, team=scenario.team)
    team = crew(problem)
    body, g = [], 0
    for r in scenario.robots:
        body.append(g if isinstance(r, RouteRequest) else None)
        g += isinstance(r, RouteRequest)
    segments = [stay_segments(r, margin) for r in robots]
    needs = [segment_needs(r, seg, team) for r, seg in zip(robots, segments, strict=True)]
    if stops is None:
        bodies = [robots[i] for i, b in enumerate(body) if b is not None]
        wanted = []
        for i, b in enumerate(body):
            if b is not None:
                path = paths[b] if paths is not None else graph.routes[b]
                before = approach[i] if approach is not None and approach[i] is not None else [True] * len(segments[i])
                wanted.append(_wanted_stops(path, cell_arcs(graph.routes[b]), segments[i], before))
        graph_stops = leg_stops(graph, bodies, wanted)
        stops = []
        for i, b in enumerate(body):
            if b is not None:
                stops.append(graph_stops[b])
                continue
            choice = None if approach is None or approach[i] is None else ["run-up" if a else "fly" for a in approach[i]]
            lane = lane_chain(replace(robots[i], critical=segments[i]), i, needs[i], choice)
            stops.append([leg.points[0][1] for leg in lane.legs] + [robots[i].length])
    chains, legs_of = [], []
    for i, robot in enumerate(robots):
        legs = legs_along(robot, stops[i], None if stretch is None else stretch[i])
        if not legs and body[i] is None:
            legs = [Leg(0.0, ((0.0, 0.0),))]
        legs_of.append(legs)
        checks = [c.position for c in robot.checks]
        model = "full speed" if robot.acceleration is None else "velocity-continuous, rest to rest between stops"
        if stretch is not None and stretch[i] is not None:
            model += ", legs reserved at their quantile times"
        stays = stays_along(i, legs, stops[i], segments[i], needs[i], checks)
        # A robot parked in a dangerous start cell holds its operators from t = 0 (Robot.starts_inside).
        stays = [replace(stay, from_start=robot.inside_from_start(stay.segment)) for stay in stays]
        chains.append(Chain(tuple(legs), tuple(stays), model))
    graph_robots = [i for i, b in enumerate(body) if b is not None]
    tight = [robots[i].acceleration is None and not robots[i].checks and not robust and (stretch is None or stretch[i] is None) for i in graph_robots]
    precedences, anchors = graph_precedences(
        graph, [robots[i] for i in graph_robots], [stops[i] for i in graph_robots], [legs_of[i] for i in graph_robots], graph_robots,
        radius=radius, tight=tight,
    )
    keys = []
    for i, chain in enumerate(chains):
        for stay in chain.stays:
            leg, offset = stay.entry
            if body[i] is not None and graph.steps[body[i]]:
                arcs = cell_arcs(graph.routes[body[i]])
                move = min(bisect.bisect_left(arcs, stops[i][leg] - 1e-9 * max(1.0, stops[i][leg])), len(graph.steps[body[i]]) - 1)
                keys.append(graph.steps[body[i]][move] + offset)
            else:
                keys.append(sum(leg_.duration for leg_ in chain.legs[:leg]) + offset)
    mission = Mission(tuple(chains), team, scenario.switch_time, tuple(precedences))
    return SharedMission(mission, robots, tuple(tuple(s) for s in stops), tuple(segments), tuple(anchors), tuple(body), tuple(keys))


@functools.lru_cache(maxsize=8)  # every candidate of one mission states the same bound
def route_bounds(scenario: Scenario) -> tuple[tuple[float, str], ...]:
    """Route-independent bounds on the makespan, (value, name): the longest time any robot
    needs for its shortest route (or its lane), as fast as its limits allow, never waiting;
    and the operators' least work over any routes, shared (``routing.operator_load_bound``)."""
    shortest = shortest_robots(scenario)
    times = [0.0]
    for r in scenario.robots:
        robot = shortest[r.name] if isinstance(r, RouteRequest) else r
        if robot.acceleration is None:
            times.append(robot.length / robot.speed)
        else:
            times.append(free_run(robot.length, robot.speed, *limits(robot))[-1][0])
    travel = (max(times), "longest shortest-route travel time (as fast as the limits allow)")
    return travel, (operator_load_bound(scenario), "operators' least work on any routes, shared")


def route_bound(scenario: Scenario) -> float:
    """The best of :func:`route_bounds`: no plan of the scenario, on any routes, beats it."""
    return max(value for value, _ in route_bounds(scenario))


def route_bound_name(scenario: Scenario) -> str:
    """Which of :func:`route_bounds` binds."""
    return max(route_bounds(scenario))[1]


def swap_steps(mission: Mission) -> int:
    """The local search's swaps for ``mission``: 30 per stay (at least 100), fewer where each
    serial schedule is large (:data:`SWAP_WORK`); a number, so that the answer does not
    depend on the machine's speed."""
    size = sum(len(c.legs) for c in mission.chains) + len(mission.precedences) + 1
    return min(max(100, 30 * len(mission.stays)), SWAP_WORK // size)


def _schedule(
    shared: SharedMission, *, time_limit: float, seed: int, target: float = 0.0, order: Sequence[int] | None = None,
    deadline: float | None = None,
) -> Schedule:
    """The core's greedy on the mission (``schedule_mission``): ``order`` (default: the
    discrete solution's order of entries) first, the priority orders and the order of the
    earliest entries the precedences allow, then a local search of :func:`swap_steps` swaps,
    stopping at ``target``; ``time_limit`` and ``deadline`` (``time.monotonic()``) only cap
    it. When no order places every stay and ``order`` was given, once more with the discrete
    solution's order."""
    names = [r.name for r in shared.robots]
    first = order if order is not None else (shared.order() if shared.keys else None)
    options = {"time_limit": time_limit, "seed": seed, "names": names, "target": target, "steps": swap_steps(shared.mission), "deadline": deadline}
    try:
        return schedule_mission(shared.mission, order=first, **options)
    except InfeasibleError:
        if order is None or not shared.keys:
            raise
        return schedule_mission(shared.mission, order=shared.order(), **options)


def _core_plan(scenario: Scenario, shared: SharedMission, schedule: Schedule, *, radius: float, started: float, stats: dict) -> Plan:
    routed = Problem(scenario.operators, shared.robots, scenario.switch_time, robot_radius=radius, team=scenario.team)
    plan = plan_of(routed, schedule, lower_bound=route_bound(scenario), solver="shared-map", stats=stats)
    stays = len(shared.mission.stays)
    return replace(plan, stats={**plan.stats, "seconds": round(time.monotonic() - started, 4), "timing": "planning core (serial schedules)", "stays": stays})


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
    seed: int = 0,
    exact: bool = False,
    workers: int = 8,
    deadline: float | None = None,
) -> Plan:
    """Time synchronous discrete paths (of the scenario's route requests, in order) through
    their plan graph, with attention; unchecked. ``deadline`` (``time.monotonic()``, default
    ``time_limit`` from now) caps every search: past it each returns its best so far.

    With ``exact`` and at most :data:`EXACT_ROBOTS` robots, CP-SAT then times the core's
    mission (warm-started from the greedy's schedule, on ``workers`` threads): optimal for
    that model (these routes, their plan graph, these stops) when it says so.

    The planning core times every scenario (module docstring). For identical operators and
    robots at full speed without checks or counts, the graph is also timed as before and the
    shorter plan wins: ``attended`` says the paths never have more than p robots needing an
    operator at a step, so the operators' order is read from the steps (no repair, no
    deadlock); else stay precedences are added where more than p overlap (repair).

    Raises
    ------
    InfeasibleError, NoPlanFoundError
        When neither timing finds a plan (the first reason).
    """
    started = time.monotonic()
    deadline = started + time_limit if deadline is None else min(deadline, started + time_limit)
    graph = temporal_plan_graph(paths)
    stats = {
        "discrete_steps": len(paths[0]) - 1 if paths else 0,
        "precedences": len(graph.precedences),
        "bound": route_bound_name(scenario),
    }
    if margin is not None:
        stats["margin"] = {"seconds": margin.seconds, "fraction": margin.fraction}
    plans, failures = [], []
    if _plain(scenario, graph):
        try:
            plans.append(_graph_plan(
                scenario, names, speeds, graph, time_limit=max(0.05, deadline - time.monotonic()), solver=solver, attended=attended, radius=radius,
                margin=margin, stats=stats,
            ))
        except (InfeasibleError, NoPlanFoundError, ValueError) as exc:
            failures.append(exc)
    try:
        budget = max(0.1, min(1.0, time_limit / 4) if plans else time_limit / 2)
        shared, schedule = _best_stops(scenario, graph, paths, radius=radius, margin=margin, time_limit=budget, seed=seed, deadline=deadline)
        found = {"precedences": len(shared.mission.precedences)}
        bound = route_bound(scenario)
        if exact and len(shared.robots) <= EXACT_ROBOTS and schedule.makespan > bound * (1 + 1e-9) + 1e-9 and time.monotonic() < deadline:
            # Half of what is left, and never beyond the deadline (CP-SAT stops at its limit).
            left = max(0.05, min(time_limit - (time.monotonic() - started), deadline - time.monotonic()) / 2)
            better, info = solve_mission_exact(shared.mission, time_limit=left, seed=seed, workers=workers, hint=schedule, horizon=schedule.makespan, lower=bound)
            found |= {"model_status": info.get("model_status"), "timing": "planning core (CP-SAT, warm-started from serial schedules)"}
            if better is not None and better.makespan < schedule.makespan:
                schedule = better
        plan = _core_plan(scenario, shared, schedule, radius=radius, started=started, stats={**stats, "precedences": len(shared.mission.precedences)})
        plans.append(replace(plan, stats={**plan.stats, **found}))
    except (InfeasibleError, NoPlanFoundError) as exc:
        failures.append(exc)
    if not plans:
        if attended and isinstance(failures[0], ValueError):
            raise failures[0]
        raise next((f for f in failures if not isinstance(f, ValueError)), failures[0])
    plan = min(plans, key=lambda p: p.makespan)
    return plan if margin is None else replace(plan, margin=margin)


def _best_stops(
    scenario: Scenario, graph: TemporalPlanGraph, paths, *, radius: float, margin: Margin | None, time_limit: float, seed: int,
    deadline: float | None = None,
) -> tuple[SharedMission, Schedule]:
    """The mission scheduled by the core; with robots with acceleration limits, the best of
    three choices of where they stop before their stays: before every stay, before none
    (they drive through at speed, waiting further back when they must), and before those
    where the second choice's schedule held them (the dynamics' "waited" rule). Every choice
    is tried (each search stops by its steps); ``time_limit`` and ``deadline`` only cap it:
    past either, no further choice is tried and a search returns its best so far."""
    target = route_bound(scenario)
    deadline = time.monotonic() + time_limit if deadline is None else min(deadline, time.monotonic() + time_limit)
    shared = shared_mission(scenario, graph, paths, radius=radius, margin=margin)
    if all(r.acceleration is None for r in shared.robots):
        return shared, _schedule(shared, time_limit=time_limit, seed=seed, target=target, deadline=deadline)
    share = time_limit / 3
    results, failure = [], None
    flying = [None if r.acceleration is None else [False] * len(shared.segments[i]) for i, r in enumerate(shared.robots)]
    choices = [None, flying]
    k, cost = 0, 0.0
    # A further choice only while time is left for one more (each takes about as long as the
    # first): on a quiet machine every choice is tried, on a loaded one none overruns the limit.
    while k < len(choices) and (not results or time.monotonic() + cost < deadline):
        began = time.monotonic()
        try:
            mission = shared if choices[k] is None else shared_mission(scenario, graph, paths, radius=radius, margin=margin, approach=choices[k])
            results.append((mission, _schedule(mission, time_limit=share, seed=seed, target=target, deadline=deadline)))
        except InfeasibleError as exc:
            failure = failure or exc
        cost = max(cost, time.monotonic() - began)
        if choices[k] is flying and results and results[-1][0] is not shared:
            waited = _waited(*results[-1])
            if waited != flying:
                choices.append(waited)
        k += 1
    if not results:
        raise failure
    return min(results, key=lambda r: r[1].makespan)


def _waited(shared: SharedMission, schedule: Schedule) -> list[list[bool] | None]:
    """Per robot with limits and stay: whether the schedule holds the robot before the leg
    on which it enters the stay (its departure later than the previous leg's end)."""
    out: list[list[bool] | None] = []
    for i, robot in enumerate(shared.robots):
        if robot.acceleration is None:
            out.append(None)
            continue
        chain, times = schedule.chains[i], schedule.departures[i]
        row = [False] * len(shared.segments[i])
        for stay in chain.stays:
            k = stay.entry[0]
            ready = times[k - 1] + chain.legs[k - 1].duration if k else 0.0
            row[stay.segment] = times[k] > ready + 1e-9 * max(1.0, ready)
        out.append(row)
    return out


def _plain(scenario: Scenario, graph: TemporalPlanGraph) -> bool:
    """Whether the graph's own timing applies: identical operators, robots at full speed
    crossing their segments one operator each, no checks, no lanes, none parked in a
    dangerous start cell (the graph's timing starts a stay on departure; the core from t = 0)."""
    if scenario.team or not all(isinstance(r, RouteRequest) and r.acceleration is None for r in scenario.robots):
        return False
    for request, cells in zip(scenario.robots, graph.routes, strict=True):
        robot = routed_robot(scenario.grid, request, cells)
        if robot.checks or robot.starts_inside or any(robot.need(k).operators != 1 for k in range(len(robot.critical))):
            return False
    return True


def _graph_plan(
    scenario: Scenario, names, speeds, graph: TemporalPlanGraph, *, time_limit: float, solver: str, attended: bool, radius: float,
    margin: Margin | None, stats: dict,
) -> Plan:
    """The graph timed by mapf.schedule (identical operators only): the operators' order from
    the steps (``attended``), or repair."""
    started = time.monotonic()
    grid = scenario.grid
    requests = [r for r in scenario.robots if isinstance(r, RouteRequest)]
    robots = [routed_robot(grid, r, cells) for r, cells in zip(requests, graph.routes, strict=True)]
    critical = [r.critical if margin is None else expand_segments(r, margin) for r in robots]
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
    routed = Problem(scenario.operators, tuple(robots), scenario.switch_time, robot_radius=radius)
    return plan_from_policies(
        routed,
        policies,
        stays=[stay for _, stay in named],
        operator_of_stay=[o for o, _ in named],
        lower_bound=route_bound(scenario),
        status="feasible",  # "optimal" when the makespan meets the bound
        solver=solver,
        stats={**stats, "seconds": round(time.monotonic() - started, 4), "stay_precedences": timed.added, "timing": "plan graph (operators' order from the steps)" if attended and margin is None else "plan graph (repair)"},
    )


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
    robust: Robustness | None = None,
    seed: int = 0,
) -> Plan:
    """A checked, collision-free, attended plan for robots sharing a map (with ``margin``:
    supervision padded around every stay; with ``robust``: legs reserved for speed noise,
    see :func:`robust_shared_plan`).

    With ``routes`` (one per route request, e.g. from a re-planning mode) the robots keep
    them; with neither routes nor a discrete solution, their shortest routes. With a discrete
    solution (synchronous paths, e.g. from a MAPF solver, in the order of the scenario's
    route requests) its own steps give the operators' first order; if it cannot be timed,
    its routes are re-timed with the operators in mind; if even that fails, its graph is
    timed by repair. Robots with a fixed trajectory share the operators only.

    Raises
    ------
    InfeasibleError
        When the routes cannot be timed without two robots meeting (the pair is named), or a
        stay finds no operators able to watch it.
    NoPlanFoundError
        When the operators cannot be ordered (the robots are named).
    PlanCheckError
        When the checker or the collision test rejects the plan (a bug).
    """
    deadline = time.monotonic() + time_limit
    plan, paths = _plan_routes(scenario, routes=routes, discrete=discrete, radius=radius, time_limit=time_limit, margin=margin, seed=seed, deadline=deadline)
    if robust is not None:
        plan = robust_shared_plan(
            scenario, paths, robust, radius=radius, margin=margin, time_limit=max(0.5, deadline - time.monotonic()), seed=seed,
        )
    return require_checked(scenario, plan, radius)


def require_checked(scenario: Scenario, plan: Plan, radius: float) -> Plan:
    """The plan, checked on the scenario and on its routed problem with bodies (the exact
    collision test); raises PlanCheckError (a bug) otherwise."""
    routed = Problem(scenario.operators, plan.robots, scenario.switch_time, robot_radius=radius, team=scenario.team)
    require_valid(scenario, plan, "the shared-map planner")
    return require_valid(routed, plan, "the shared-map planner")


def require_parked_watched(scenario: Scenario) -> None:
    """Raise :class:`InfeasibleError` when the robots parked in dangerous start cells need
    more operators at t = 0 than there are: they are all watched from the start
    (docs/glossary.md), before any route or timing is searched for."""
    parked = [(r.name, scenario.grid.zone_at(r.start)) for r in scenario.robots
              if isinstance(r, RouteRequest) and r.start != r.goal and scenario.grid.is_dangerous(r.start)]
    needed = sum(zone.operators for _, zone in parked)
    if needed > scenario.operators:
        raise InfeasibleError(
            f"infeasible: robots {', '.join(name for name, _ in parked)} start in dangerous cells and need "
            f"{needed} operators at t = 0, but there are {scenario.operators}"
        )


def _plan_routes(
    scenario: Scenario, *, routes, discrete, radius: float, time_limit: float, margin: Margin | None, seed: int, exact: bool = False,
    workers: int = 8, deadline: float | None = None,
) -> tuple[Plan, list[list[Cell]]]:
    """The unchecked plan of :func:`plan_shared_map` and the discrete paths it timed; every
    search stops by ``deadline`` (``time.monotonic()``) or ``time_limit`` from now, the
    earlier, with what it has (each step that must run to give any plan runs at least
    half a second)."""
    requests = [r for r in scenario.robots if isinstance(r, RouteRequest)]
    names, speeds = [r.name for r in requests], [r.speed for r in requests]
    if discrete is None:
        routes = [shortest_robots(scenario)[r.name].path for r in requests] if routes is None else [[tuple(c) for c in r] for r in routes]
    else:
        routes = [[tuple(c) for k, c in enumerate(p) if k == 0 or tuple(c) != tuple(p[k - 1])] for p in discrete]
    danger = [[bool(scenario.grid.is_dangerous(c)) for c in cells] for cells in routes]
    lanes = [r for r in scenario.robots if not isinstance(r, RouteRequest)]
    if scenario.operators == 0 and (any(len(d) > 1 and any(d) for d in danger) or any(r.critical for r in lanes)):
        raise InfeasibleError("infeasible: robots must cross dangerous cells or critical segments but there are 0 operators")
    require_parked_watched(scenario)
    deadline = time.monotonic() + time_limit if deadline is None else min(deadline, time.monotonic() + time_limit)
    options = {"solver": "shared-map", "radius": radius, "margin": margin, "seed": seed, "exact": exact, "workers": workers, "deadline": deadline}

    def left() -> float:  # each step gets what the earlier ones left (half a second at least)
        return max(0.5, deadline - time.monotonic())

    attended = margin is None  # padded stays no longer match the discrete steps
    if discrete is not None:
        try:
            plan = plan_from_discrete(scenario, names, speeds, discrete, attended=attended, time_limit=left(), **options)
            return plan, [list(map(tuple, p)) for p in discrete]
        except (ValueError, InfeasibleError, NoPlanFoundError):
            pass  # more than p need an operator at a step, or robots rotate: re-time the routes
    try:
        paths = plan_fixed_routes(routes, names, danger=danger, operators=scenario.operators, time_limit=left())
        return plan_from_discrete(scenario, names, speeds, paths, attended=attended, time_limit=left(), **options), paths
    except InfeasibleError:
        if discrete is None:
            raise
        plan = plan_from_discrete(scenario, names, speeds, discrete, time_limit=left(), **options)  # repair (may be cyclic too)
        return plan, [list(map(tuple, p)) for p in discrete]


def replan_with_bodies(
    scenario: Scenario,
    mode: str = "joint",
    *,
    radius: float = DEFAULT_RADIUS,
    time_limit: float = 30.0,
    seed: int = 0,
    margin: Margin | None = None,
    robust: Robustness | None = None,
    **replan_options,
) -> Plan:
    """``--replan MODE`` for robots that share a map: candidate route sets, each kept apart
    and attended by :func:`plan_shared_map`; the plan with the smallest makespan wins.

    The candidates are, for ``joint`` first, discrete MAPF solutions (``mapf.discrete``:
    routes chosen for collisions and the operators; on an 8-connected map also a 4-connected
    one), then the shortest routes and, for a mode other than ``none``, the routes that mode
    chooses for the operators (``replan``, bodies and acceleration limits ignored; for joint
    with over 50 robots, the shortest routes and the mode's only when the MAPF candidates
    gave no plan). Each search stops by its own budget of steps, so that equal inputs give
    equal plans on a quiet or a mildly loaded machine; ``time_limit`` is a hard cap: on a
    loaded one the candidates after the first are tried only while time is left for them,
    and every search returns its best so far at the deadline (only the final check comes
    after). A candidate whose routes cannot be kept apart
    drops out; when all do, the first reason is raised. Robots with a fixed trajectory keep
    it and share the operators. With ``robust`` the nominal winner's routes and the shortest
    ones are then planned for the speed noise (:func:`robust_shared_plan`), and the robust
    plans compete (so that what re-planning saved compares robust plans).

    Raises
    ------
    InfeasibleError, NoPlanFoundError
        When no candidate's routes can be timed (the robots in the way are named).
    """
    from .replan import REPLAN_MODES, replan

    if mode not in REPLAN_MODES:
        raise InputError(f"unknown re-planning mode {mode!r}; choose one of {', '.join(REPLAN_MODES)}")
    started = time.monotonic()
    # The exact solver times each candidate's mission with CP-SAT too (small missions only).
    exact = replan_options.get("solver") == "exact"
    workers = int((replan_options.get("solver_options") or {}).get("workers", 8))
    requests = [r for r in scenario.robots if isinstance(r, RouteRequest)]
    shortest_robots(scenario)  # a goal no route reaches is refused first, naming the robot
    require_parked_watched(scenario)
    plans: dict[str, Plan] = {}
    paths_of: dict[str, list[list[Cell]]] = {}
    failures: list[Exception] = []
    # A robust plan keeps a share of the time for its own scheduling after the candidates.
    horizon = time_limit * (0.6 if robust is not None else 1.0)
    # Every search stops by its own budget of steps (the answer does not depend on the
    # machine's speed); the deadlines only cap them, so that a loaded machine still keeps
    # the time limit (with a worse plan): the candidates' by the horizon, the robust plans'
    # by the limit. Only the final check comes after.
    deadline = started + time_limit
    candidates_deadline = started + horizon

    def left() -> float:
        return horizon - (time.monotonic() - started)

    def attempt(name: str, **where) -> None:
        try:
            plans[name], paths_of[name] = _plan_routes(
                scenario, radius=radius, margin=margin, seed=seed, exact=exact, workers=workers, deadline=candidates_deadline, **where,
            )
        except (InfeasibleError, NoPlanFoundError) as exc:
            failures.append(exc)

    if mode == "joint" and requests:
        # Re-routing for collisions and operators together first, the strongest candidates:
        # discrete MAPF solutions (LaCAM, LNS, repair for the operators), timed through
        # their plan graphs. On an 8-connected map a 4-connected solution competes too: it
        # takes more steps, but straight and square moves follow each other with no lag,
        # while diagonal ones often must wait for the robot ahead (tpg.tight_lag).
        from ..mapf.discrete import solve_discrete

        grids = {"mapf": scenario.grid}
        if scenario.grid.connectivity == 8:
            grids["mapf-4"] = replace(scenario.grid, connectivity=4)
        budget = max(1, int(MAPF_NEIGHBOURHOODS_PER_SECOND * time_limit))  # the search's steps; its share only caps it
        cost = 0.0  # what a candidate took (solving and timing): the next must have room for as much
        for name, grid in grids.items():
            # The second gets what the first left when the first gave no plan.
            share = 0.35 * horizon if plans or name == "mapf" else max(0.35 * horizon, left() - 0.2 * horizon)
            share = min(share, left() - 0.15 * horizon)
            if plans and (share < 0.5 or left() < cost):
                break  # no room to solve and time another candidate within the limit (a loaded machine)
            share = max(0.5, share)
            began = time.monotonic()
            try:
                solution = solve_discrete(
                    grid, [r.start for r in requests], [r.goal for r in requests], time_limit=share, seed=seed,
                    operators=scenario.operators, budget=budget,
                )
            except (InfeasibleError, NoPlanFoundError) as exc:
                failures.append(exc)
                continue
            # Re-timing a solution that is not attended rarely succeeds where its repair did not.
            timing = left() if solution.stats.get("attended", True) else min(left(), 0.1 * horizon)
            attempt(name, routes=None, discrete=solution.paths, time_limit=max(0.5, timing))
            cost = max(cost, time.monotonic() - began)
    # The shortest routes, then the mode's routes for the operators alone (its plan ignores
    # bodies: only the routes are used), kept apart by waiting; skipped when time is out.
    # (For joint with many robots only when the MAPF candidates failed: keeping 200 robots
    # apart on their shortest routes by waiting alone spent the time left and failed, and the
    # operator-only re-planning loop does not keep to short time limits at that size.)
    crowded = mode == "joint" and len(requests) > 50 and bool(plans)
    for name in ("shortest", mode):
        if crowded or (plans and left() <= 0.2 * horizon):
            break
        routes = None
        if name != "shortest":
            if mode == "none" or not requests or left() <= 0.4 * horizon:
                break
            routes = _mode_routes(scenario, mode, replan, time_limit=max(1.0, min(horizon / 3, left() / 2)), seed=seed, **replan_options)
            if routes is None:
                break
        attempt(name, routes=routes, discrete=None, time_limit=max(0.5, left()))
    if not plans:
        if not failures:
            raise NoPlanFoundError(f"no plan found within {time_limit:g} s: give more time (a longer time limit)")
        raise failures[0]
    chosen = min(plans, key=lambda k: (plans[k].makespan, k != "shortest"))
    best, base = plans[chosen], plans.get("shortest")
    if robust is not None:
        # The winner and the shortest routes planned for the noise; the robust plans compete.
        names = [chosen] + (["shortest"] if base is not None and chosen != "shortest" else [])
        robust_plans: dict[str, Plan] = {}
        for k, name in enumerate(names):
            if robust_plans and time.monotonic() >= deadline:
                break
            budget = max(0.2, (deadline - time.monotonic()) / (len(names) - k))
            try:
                robust_plans[name] = robust_shared_plan(scenario, paths_of[name], robust, radius=radius, margin=margin, time_limit=budget, seed=seed)
            except (InfeasibleError, NoPlanFoundError) as exc:
                failures.insert(0, exc)
        if not robust_plans:
            raise failures[0]
        chosen = min(robust_plans, key=lambda k: (robust_plans[k].makespan, k != "shortest"))
        best, base = robust_plans[chosen], robust_plans.get("shortest")
    best = require_checked(scenario, best, radius)
    shortest = {name: robot.path for name, robot in shortest_robots(scenario).items()}
    finish_before = {} if base is None else {r.name: p.finish_time for r, p in zip(base.robots, base.policies)}
    per_robot = {
        r.name: {"replanned": r.path != shortest[r.name]} if r.name in shortest else {"replanned": False}
        for r in best.robots
    }
    for r, p in zip(best.robots, best.policies):
        if r.name in finish_before:
            per_robot[r.name]["time_saved"] = round(finish_before[r.name] - p.finish_time, 6)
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


def _mode_routes(scenario: Scenario, mode: str, replan, *, time_limit: float, seed: int, **options) -> list | None:
    """The routes ``mode`` chooses for the operators alone (bodies and acceleration limits
    ignored: only its routes are used), per route request; None when it cannot plan them."""
    plain = tuple(replace(r, acceleration=None, deceleration=None) if r.acceleration is not None else r for r in scenario.robots)
    try:
        routed = replan(replace(scenario, collisions=False, robots=plain), mode, time_limit=time_limit, seed=seed, **options)
    except (InputError, InfeasibleError, NoPlanFoundError):
        return None  # that mode's scheduler refuses or cannot plan this mission: no candidate
    by_name = {r.name: r.path for r in routed.robots}
    return [by_name[r.name] for r in scenario.robots if isinstance(r, RouteRequest)]


# --- Robust plans with bodies: legs reserved at their quantile times. ---


@dataclass(frozen=True)
class _Steps:
    """One robot's executed steps (``waypoints.route_for``) against its legs: the nominal
    time of each step, the share of each step in each leg (by length), the stands per leg,
    and the waypoints' positions."""

    positions: np.ndarray
    nominal: np.ndarray  # (steps,)
    share: np.ndarray  # (steps, legs)
    stands: np.ndarray  # (legs,) seconds standing at checks inside each leg
    checks: tuple[tuple[float, float], ...]  # (position, seconds)


def _steps_of(robot: Robot, stops: Sequence[float], legs: Sequence[Leg]) -> _Steps:
    positions = np.asarray(route_for(robot).positions, dtype=float)
    lengths = np.diff(positions)
    # Nominal driving times: the legs back to back, waiting nowhere (stands excluded).
    back_to_back = Policy(*_concatenated(legs)) if legs else None
    nominal = np.zeros(lengths.size)
    for k in range(lengths.size):
        if back_to_back is not None and lengths[k] > 0:
            nominal[k] = max(0.0, back_to_back.arrival(positions[k + 1]) - back_to_back.departure(positions[k]))
    share = np.zeros((lengths.size, max(1, len(stops) - 1)))
    for j, (a, b) in enumerate(zip(stops, stops[1:])):
        overlap = np.clip(np.minimum(positions[1:], b) - np.maximum(positions[:-1], a), 0.0, None)
        share[:, j] = np.divide(overlap, lengths, out=np.zeros_like(overlap), where=lengths > 0)
    checks = tuple(sorted((c.position, c.supervision.reserve) for c in robot.checks))
    stands = np.zeros(share.shape[1])
    for x, reserve in checks:
        if len(stops) > 1:
            stands[leg_of(stops, x, leaving=False)] += reserve
    return _Steps(positions, nominal, share, stands, checks)


def _concatenated(legs: Sequence[Leg]) -> tuple[tuple, tuple | None]:
    points, speeds, clock = [legs[0].points[0]], [0.0], 0.0
    continuous = any(leg.speeds is not None for leg in legs)
    for leg in legs:
        for k in range(1, len(leg.points)):
            points.append((clock + leg.points[k][0], leg.points[k][1]))
            speeds.append(leg.speeds[k] if leg.speeds is not None else 0.0)
        clock += leg.duration
    return tuple(points), tuple(speeds) if continuous else None


def _stretch(steps: Sequence[_Steps], samples: Sequence[np.ndarray], legs: Sequence[Sequence[Leg]], level: float) -> list[list[float]]:
    """Per robot and leg, how much slower than nominal its driving is reserved: the largest
    ratio, over the waypoints of the leg, of the sampled driving time from the leg's start
    to the waypoint at quantile ``level`` over its nominal time (at least 1). One factor per
    leg keeps a run velocity-continuous; taking every prefix makes each stay's entry and exit
    and each precedence's point inside the leg reserved too, not just its end."""
    out = []
    for st, times, row in zip(steps, samples, legs, strict=True):
        if not row or not st.nominal.size:
            out.append([1.0] * len(row))
            continue
        factors = []
        for j in range(len(row)):
            inside = st.share[:, j] > 0
            if not inside.any():
                factors.append(1.0)
                continue
            prefix = np.cumsum(times[:, inside] * st.share[inside, j], axis=1)
            nominal = np.cumsum(st.nominal[inside] * st.share[inside, j])
            quantile = np.quantile(prefix, level, axis=0)
            ratios = np.divide(quantile, nominal, out=np.ones_like(quantile), where=nominal > 1e-12)
            factors.append(max(1.0, float(ratios.max())))
        out.append(factors)
    return out


class _Realised:
    """Executions of a shared-map schedule in sampled scenarios: robots hold before each stay
    until its planned entry (the controller's hold to plan), keep the plan graph's order
    (strict: a move starts once the move ahead has ended), drive every step in its sampled
    time and stand at checks for their reserved time."""

    def __init__(self, shared: SharedMission, schedule: Schedule, steps: Sequence[_Steps], samples: Sequence[np.ndarray]) -> None:
        self.shared, self.schedule, self.steps = shared, schedule, steps
        self.count = samples[0].shape[0] if samples else 0
        # Cumulative driving time at each waypoint, per scenario.
        self.clock = [np.concatenate((np.zeros((self.count, 1)), np.cumsum(t, axis=1)), axis=1) for t in samples]
        self.samples = samples
        mission = shared.mission
        into: dict[tuple[int, int], list[tuple[tuple[int, int], float, float]]] = {}
        for p, anchor in zip(mission.precedences, shared.anchors, strict=True):
            if anchor is None:
                raise ValueError("a robust mission has only strict precedences")
            into.setdefault(p.after, []).append((p.before, *anchor))
        holds: dict[tuple[int, int], list[tuple[float, float]]] = {}
        for i, chain in enumerate(mission.chains):
            for stay, (entry, _) in zip(chain.stays, schedule.stay_times(i), strict=True):
                holds.setdefault((i, stay.entry[0]), []).append((shared.segments[i][stay.segment][0], entry))
        self.departure: dict[tuple[int, int], np.ndarray] = {}
        for node in _topological(mission):
            i, k = node
            stops = shared.stops[i]
            t = np.zeros(self.count)
            if k > 0:
                t = self.departure[(i, k - 1)] + self.offset(i, k - 1, stops[k], leaving=True)
            for before, arc_a, arc_b in into.get(node, ()):
                j, m = before
                t = np.maximum(t, self.departure[before] + self.offset(j, m, arc_a, leaving=False) - self.offset(i, k, arc_b, leaving=True))
            for arc, entry in holds.get(node, ()):
                t = np.maximum(t, entry - self.offset(i, k, arc, leaving=True))
            self.departure[node] = t

    def offset(self, i: int, k: int, x: float, *, leaving: bool) -> np.ndarray:
        """Per scenario, when robot i is at arc ``x`` after departing leg k (driving only its
        sampled steps, standing at its checks on the way; ``leaving``: after a stand at x)."""
        a = self.shared.stops[i][k]
        return self._at(i, x) - self._at(i, a) + self._stands(i, a, x, leaving)

    def _at(self, i: int, x: float) -> np.ndarray:
        st = self.steps[i]
        if st.nominal.size == 0:
            return np.zeros(self.count)
        k = int(np.clip(np.searchsorted(st.positions, x, side="right") - 1, 0, st.nominal.size - 1))
        length = st.positions[k + 1] - st.positions[k]
        fraction = 0.0 if length <= 0 else min(max((x - st.positions[k]) / length, 0.0), 1.0)
        return self.clock[i][:, k] + fraction * self.samples[i][:, k]

    def _stands(self, i: int, a: float, x: float, leaving: bool) -> float:
        tol = 1e-9 * max(1.0, abs(x))
        return sum(r for c, r in self.steps[i].checks if a + tol < c < x - tol or (leaving and abs(c - x) <= tol and c > a + tol))

    def stays(self) -> list[tuple[int, tuple[int, ...], float, float, np.ndarray, np.ndarray]]:
        """(robot, operators, planned entry, planned exit, realised entries, realised exits) per stay."""
        out = []
        for i, chain in enumerate(self.shared.mission.chains):
            for stay, ops, (entry, exit_) in zip(chain.stays, self.schedule.operators[i], self.schedule.stay_times(i), strict=True):
                s, f = self.shared.segments[i][stay.segment]
                real_entry = self.departure[(i, stay.entry[0])] + self.offset(i, stay.entry[0], s, leaving=True)
                real_exit = self.departure[(i, stay.exit[0])] + self.offset(i, stay.exit[0], f, leaving=True)
                out.append((i, ops, entry, exit_, real_entry, real_exit))
        return out

    def finish(self) -> np.ndarray:
        finish = np.zeros(self.count)
        for i, robot in enumerate(self.shared.robots):
            legs = len(self.shared.stops[i]) - 1
            if legs > 0:
                finish = np.maximum(finish, self.departure[(i, legs - 1)] + self.offset(i, legs - 1, robot.length, leaving=False))
        return finish


def _topological(mission: Mission) -> list[tuple[int, int]]:
    """The legs in an order that keeps each robot's chain and the precedences (Kahn)."""
    indegree = {(i, k): (1 if k else 0) for i, c in enumerate(mission.chains) for k in range(len(c.legs))}
    out_of: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for p in mission.precedences:
        out_of.setdefault(p.before, []).append(p.after)
        indegree[p.after] += 1
    ready = [n for n, d in indegree.items() if d == 0]
    order = []
    while ready:
        i, k = node = ready.pop()
        order.append(node)
        for n in out_of.get(node, []) + ([(i, k + 1)] if k + 1 < len(mission.chains[i].legs) else []):
            indegree[n] -= 1
            if indegree[n] == 0:
                ready.append(n)
    return order


def _holds(realised: _Realised, mission: Mission, counted: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per scenario: does the operators' schedule hold without re-planning (``counted``:
    never more operators needed at once than there are; else each operator's stays in their
    planned order, switch times between robots, inside their shifts), and does every stay
    end within its planned exit?"""
    stays = realised.stays()
    count = realised.count
    windows = np.ones(count, dtype=bool)
    for _, _, _, exit_, _, real_exit in stays:
        windows &= real_exit <= exit_ + 1e-9 * max(1.0, abs(exit_))
    ok = np.ones(count, dtype=bool)
    if counted:
        need = [mission.stays[k].count for k in range(len(stays))]
        for a, (_, _, _, _, enter_a, _) in enumerate(stays):
            inside = np.zeros(count, dtype=int)
            for b, (_, _, _, _, enter_b, exit_b) in enumerate(stays):
                if b != a:
                    inside += need[b] * ((enter_b <= enter_a) & (enter_a < exit_b))
            ok &= inside + need[a] <= len(mission.team)
        return ok, windows
    by_operator: dict[int, list[int]] = {}
    for k, (_, ops, entry, *_rest) in enumerate(stays):
        for o in ops:
            by_operator.setdefault(o, []).append(k)
    for o, ks in by_operator.items():
        ks.sort(key=lambda k: stays[k][2])
        person = mission.team[o]
        for k in ks:
            _, _, entry, exit_, real_entry, real_exit = stays[k]
            window = person.window_of(entry, exit_, 1e-9 * max(1.0, abs(exit_)))
            if window is not None and math.isfinite(window[1]):
                ok &= real_exit <= window[1] + 1e-9 * max(1.0, window[1])
        for a, b in zip(ks, ks[1:]):
            gap = 0.0 if stays[a][0] == stays[b][0] else mission.switch_time
            ok &= stays[b][4] >= stays[a][5] + gap - 1e-9 * max(1.0, abs(stays[a][3]))
    return ok, windows


def robust_shared_plan(
    scenario: Scenario,
    paths: Sequence[Sequence[Cell]],
    robust: Robustness,
    *,
    radius: float = DEFAULT_RADIUS,
    margin: Margin | None = None,
    time_limit: float = 10.0,
    seed: int = 0,
) -> Plan:
    """A plan of the discrete ``paths`` (and the scenario's lanes) whose operators' schedule
    holds, executed without re-planning, under sampled speed noise with probability
    ``robust.quantile``; unchecked.

    Method (the lanes' robust plans, per leg): sample ``robust.scenarios`` executions of every
    robot's steps; reserve each leg its sampled driving time at a quantile level (the leg
    drives that much slower); make every precedence strict on the reserved times (a robot
    with limits stops at each precedence's target); schedule; execute the schedule in the
    sampled scenarios (holding before each stay until its planned entry, keeping the plan
    graph's order). The level is the lowest at which the schedule holds in the wanted share
    (one-sided 95% above ``robust.quantile``), bisected between the median and the maximum
    (at which every leg fits its reservation in every sample, so that the schedule holds in
    all); the final schedule is verified on fresh scenarios (the level raised when it holds
    less often) and measured on others (``stats["robust"]``).

    Collision-freedom does not rest on the timing: the executed order of the plan graph keeps
    the bodies apart whatever the delays.
    """
    started = time.monotonic()
    deadline = started + time_limit
    graph = temporal_plan_graph(paths)
    # Where robots with limits stop: as in the best nominal plan of these paths.
    nominal_mission, nominal_schedule = _best_stops(
        scenario, graph, paths, radius=radius, margin=margin, time_limit=min(1.0, time_limit / 10), seed=seed, deadline=deadline,
    )
    first = schedule_order(nominal_schedule)  # the nominal plan's order of entries: a strong first order
    base = shared_mission(scenario, graph, paths, radius=radius, margin=margin, stops=nominal_mission.stops, robust=True)
    legs = [c.legs for c in base.mission.chains]
    steps = [_steps_of(r, base.stops[i], legs[i]) for i, r in enumerate(base.robots)]
    rng = np.random.default_rng(robust.seed)
    train, check, test = ([sample_step_times(robust, st.nominal, robust.scenarios, rng) for st in steps] for _ in range(3))
    wanted = min(1.0, robust.quantile + 1.645 * math.sqrt(robust.quantile * (1 - robust.quantile) / robust.scenarios))
    counted = not scenario.team and scenario.switch_time == 0 and all(s.count == 1 for s in base.mission.stays)
    calls = [0]

    failures: list[InfeasibleError] = []

    def at(level: float, scenarios, budget: float) -> tuple[SharedMission | None, Schedule | None, float, float]:
        """The mission reserved at ``level``, its schedule and how often it holds (0 when the
        serial schedules place no order of it: a level that does not do)."""
        calls[0] += 1
        stretch = _stretch(steps, train, legs, level)
        shared = shared_mission(scenario, graph, paths, radius=radius, margin=margin, stretch=stretch, stops=base.stops, robust=True)
        try:
            schedule = _schedule(shared, time_limit=budget, seed=seed, order=first, deadline=deadline)
        except InfeasibleError as exc:
            failures.append(exc)
            return None, None, 0.0, 0.0
        ok, windows = _holds(_Realised(shared, schedule, steps, scenarios), shared.mission, counted)
        return shared, schedule, float(ok.mean()), float(windows.mean())

    quick = lambda: max(0.05, min(0.3, (deadline - time.monotonic()) / 20))  # noqa: E731
    if robust.level is not None:  # a given level (re-plans keep the plan's)
        level = robust.level
    else:
        lo, hi = 0.5, 1.0
        if at(lo, train, quick())[2] >= wanted:
            hi = lo
        while hi - lo > 1e-2 and time.monotonic() < deadline:
            mid = (lo + hi) / 2
            if at(mid, train, quick())[2] >= wanted:
                hi = mid
            else:
                lo = mid
        level = hi
    final = max(0.2, min(2.0, (deadline - time.monotonic()) / 3))
    shared, schedule, share, _ = at(level, check, final)
    for _ in range(5):
        if schedule is not None and (share >= robust.quantile or level >= 1.0 or robust.level is not None):
            break
        if schedule is not None and time.monotonic() >= deadline:
            break  # out of time (a loaded machine): this level's schedule, its share measured below
        level = (level + 1.0) / 2 if 1.0 - level > 1e-2 else 1.0
        shared, schedule, share, _ = at(level, check, final)
    if schedule is None:
        raise NoPlanFoundError(
            f"no schedule found for the routes reserved for speed noise {robust.noise.speed_noise:g} (each order of the stays left a robot "
            f"waiting for itself; {failures[-1]}); plan without noise or with less of it"
        )
    realised = _Realised(shared, schedule, steps, test)
    ok, windows = _holds(realised, shared.mission, counted)
    nominal = _Realised(shared, schedule, steps, [st.nominal[None, :] for st in steps])
    stated, measured = robust_outcome(
        robust, level, coverage=float(ok.mean()), windows=float(windows.mean()),
        nominal_makespan=float(nominal.finish()[0]) if nominal.count else 0.0,
        makespan_quantile=float(np.quantile(realised.finish(), robust.quantile)) if realised.count else 0.0,
        model="legs reserved at their quantile times, plan-graph order strict, holding to planned entries (docs/robust.md)",
        schedules=calls[0],
    )
    stats = {
        "discrete_steps": len(paths[0]) - 1 if paths else 0,
        "precedences": len(shared.mission.precedences),
        "bound": route_bound_name(scenario),
        "robust": measured,
    }
    if margin is not None:
        stats["margin"] = {"seconds": margin.seconds, "fraction": margin.fraction}
    plan = replace(_core_plan(scenario, shared, schedule, radius=radius, started=started, stats=stats), robust=stated)
    return plan if margin is None else replace(plan, margin=margin)
