"""Property-based attacks on the checker: mutate valid solver plans (shift, split, scale, drop or
move attention, reorder, change the claims) and require ``check_plan`` to agree with the
brute-force rational re-check in tests/support/rational_check.py.

Composed plans (the combined model of issue 27: lanes with acceleration limits, named
operators on shifts, k-operator segments, checks, a switch time and margins; a shared map
with bodies, zones, acceleration limits, the team and a lane robot beside; robust plans of
both) are planned once per process and attacked with every mutation above plus those aimed
at the combination: an entry off its operator's shift, one of k operators dropped, a stay
given to an operator without the skill, a braking robot's check stand shortened, a
velocity-continuous robot driven past its limits, a switch gap broken, a robot shifted so
that bodies touch, a margin's supervision shrunk, a routed robot asking its zones for less.

The contract: a plan that is exactly valid is accepted; a plan violated by more than a few
times the stated tolerance (1e-9 relative to the plan's magnitudes plus 1e-9) is rejected.
Violations inside that band may go either way, and mutation sizes span ten orders of
magnitude so that both sides of it are exercised.
"""

from __future__ import annotations

from dataclasses import replace

import functools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rational_check import scale_of, violation_sizes

from attnplan.check import ABSOLUTE_TOLERANCE, RELATIVE_TOLERANCE, check_plan
from attnplan.errors import NoPlanFoundError
from attnplan.instances import random_problem, random_scenario
from attnplan.model import Check, Distribution, Margin, Need, Operator, Plan, Policy, Problem, Robot, Robustness, RouteRequest, Scenario
from attnplan.planning.planner import solve
from attnplan.planning.replan import replan
from attnplan.noise import DriveNoise
from attnplan.planning.shared_map import replan_with_bodies
from attnplan.workspace.grid import Zone, empty_grid, with_rectangles

# Well past the band in which rounding makes the verdict a matter of taste.
BAND = 100


