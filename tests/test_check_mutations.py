"""Property-based attacks on the checker: mutate valid solver plans (shift, split, scale, drop or
move attention, reorder, change the claims) and require ``check_plan`` to agree with the
brute-force rational re-check in tests/rational_check.py.

The contract: a plan that is exactly valid is accepted; a plan violated by more than a few
times the stated tolerance (1e-9 relative to the plan's magnitudes plus 1e-9) is rejected.
Violations inside that band may go either way, and mutation sizes span ten orders of
magnitude so that both sides of it are exercised.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rational_check import scale_of, violation_sizes

from attnplan.check import ABSOLUTE_TOLERANCE, RELATIVE_TOLERANCE, check_plan
from attnplan.errors import NoPlanFoundError
from attnplan.instances import random_problem, random_scenario
from attnplan.model import Margin, Need, Operator, Plan, Policy, Problem, Robot
from attnplan.planning.planner import solve
from attnplan.planning.replan import replan
from attnplan.planning.robust import SpeedNoise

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


def _pool() -> list[tuple[Problem, Plan]]:
    """Valid plans from every scheduler, on integer data (so most are exactly valid)."""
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
        pool.append((problem, solve(problem, solver, robust=SpeedNoise(0.2, 0.9, 200, seed=k), time_limit=2.0)))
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


POOL = _pool()


def test_the_pool_is_varied_and_accepted():
    assert len(POOL) >= 20
    assert {plan.solver for _, plan in POOL} >= {"greedy", "exact", "rrt", "lattice"}
    assert sum(1 for _, plan in POOL if plan.margin is not None) >= 3
    assert sum(1 for _, plan in POOL if "robust" in plan.stats) == 2
    assert sum(1 for _, plan in POOL if plan.robots[0].path) == 2
    assert any(p.switch_time > 0 for p, _ in POOL)
    assert sum(1 for p, _ in POOL if p.team) >= 4
    for problem, plan in POOL:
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
    return Policy(tuple(points[:index]) + tuple((t + delta, x) for t, x in points[index:]))


def _split_piece(policy: Policy, index: int, pieces: int, faster: float) -> Policy:
    """Cut one piece into ``pieces`` equal ones, each ``faster`` quicker (cumulative error)."""
    points = list(policy.breakpoints)
    if len(points) < 2:
        return policy
    index = index % (len(points) - 1)
    (ta, xa), (tb, xb) = points[index], points[index + 1]
    duration = (tb - ta) * (1 - faster)
    inner = [(ta + duration * j / pieces, xa + (xb - xa) * j / pieces) for j in range(1, pieces)]
    end = ta + duration
    rest = [(t - (tb - end), x) for t, x in points[index + 1 :]]
    return Policy(tuple(points[: index + 1] + inner + rest))


def _scale(policy: Policy, factor: float) -> Policy:
    return Policy(tuple((t * factor, x) for t, x in policy.breakpoints))


def _delay_all(plan: Plan, wait: float) -> Plan:
    """Every robot waits ``wait`` at its start: a valid plan again, at larger magnitudes."""
    policies = tuple(Policy(((0.0, 0.0),) + tuple((t + wait, x) for t, x in p.breakpoints)) for p in plan.policies)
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
    return Policy(tuple(points))


def mutate(pick) -> tuple[Problem, Plan, list]:
    """A pool plan changed by one to three mutations chosen by ``pick``; the last step may
    be a margin the check is asked to require (("require", margin))."""
    problem, plan = POOL[pick.integer(0, len(POOL) - 1)]
    if pick.choice([False, True]):
        plan = _delay_all(plan, pick.choice([10.0, 1_000.0, 100_000.0]))
    steps = []
    for _ in range(pick.integer(1, 3)):
        what = pick.choice(["shift", "split", "scale", "drop", "move", "reorder", "relabel", "reassign", "claims", "robots", "margin",
                            "nudge", "copy", "team", "require"])
        r = pick.integer(0, len(plan.robots) - 1)
        size = pick.choice(SIZES) * pick.choice([1.0, -1.0])
        policies = list(plan.policies)
        if what == "shift":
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
    return problem, plan, steps


def _agrees(problem: Problem, plan: Plan, steps: list) -> str:
    """'valid' or 'invalid' when the re-check is decisive (and check agrees), else 'band'."""
    required = [m for what, m in (s[:2] for s in steps) if what == "require"]
    margin = max(required, key=lambda m: m.seconds) if required else None
    sizes = violation_sizes(problem, plan, margin)
    worst = max((size for _, size in sizes), default=0)
    tolerance = RELATIVE_TOLERANCE * scale_of(plan) + ABSOLUTE_TOLERANCE
    verdict = check_plan(problem, plan, margin=margin)
    if worst == 0:
        assert verdict == [], (steps, [str(v) for v in verdict])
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
    team_pool = [(problem, plan) for problem, plan in POOL if problem.team]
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
    for problem, plan in POOL[:6]:
        assert check_plan(problem, _delay_all(plan, wait)) == []