def _integer_problem(rng: np.random.Generator) -> Problem:
    robots = []
    for k in range(int(rng.integers(2, 6))):
        length = int(rng.integers(6, 40))
        cuts = sorted(set(rng.integers(0, length + 1, size=2 * int(rng.integers(0, 3))).tolist()))
        cuts = cuts[: len(cuts) // 2 * 2]
        segments = tuple((float(cuts[i]), float(cuts[i + 1])) for i in range(0, len(cuts), 2) if cuts[i] < cuts[i + 1])
        speed = float(rng.choice([1.0, 1.0, 0.5, 2.0]))
        robots.append(Robot(f"r{k + 1}", float(length), speed, segments))
    operators = int(rng.integers(1, 3))
    switch = float(rng.choice([0.0, 0.0, 1.0]))
    return Problem(operators, tuple(robots), switch)


@functools.cache
def valid_pool() -> list[tuple[Problem, Plan]]:
    """Valid plans from every scheduler, on integer data (so most are exactly valid); planned
    once per process, when a test first asks (not while the suite is collected)."""
    rng = np.random.default_rng(11)
    pool = []
    for k in range(24):
        problem = _integer_problem(rng)
        solver = ("greedy", "exact", "rrt")[k % 3]
        if solver == "rrt" and problem.switch_time > 0:
            problem = Problem(problem.operators, problem.robots, 0.0)  # RRT* has no named operators
        options = {"samples": 800, "seed": k} if solver == "rrt" else {"time_limit": 2.0}
        try:
            plan = solve(problem, solver, **options)
        except NoPlanFoundError:  # RRT* may find nothing within few samples
            continue
        pool.append((problem, plan))
    # A larger mission with decimals, as the benchmarks draw them.
    problem = random_problem(8, 3, rng=np.random.default_rng(3))
    pool.append((problem, solve(problem, "greedy")))
    # The lattice planner, and workspace plans (lengths and segments with sqrt(2) in them),
    # checked as the routed problems they are.
    small = Problem(1, (Robot("r1", 8.0, 1.0, ((2.0, 5.0),)), Robot("r2", 6.0, 1.0, ((1.0, 4.0),))))
    pool.append((small, solve(small, "lattice", resolution=1.0)))
    for seed, mode in ((1, "none"), (2, "joint")):
        scenario = random_scenario(5, 1, rng=np.random.default_rng(seed), width=20, height=20, collisions=False)
        plan = replan(scenario, mode, time_limit=2.0)
        pool.append((Problem(plan.operators, plan.robots, plan.switch_time), plan))
    # Plans with a supervision margin (seconds, or a share of each stay) from every solver,
    # and robust plans (warped to reserved times: slower than full speed, decimals).
    for k, (solver, margin) in enumerate((("greedy", Margin(1.0)), ("exact", Margin(0.0, 0.25)), ("rrt", Margin(0.5)), ("lattice", Margin(1.0)))):
        problem = _integer_problem(np.random.default_rng(100 + k))
        problem = Problem(problem.operators, problem.robots, 0.0) if solver == "rrt" else problem
        options = {"samples": 800, "seed": k} if solver == "rrt" else {"time_limit": 2.0}
        try:
            pool.append((problem, solve(problem, solver, margin=margin, **options)))
        except NoPlanFoundError:
            continue
    for k, solver in enumerate(("greedy", "exact")):
        problem = _integer_problem(np.random.default_rng(200 + k))
        pool.append((problem, solve(problem, solver, robust=Robustness(DriveNoise(0.2), 0.9, 200, seed=k), time_limit=2.0)))
    # Named operators: skills, shifts with breaks, segments needing two (every team solver).
    for k, solver in enumerate(("greedy", "exact", "rrt", "greedy", "exact")):
        problem = _team_problem(np.random.default_rng(300 + k), switch=k >= 3)
        options = {"samples": 800, "seed": k} if solver == "rrt" else {"time_limit": 2.0}
        try:
            pool.append((problem, solve(problem, solver, **options)))
        except NoPlanFoundError:
            continue
    return pool


def _team_problem(rng: np.random.Generator, *, switch: bool) -> Problem:
    """Integer robots with types and needs, three named operators (one with a break)."""
    base = _integer_problem(rng)
    team = (
        Operator("ana", frozenset({"arm", "drone"})),
        Operator("ben", frozenset({"arm"}), ((0.0, 6.0), (9.0, 500.0))),
        Operator("cleo", frozenset({"drone"})),
    )
    robots = []
    for k, robot in enumerate(base.robots):
        kind = ("arm", "drone", None)[k % 3]
        needs = tuple(Need(None, 2 if kind == "arm" and j == 0 else 1) for j in range(len(robot.critical)))
        robots.append(replace(robot, type=kind, needs=needs if robot.critical else ()))
    return Problem(3, tuple(robots), 1.0 if switch else 0.0, team=team)


def test_the_pool_is_varied_and_accepted():
    pool = valid_pool()
    assert len(pool) >= 20
    assert {plan.solver for _, plan in pool} >= {"greedy", "exact", "rrt", "lattice"}
    assert sum(1 for _, plan in pool if plan.margin is not None) >= 3
    assert sum(1 for _, plan in pool if "robust" in plan.stats) == 2
    assert sum(1 for _, plan in pool if plan.robots[0].path) == 2
    assert any(p.switch_time > 0 for p, _ in pool)
    assert sum(1 for p, _ in pool if p.team) >= 4
    for problem, plan in pool:
        assert check_plan(problem, plan) == []
        sizes = violation_sizes(problem, plan)
        assert all(size <= 1e-9 for _, size in sizes), sizes  # float noise at most


SIZES = [0.0, 1e-13, 1e-10, 1e-7, 1e-5, 1e-3, 0.01, 0.1, 0.5, 1.0, 3.0]


class _Hypothesis:
    """Choices drawn by hypothesis (shrinkable)."""

    def __init__(self, data):
        self.data = data

    def integer(self, lo: int, hi: int) -> int:
        return self.data.draw(st.integers(lo, hi))

    def choice(self, options: list):
        return self.data.draw(st.sampled_from(options))

    def permutation(self, n: int) -> list[int]:
        return self.data.draw(st.permutations(range(n)))


class _Seeded:
    """The same choices from a seeded generator, for counting what the mutations reach."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)

    def integer(self, lo: int, hi: int) -> int:
        return int(self.rng.integers(lo, hi + 1))

    def choice(self, options: list):
        return options[int(self.rng.integers(len(options)))]

    def permutation(self, n: int) -> list[int]:
        return self.rng.permutation(n).tolist()


def _shift_tail(policy: Policy, index: int, delta: float) -> Policy:
    points = list(policy.breakpoints)
    index = max(1, min(index, len(points) - 1)) if len(points) > 1 else 0
    return Policy(tuple(points[:index]) + tuple((t + delta, x) for t, x in points[index:]), policy.velocities)


def _split_piece(policy: Policy, index: int, pieces: int, faster: float) -> Policy:
    """Cut one piece into ``pieces`` equal ones, each ``faster`` quicker (cumulative error).
    A piece of constant acceleration is cut where its own motion is (position and speed)."""
    points = list(policy.breakpoints)
    if len(points) < 2:
        return policy
    index = index % (len(points) - 1)
    (ta, xa), (tb, xb) = points[index], points[index + 1]
    duration = (tb - ta) * (1 - faster)
    if policy.velocities is None or tb <= ta:
        inner = [(ta + duration * j / pieces, xa + (xb - xa) * j / pieces) for j in range(1, pieces)]
        speeds = None
    else:
        cuts = [ta + (tb - ta) * j / pieces for j in range(1, pieces)]
        inner = [(ta + (t - ta) * (1 - faster), policy.position(t)) for t in cuts]
        speeds = [policy.speed(t) for t in cuts]
    end = ta + duration
    rest = [(t - (tb - end), x) for t, x in points[index + 1 :]]
    velocities = None
    if policy.velocities is not None:
        v = list(policy.velocities)
        velocities = tuple(v[: index + 1] + (speeds if speeds is not None else [v[index]] * len(inner)) + v[index + 1 :])
    return Policy(tuple(points[: index + 1] + inner + rest), velocities)


def _scale(policy: Policy, factor: float) -> Policy:
    """The same motion ``factor`` times as slow (speeds divided by it)."""
    speeds = None if policy.velocities is None else tuple(v / factor for v in policy.velocities)
    return Policy(tuple((t * factor, x) for t, x in policy.breakpoints), speeds)


def _delay_all(plan: Plan, wait: float) -> Plan:
    """Every robot waits ``wait`` at its start: a valid plan again, at larger magnitudes."""
    policies = tuple(
        Policy(((0.0, 0.0),) + tuple((t + wait, x) for t, x in p.breakpoints), None if p.velocities is None else (0.0,) + p.velocities)
        for p in plan.policies
    )
    attention = tuple(replace(a, start=a.start + wait, end=a.end + wait) for a in plan.attention)
    return replace(plan, policies=policies, attention=attention, makespan=plan.makespan + wait, lower_bound=0.0, status="feasible")


def _nudge_boundary_waits(policy: Policy, segments, delta: float) -> Policy:
    """Every wait at a critical segment's end moved ``delta`` along (inside or outside it)."""
    ends = {x for segment in segments for x in segment}
    points = list(policy.breakpoints)
    for k in range(len(points) - 1):
        (ta, xa), (tb, xb) = points[k], points[k + 1]
        if xa == xb and xa in ends and tb > ta:
            points[k], points[k + 1] = (ta, xa + delta), (tb, xb + delta)
    return Policy(tuple(points), policy.velocities)


def mutate(pick, pool: list | None = None) -> tuple[Problem | Scenario, Plan, list, dict]:
    """A pool plan changed by one to three mutations chosen by ``pick``; the last step may
    be a margin the check is asked to require (("require", margin)). The composed pool
    (:func:`composed_pool`: entries with their baselines) adds the mutations that target the
    combined model. Returns the problem, the plan, the steps and the plan's baseline."""
    composed = pool is not None
    pool = valid_pool() if pool is None else pool
    problem, plan, *rest = pool[pick.integer(0, len(pool) - 1)]
    baseline = rest[0] if rest else {}
    if pick.choice([False, True]):
        plan = _delay_all(plan, pick.choice([10.0, 1_000.0, 100_000.0]))
    steps = []
    kinds = ["shift", "split", "scale", "drop", "move", "reorder", "relabel", "reassign", "claims", "robots", "margin",
             "nudge", "copy", "team", "require"]
    if composed:
        kinds += list(COMBINED) * 2  # as often as the general ones together, roughly
    for _ in range(pick.integer(1, 3)):
        what = pick.choice(kinds)
        r = pick.integer(0, len(plan.robots) - 1)
        size = pick.choice(SIZES) * pick.choice([1.0, -1.0])
        policies = list(plan.policies)
        if what in COMBINED:
            changed = COMBINED[what](problem, plan, pick, size)
            if changed is None:
                continue  # not in this plan (no such operator, robot or stand)
            plan = changed
        elif what == "shift":
            policies[r] = _shift_tail(policies[r], pick.integer(0, 8), size)
            plan = replace(plan, policies=tuple(policies))
            if pick.choice([False, True]):  # the honest makespan, so only the timing is at fault
                plan = replace(plan, makespan=max(p.finish_time for p in policies))
        elif what == "split":
            pieces = pick.choice([2, 10, 40])
            policies[r] = _split_piece(policies[r], pick.integer(0, 8), pieces, abs(size) / 10)
            plan = replace(plan, policies=tuple(policies), makespan=max(p.finish_time for p in policies))
        elif what == "scale":
            policies[r] = _scale(policies[r], 1 + size / 10)
            plan = replace(plan, policies=tuple(policies), makespan=max(p.finish_time for p in policies))
        elif what == "drop" and plan.attention:
            k = pick.integer(0, len(plan.attention) - 1)
            plan = replace(plan, attention=plan.attention[:k] + plan.attention[k + 1 :])
        elif what == "move" and plan.attention:
            k = pick.integer(0, len(plan.attention) - 1)
            a = plan.attention[k]
            end_too = pick.choice([False, True])
            moved = replace(a, start=a.start + size, end=a.end + (size if end_too else 0.0))
            plan = replace(plan, attention=plan.attention[:k] + (moved,) + plan.attention[k + 1 :])
        elif what == "reorder":
            order = pick.permutation(len(plan.attention))
            plan = replace(plan, attention=tuple(plan.attention[k] for k in order))
        elif what == "relabel":
            labels = pick.permutation(plan.operators)
            plan = replace(plan, attention=tuple(replace(a, operator=labels[a.operator]) for a in plan.attention))
        elif what == "reassign" and plan.attention:  # one entry to another operator (skills, shifts, clashes)
            k = pick.integer(0, len(plan.attention) - 1)
            moved = replace(plan.attention[k], operator=pick.integer(0, max(0, plan.operators - 1)))
            plan = replace(plan, attention=plan.attention[:k] + (moved,) + plan.attention[k + 1 :])
        elif what == "claims":
            field = pick.choice(["makespan", "lower_bound", "status"])
            if field == "status":
                plan = replace(plan, status="optimal")
            else:
                plan = replace(plan, **{field: getattr(plan, field) + size})
        elif what == "robots":
            order = pick.permutation(len(plan.robots))
            plan = replace(plan, robots=tuple(plan.robots[k] for k in order), policies=tuple(plan.policies[k] for k in order))
        elif what == "margin":  # claim a margin the plan may not keep (or drop the one it has)
            old = plan.margin or Margin()
            plan = replace(plan, margin=Margin(max(0.0, old.seconds + size), old.fraction) if size or plan.margin is None else None)
        elif what == "nudge":  # waits at segment ends moved just inside or outside
            policies[r] = _nudge_boundary_waits(policies[r], plan.robots[r].critical, size)
            plan = replace(plan, policies=tuple(policies))
        elif what == "copy":  # the plan's copy of a robot's data off by a little or a lot
            robots = list(plan.robots)
            field = pick.choice(["length", "speed", "critical"])
            if field == "critical" and robots[r].critical:
                (s, f), *rest = robots[r].critical
                robots[r] = replace(robots[r], critical=((s, f + size * 1e-3), *rest))
            elif field != "critical":
                robots[r] = replace(robots[r], **{field: max(1e-3, getattr(robots[r], field) + size * 1e-3)})
            plan = replace(plan, robots=tuple(robots))
        elif what == "team" and plan.team:  # the same people listed in another order (valid)
            order = pick.permutation(len(plan.team))
            position = {old: new for new, old in enumerate(order)}
            plan = replace(plan, team=tuple(plan.team[k] for k in order), attention=tuple(replace(a, operator=position[a.operator]) for a in plan.attention))
        elif what == "require":  # check asked for a margin on top of the plan's own
            steps.append(("require", Margin(abs(size))))
            continue
        steps.append((what, r, size))
    return problem, plan, steps, baseline


# Violations this much smaller than the checker's absolute tolerance are rounding of the
# plan's floats: the checker must accept them.
NOISE = ABSOLUTE_TOLERANCE / 10


def _agrees(problem: Problem | Scenario, plan: Plan, steps: list, baseline: dict | None = None, sizes: list | None = None) -> str:
    """'valid' or 'invalid' when the re-check is decisive (and check agrees), else 'band'.

    Valid: every violation is rounding noise, or no larger than a violation of its kind that
    the unmutated plan already had (``baseline``: kind -> largest size; the planner's own
    plan, which the checker accepted). Invalid: some violation is well past the tolerance.
    ``sizes``: the re-check's, when already known."""
    required = [m for what, m in (s[:2] for s in steps) if what == "require"]
    margin = max(required, key=lambda m: m.seconds) if required else None
    sizes = violation_sizes(problem, plan, margin) if sizes is None else sizes
    worst = max((size for _, size in sizes), default=0)
    tolerance = RELATIVE_TOLERANCE * scale_of(plan) + ABSOLUTE_TOLERANCE
    verdict = check_plan(problem, plan, margin=margin)
    baseline = baseline or {}
    if all(size <= NOISE or size <= baseline.get(kind, 0) for kind, size in sizes):
        assert verdict == [], (steps, [str(v) for v in verdict], sizes)
        return "valid"
    if worst > BAND * tolerance:
        assert verdict != [], (steps, sizes)
        return "invalid"
    return "band"


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(st.data())
def test_check_agrees_with_the_rational_recheck(data):
    _agrees(*mutate(_Hypothesis(data)))


def test_mutations_reach_both_verdicts():
    """The mutations are not vacuous: seeded draws give exactly valid and clearly invalid plans."""
    seen = {"valid": 0, "invalid": 0, "band": 0}
    for seed in range(200):
        seen[_agrees(*mutate(_Seeded(seed)))] += 1
    assert seen["valid"] >= 20 and seen["invalid"] >= 60, seen


def test_team_plans_mutated_are_judged_like_the_recheck():
    """Named operators: entries moved to other operators or relabelled break skills, shifts and
    counts; the checker says so exactly when the re-check does."""
    kinds = set()
    team_pool = [(problem, plan) for problem, plan in valid_pool() if problem.team]
    for seed in range(120):
        pick = _Seeded(seed)
        problem, plan = team_pool[pick.integer(0, len(team_pool) - 1)]
        k = pick.integer(0, len(plan.attention) - 1)
        moved = replace(plan.attention[k], operator=pick.integer(0, 2))
        mutated = replace(plan, attention=plan.attention[:k] + (moved,) + plan.attention[k + 1 :])
        _agrees(problem, mutated, [("reassign", k)])
        kinds |= {v.kind for v in check_plan(problem, mutated)}
    assert {"skill", "attention", "shift"} <= kinds, kinds


@pytest.mark.parametrize("wait", [1_000.0, 100_000.0])
def test_delayed_valid_plans_stay_valid_at_large_magnitudes(wait):
    for problem, plan in valid_pool()[:6]:
        assert check_plan(problem, _delay_all(plan, wait)) == []


# --- The combined model: composed plans, and mutations that target the combination. ---

CHECK = Distribution("uniform", 0.5, 2.0)
TEAM = (
    Operator("ana", frozenset({"arm", "drone", "crane"}), ((0.0, 20.0), (26.0, 1000.0))),
    Operator("ben", frozenset({"arm", "crane"})),
    Operator("cleo", frozenset({"drone"}), ((0.0, 1000.0),)),
)


def lane_mission() -> Problem:
    """Lanes with every feature: acceleration and braking limits, named operators on shifts
    with skills, a segment needing two operators, checks (uniform and lognormal), a switch
    time, a faster robot."""
    robots = (
        Robot("r1", 30.0, 1.0, ((4.0, 9.0), (15.0, 19.0)), acceleration=0.5, type="arm", needs=(Need(None, 2), Need()), checks=(Check(9.0, CHECK),)),
        Robot("r2", 28.0, 1.0, ((6.0, 10.0), (20.0, 24.0)), acceleration=1.0, deceleration=0.5, type="drone"),
        Robot("r3", 25.0, 1.0, ((3.0, 8.0),), checks=(Check(8.0, Distribution("lognormal", mean=1.0, sd=0.3)),)),
        Robot("r4", 22.0, 2.0, ((10.0, 16.0),), acceleration=2.0, needs=(Need("arm", 1),), checks=(Check(16.0, CHECK),)),
    )
    return Problem(3, robots, 1.0, team=TEAM)


def map_mission() -> Scenario:
    """A shared map with every feature: bodies, a crane zone asking for two operators with
    the skill and a check on the way out, robots with acceleration limits beside one
    without, named operators with a shift break, a lane robot (no body) sharing them, a
    switch time."""
    crane = Zone("crane", 2, Distribution("uniform", 0.5, 1.5))
    grid = with_rectangles(empty_grid(12, 7), obstacles=[[6, 0, 6, 3]], dangerous=[[3, 0, 4, 6], [8, 4, 9, 6]], zones=[crane, None])
    robots = (
        RouteRequest("r1", (0, 1), (11, 1), acceleration=0.5, type="arm"),
        RouteRequest("r2", (0, 5), (11, 5), type="arm"),
        RouteRequest("r3", (11, 6), (0, 3), acceleration=1.0, deceleration=0.5),
        Robot("lane", 20.0, 1.0, ((4.0, 8.0),), type="drone", checks=(Check(8.0, CHECK),)),
    )
    return Scenario(3, 1.0, grid, robots, collisions=True, team=TEAM)


def routed(scenario: Scenario, plan: Plan) -> Problem:
    """The scenario's problem with the plan's routes (robots with bodies)."""
    return Problem(scenario.operators, plan.robots, scenario.switch_time, robot_radius=scenario.robot_radius, team=scenario.team)


@functools.cache
def composed_pool() -> list[tuple[Problem | Scenario, Plan, dict]]:
    """Valid composed plans, once per test process: (problem or scenario, plan, baseline),
    the baseline being the largest violation of each kind the re-check finds in the plan
    (rounding, and stays that end at the exact instant a robot leaves its check: inside the
    checker's tolerance)."""
    out = []
    lanes = lane_mission()
    noise = Robustness(DriveNoise(0.2), scenarios=200, seed=1)
    for solver, extra in (("auto", {}), ("auto", {"margin": Margin(0.5, 0.1)}), ("auto", {"robust": noise}), ("exact", {"margin": Margin(1.0)})):
        out.append((lanes, solve(lanes, solver, time_limit=3.0, seed=0, **extra)))
    scenario = map_mission()
    for extra in ({}, {"margin": Margin(0.5)}, {"robust": noise}):
        plan = replan_with_bodies(scenario, "none", time_limit=4.0, **extra)
        out += [(scenario, plan), (routed(scenario, plan), plan)]
    # The corridor with acceleration, skilled operators on shifts and a lane robot beside:
    # the operators' re-planning (joint) picks the routes.
    corridor = map_mission_corridor()
    out.append((corridor, replan_with_bodies(corridor, "joint", time_limit=4.0)))
    pool = []
    for problem, plan in out:
        baseline: dict = {}
        for kind, size in violation_sizes(problem, plan):
            baseline[kind] = max(size, baseline.get(kind, 0))
        pool.append((problem, plan, baseline))
    return pool


def map_mission_corridor() -> Scenario:
    """examples/corridor.yaml's floor with acceleration limits, typed robots, skilled
    operators (one on a shift with a break) and a lane robot sharing them."""
    grid = with_rectangles(empty_grid(20, 9), obstacles=[[12, 0, 12, 5]], dangerous=[[6, 0, 9, 8]])
    team = (Operator("ana", frozenset({"agv"})), Operator("ben", frozenset({"agv", "forklift"}), ((0.0, 6.0), (14.0, 1000.0))))
    robots = (
        RouteRequest("r1", (0, 1), (19, 1), acceleration=0.5, type="agv"),
        RouteRequest("r2", (0, 4), (19, 4), acceleration=0.5, type="forklift"),
        RouteRequest("r3", (0, 7), (19, 7), type="agv"),
        Robot("r4", 24.0, 1.0, ((5.0, 9.0), (15.0, 19.0)), type="agv"),
    )
    return Scenario(2, 0.0, grid, robots, collisions=True, team=team)


def _operators_of(problem: Problem | Scenario) -> tuple[Operator, ...]:
    return problem.team


def _robot(problem: Problem | Scenario, plan: Plan, name: str) -> Robot:
    """The robot as the check judges it: the problem's, or the plan's route for a request."""
    for robot in problem.robots:
        if robot.name == name and isinstance(robot, Robot):
            return robot
    return next(r for r in plan.robots if r.name == name)


def _with_entry(plan: Plan, k: int, entry) -> Plan:
    return replace(plan, attention=plan.attention[:k] + (entry,) + plan.attention[k + 1 :])


def _off_shift(problem, plan: Plan, pick, size: float) -> Plan | None:
    """An entry of an operator with shifts stretched past the edge of its shift (a break)."""
    team = _operators_of(problem)
    options = []
    for k, a in enumerate(plan.attention):
        person = team[a.operator] if 0 <= a.operator < len(team) else None
        if person is None or person.available is None:
            continue
        window = person.window_of(a.start, a.end, 1e-6)
        if window is None:
            continue
        lo, hi = window
        if lo > 0:
            options.append((k, "start", lo))
        if hi < 1000.0:
            options.append((k, "end", hi))
    if not options:
        return None
    k, side, edge = pick.choice(options)
    a = plan.attention[k]
    entry = replace(a, start=edge - abs(size)) if side == "start" else replace(a, end=edge + abs(size))
    return _with_entry(plan, k, entry)


def _drop_one_of_k(problem, plan: Plan, pick, size: float) -> Plan | None:
    """One of the operators watching a stay together dropped (their entries share the times)."""
    groups: dict = {}
    for k, a in enumerate(plan.attention):
        groups.setdefault((a.robot, a.start, a.end), []).append(k)
    options = [k for ks in groups.values() if len(ks) > 1 for k in ks]
    if not options:
        return None
    k = pick.choice(options)
    return replace(plan, attention=plan.attention[:k] + plan.attention[k + 1 :])


def _unskilled(problem, plan: Plan, pick, size: float) -> Plan | None:
    """A stay given to an operator without the robot's type or its segment's skill."""
    team = _operators_of(problem)
    if not team:
        return None
    options = []
    for k, a in enumerate(plan.attention):
        robot = _robot(problem, plan, a.robot)
        wanted = set().union(*(robot.skills_for(j) for j in range(len(robot.critical)))) if robot.critical else set()
        for o, person in enumerate(team):
            if o != a.operator and not wanted <= person.skills:
                options.append((k, o))
    if not options:
        return None
    k, o = pick.choice(options)
    return _with_entry(plan, k, replace(plan.attention[k], operator=o))


def _retime(plan: Plan, r: int, ta: float, tb: float, delta: float) -> Plan:
    """Robot r's wait from ta to tb made ``delta`` longer: its later motion and its attention
    move by delta (times inside the wait in proportion), the makespan follows."""

    def moved(t: float) -> float:
        if t >= tb:
            return t + delta
        if t > ta:
            return t + delta * (t - ta) / (tb - ta)
        return t

    policy = plan.policies[r]
    policies = list(plan.policies)
    policies[r] = Policy(tuple((moved(t), x) for t, x in policy.breakpoints), policy.velocities)
    name = plan.robots[r].name
    attention = tuple(replace(a, start=moved(a.start), end=moved(a.end)) if a.robot == name else a for a in plan.attention)
    return replace(plan, policies=tuple(policies), attention=attention, makespan=max(p.finish_time for p in policies))


def _delay_robot(plan: Plan, r: int, wait: float) -> Plan:
    """Robot r waits ``wait`` more at its start (its attention later by as much)."""
    policy = plan.policies[r]
    speeds = None if policy.velocities is None else (0.0,) + policy.velocities
    policies = list(plan.policies)
    policies[r] = Policy(((0.0, 0.0),) + tuple((t + wait, x) for t, x in policy.breakpoints), speeds)
    name = plan.robots[r].name
    attention = tuple(replace(a, start=a.start + wait, end=a.end + wait) if a.robot == name else a for a in plan.attention)
    return replace(plan, policies=tuple(policies), attention=attention, makespan=max(p.finish_time for p in policies))


def _waits(policy: Policy, at: float | None = None) -> list[tuple[float, float]]:
    """The waits (ta, tb) of a policy, or those at arc length ``at``."""
    points = policy.breakpoints
    return [
        (ta, tb) for (ta, xa), (tb, xb) in zip(points, points[1:])
        if xa == xb and tb > ta and (at is None or abs(xa - at) <= 1e-9 * max(1.0, at))
    ]


def _short_stand(problem, plan: Plan, pick, size: float) -> Plan | None:
    """A robot with acceleration limits stands less at its check (the rest of its mission,
    and its attention, earlier by as much)."""
    options = []
    for r, planned in enumerate(plan.robots):
        robot = _robot(problem, plan, planned.name)
        if robot.acceleration is None:
            continue
        for check in robot.checks:
            options += [(r, ta, tb) for ta, tb in _waits(plan.policies[r], check.position)]
    if not options:
        return None
    r, ta, tb = pick.choice(options)
    return _retime(plan, r, ta, tb, -min(abs(size), 0.9 * (tb - ta)))


def _overspeed(problem, plan: Plan, pick, size: float) -> Plan | None:
    """A velocity-continuous robot driven faster than it can (its whole motion, speeds and
    attention on a shorter clock): past its speed and acceleration limits."""
    options = [r for r, p in enumerate(plan.policies) if p.velocities is not None]
    if not options:
        return None
    r = pick.choice(options)
    factor = 1 - min(abs(size), 0.5)
    policies = list(plan.policies)
    policies[r] = _scale(policies[r], factor)
    name = plan.robots[r].name
    attention = tuple(replace(a, start=a.start * factor, end=a.end * factor) if a.robot == name else a for a in plan.attention)
    return replace(plan, policies=tuple(policies), attention=attention, makespan=max(p.finish_time for p in policies))


def _switch_gap(problem, plan: Plan, pick, size: float) -> Plan | None:
    """An operator's entry for the next robot started before the switch time has passed."""
    if problem.switch_time <= 0:
        return None
    options = []
    by_operator: dict = {}
    for k, a in enumerate(plan.attention):
        by_operator.setdefault(a.operator, []).append(k)
    for ks in by_operator.values():
        ks.sort(key=lambda k: plan.attention[k].start)
        for before, after in zip(ks, ks[1:]):
            if plan.attention[before].robot != plan.attention[after].robot:
                options.append((before, after))
    if not options:
        return None
    before, after = pick.choice(options)
    start = plan.attention[before].end + problem.switch_time - abs(size)
    if start >= plan.attention[after].start:
        return None
    return _with_entry(plan, after, replace(plan.attention[after], start=start))


def _touch(problem, plan: Plan, pick, size: float) -> Plan | None:
    """One robot with a body shifted in time (its attention with it) so that it passes a
    cell of its path when another robot passes it, give or take ``size`` seconds: bodies
    touch unless the offset keeps them apart."""
    arcs = {}
    for r, robot in enumerate(plan.robots):
        if robot.path:
            at = [0.0]
            for a, b in zip(robot.path, robot.path[1:]):
                at.append(at[-1] + math.hypot(b[0] - a[0], b[1] - a[1]))
            arcs[r] = {tuple(c): plan.policies[r].arrival(x * robot.length / at[-1]) for c, x in zip(robot.path, at)} if at[-1] else {}
    options = []
    for i in arcs:
        for j in arcs:
            if i != j:
                options += [(i, arcs[j][c] - arcs[i][c]) for c in arcs[i].keys() & arcs[j].keys()]
    if not options:
        return None
    r, delta = pick.choice(options)
    delta += size
    if delta >= 0:
        return _delay_robot(plan, r, delta)
    waits = [w for w in _waits(plan.policies[r]) if w[0] == 0.0 and w[1] > -delta]
    return _retime(plan, r, *waits[0], delta) if waits else None


def _shrink_margin(problem, plan: Plan, pick, size: float) -> Plan | None:
    """An entry of a plan with a margin cut short on one side: the padding is not kept."""
    if plan.margin is None or not plan.attention:
        return None
    k = pick.integer(0, len(plan.attention) - 1)
    a = plan.attention[k]
    cut = min(abs(size), (a.end - a.start) / 2)
    return _with_entry(plan, k, replace(a, start=a.start + cut) if pick.choice([False, True]) else replace(a, end=a.end - cut))


def _zone_need(problem, plan: Plan, pick, size: float) -> Plan | None:
    """A routed robot of a workspace that asks its zones for less: a lower count, no skill,
    no check (what a plan for the scenario must not do)."""
    if not isinstance(problem, Scenario):
        return None
    requests = {r.name for r in problem.robots if isinstance(r, RouteRequest)}
    options = [r for r, robot in enumerate(plan.robots) if robot.name in requests and (robot.needs or robot.checks)]
    if not options:
        return None
    r = pick.choice(options)
    robot = plan.robots[r]
    what = pick.choice(["count", "skill", "check", "needs"])
    if what == "count" and any(n.operators > 1 for n in robot.needs):
        robot = replace(robot, needs=tuple(replace(n, operators=n.operators - 1) if n.operators > 1 else n for n in robot.needs))
    elif what == "skill" and any(n.skill for n in robot.needs):
        robot = replace(robot, needs=tuple(replace(n, skill=None) for n in robot.needs))
    elif what == "check" and robot.checks:
        robot = replace(robot, checks=robot.checks[1:])
    else:
        robot = replace(robot, needs=(), checks=())
    return replace(plan, robots=plan.robots[:r] + (robot,) + plan.robots[r + 1 :])


COMBINED = {
    "off-shift": _off_shift,
    "drop-one-of-k": _drop_one_of_k,
    "unskilled": _unskilled,
    "short-stand": _short_stand,
    "overspeed": _overspeed,
    "switch-gap": _switch_gap,
    "touch": _touch,
    "shrink-margin": _shrink_margin,
    "zone-need": _zone_need,
}


@pytest.mark.slow
def test_the_composed_pool_is_varied_and_accepted():
    pool = composed_pool()
    assert len(pool) >= 10
    problems = [problem for problem, _, _ in pool]
    plans = [plan for _, plan, _ in pool]
    assert sum(isinstance(p, Scenario) for p in problems) >= 4
    assert sum(p.robot_radius is not None for p in problems if isinstance(p, Problem)) >= 3
    assert sum(plan.margin is not None for plan in plans) >= 3
    assert sum("robust" in plan.stats for plan in plans) >= 3
    for problem, plan, _ in pool:
        assert plan.team and any(p.velocities is not None for p in plan.policies)
        assert any(r.checks for r in plan.robots) or problem.robots[-1].name == "r4"
        assert any(r.path is None for r in plan.robots) or not isinstance(problem, Scenario)
        assert check_plan(problem, plan) == [], [str(v) for v in check_plan(problem, plan)]
        tolerance = RELATIVE_TOLERANCE * scale_of(plan) + ABSOLUTE_TOLERANCE
        sizes = violation_sizes(problem, plan)
        assert all(size <= tolerance for _, size in sizes), sizes  # inside the checker's tolerance
    # Every feature at once is in the pool: k operators, skills, shifts, checks, switch times,
    # bodies with acceleration limits beside lane robots, zones.
    assert any(n.operators > 1 for plan in plans for r in plan.robots for n in r.needs)
    assert any(p.switch_time > 0 for p in problems)
    assert any(o.available for p in problems for o in p.team)


@pytest.mark.slow
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(st.data())
def test_check_agrees_with_the_rational_recheck_on_composed_plans(data):
    _agrees(*mutate(_Hypothesis(data), composed_pool()))


@pytest.mark.slow
def test_composed_mutations_reach_both_verdicts():
    seen = {"valid": 0, "invalid": 0, "band": 0}
    for seed in range(120):
        seen[_agrees(*mutate(_Seeded(seed), composed_pool()))] += 1
    assert seen["valid"] >= 10 and seen["invalid"] >= 50, seen


# What each combined mutation aims at: the re-check's kinds of violation, and the checker's
# kinds that name them.
AIMS_AT = {
    "off-shift": ({"off shift"}, {"shift"}),
    "drop-one-of-k": ({"unsupervised"}, {"attention"}),
    "unskilled": ({"unsupervised"}, {"skill"}),  # the re-check counts only able operators
    "short-stand": ({"check"}, {"check"}),
    "overspeed": ({"speed", "acceleration", "deceleration"}, {"dynamics", "policy"}),
    "switch-gap": ({"operator clash"}, {"attention"}),
    "touch": ({"collision"}, {"collision"}),
    "shrink-margin": ({"unsupervised margin"}, {"attention"}),
    "zone-need": ({"zone skill", "zone count", "zone check"}, {"zone"}),
}


@pytest.mark.slow
@pytest.mark.parametrize("kind", sorted(COMBINED))
def test_each_combined_mutation_is_caught_for_what_it_breaks(kind):
    """Each mutation that targets the combination, at sizes well past the tolerance, on every
    pool plan it applies to: whenever the re-check finds the plan invalid the checker rejects
    it (``_agrees``), and whenever the re-check finds what the mutation aims at, the checker
    names it."""
    aims, names = AIMS_AT[kind]
    applied = hit = 0
    for seed in range(4):
        pick = _Seeded(seed)
        for index, (problem, plan, baseline) in enumerate(composed_pool()):
            size = pick.choice([0.3, 0.5, 1.0, 2.0])
            changed = COMBINED[kind](problem, plan, pick, size)
            if changed is None:
                continue
            applied += 1
            sizes = violation_sizes(problem, changed)
            _agrees(problem, changed, [(kind, index, size)], baseline, sizes)
            tolerance = RELATIVE_TOLERANCE * scale_of(changed) + ABSOLUTE_TOLERANCE
            if any(what in aims and size > BAND * tolerance for what, size in sizes):
                hit += 1
                found = check_plan(problem, changed)
                assert {v.kind for v in found} & names, (kind, index, [str(v) for v in found])
    assert applied >= 4, applied
    # Bodies far apart may stay apart when one robot waits longer; an entry longer than its
    # padded stay may lose a little of it; the other mutations break what they aim at.
    assert hit >= applied * (0.2 if kind == "touch" else 0.75), (applied, hit)
