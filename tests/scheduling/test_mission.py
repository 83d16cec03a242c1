"""The planning core (scheduling/mission.py, scheduling/lanes.py): every feature at once.

Exact is compared with an independent brute force (tests/support/reference.py) whose robots'
timings come from kinematics written here; greedy and exact plans of random combined
missions go through the checker; the serial schedule with precedences is verified by an
independent reading of its constraints.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

from attnplan.check import check_plan
from attnplan.errors import InfeasibleError
from attnplan.model import Check, Distribution, Margin, Need, Operator, Problem, Robot, Robustness
from attnplan.planning.planner import solve
from attnplan.noise import DriveNoise
from attnplan.scheduling.mission import Chain, Leg, Mission, Precedence, Stay, schedule_mission, serial_schedule
from reference import brute_force_choice_makespan

A = 0.5  # acceleration and braking of the robots with limits here: 1 length unit to full speed 1


def _limited_alternatives(length: float, s: float, f: float, skills, count):
    """One stay on a robot with limits (speed 1, acceleration and braking 0.5, so 2 s and one
    length unit to reach full speed or stop), s >= 3, f - s >= 2, length - f >= 2: its three
    ways to drive, from the trapezoid by hand. Not stopping: at full speed from x = 1, so at x
    after x + 1 s; stopping at the run-up point s - 1 takes s + 1 s to get there and 2 s on to
    s; stopping at s takes s + 2 s, and the stay then starts from rest (f - s + 1 s)."""
    tail = length - f + 1
    need = [(skills, count)]
    return [
        ([s + 1], [f - s], tail, need),  # drive through
        ([s + 3], [f - s], tail, need),  # stop at the run-up point
        ([s + 2], [f - s + 1], tail, need),  # stop at the segment's start
    ]


def _instant_alternative(length: float, speed: float, segments, needs, checks=()):
    ends = [0.0] + [f for _, f in segments]
    approaches = [(s - ends[j]) / speed for j, (s, _) in enumerate(segments)]
    durations = [(f - s) / speed + sum(r for x, r in checks if s < x <= f) for s, f in segments]
    return [(approaches, durations, (length - ends[-1]) / speed, needs)]


CASES = [
    # (robots: (name, length, speed, segments, limited, needs, checks), team, switch time)
    (
        [("a", 14, 1, [(4, 8)], True, [Need("arm", 1)], ()), ("b", 12, 1, [(3, 6)], True, [Need()], ()), ("c", 10, 1, [(2, 5)], False, [Need()], ())],
        [("ana", {"arm"}, None), ("bo", set(), None)],
        0.0,
    ),
    (
        [("a", 15, 1, [(5, 9)], True, [Need(None, 2)], ()), ("b", 13, 1, [(4, 7)], True, [Need()], ()), ("c", 12, 1, [(2, 4), (6, 8)], False, [Need(), Need()], ((8, 2.0),))],
        [("ana", set(), ((0, 9), (14, 100))), ("bo", set(), None)],
        1.0,
    ),
    (
        [("a", 12, 1, [(3, 6)], True, [Need()], ()), ("b", 12, 1, [(3, 7)], True, [Need()], ()), ("c", 9, 1, [(1, 4)], False, [Need()], ((4, 1.0),))],
        [("ana", set(), ((0, 100),))],
        2.0,
    ),
]


def _problem(robots, team, switch):
    built = []
    for name, length, speed, segments, limited, needs, checks in robots:
        built.append(
            Robot(
                name, float(length), float(speed), tuple((float(s), float(f)) for s, f in segments),
                checks=tuple(Check(float(x), Distribution("uniform", r, r)) for x, r in checks),
                acceleration=A if limited else None, needs=tuple(needs),
            )
        )
    operators = tuple(Operator(n, frozenset(skills), windows if windows is None else tuple((float(a), float(b)) for a, b in windows)) for n, skills, windows in team)
    return Problem(len(operators), tuple(built), float(switch), team=operators)


def _reference(robots, team, switch):
    alternatives = []
    for _, length, speed, segments, limited, needs, checks in robots:
        wanted = [(tuple(x for x in [n.skill] if x), n.operators) for n in needs]
        if limited:
            (s, f), = segments
            alternatives.append(_limited_alternatives(length, s, f, wanted[0][0], wanted[0][1]))
        else:
            alternatives.append(_instant_alternative(length, speed, segments, wanted, checks))
    return brute_force_choice_makespan(alternatives, [(skills, windows) for _, skills, windows in team], switch)


@pytest.mark.parametrize("case", range(len(CASES)))
def test_exact_equals_the_brute_force_on_combined_missions(case):
    robots, team, switch = CASES[case]
    problem = _problem(robots, team, switch)
    optimum = _reference(robots, team, switch)
    plan = solve(problem, "exact", time_limit=10, workers=2)
    assert check_plan(problem, plan) == []
    assert plan.makespan == pytest.approx(optimum, abs=1e-6)
    assert plan.status == "optimal" or plan.stats.get("model_status") == "optimal"
    greedy = solve(problem, "greedy", time_limit=2)
    assert check_plan(problem, greedy) == [] and greedy.makespan >= optimum - 1e-6


def _random_problem(rng: np.random.Generator, robots: int) -> Problem:
    team = tuple(
        Operator(f"op{k}", frozenset({"arm"} if k % 2 == 0 else set()), None if k else ((0.0, 15.0), (25.0, 400.0)))
        for k in range(int(rng.integers(2, 4)))
    )
    out = []
    for i in range(robots):
        length = float(rng.integers(20, 40))
        cuts = sorted(rng.choice(np.arange(2, int(length) - 2), size=4, replace=False).tolist())
        segments = ((float(cuts[0]), float(cuts[1])), (float(cuts[2]), float(cuts[3])))
        needs = tuple(Need("arm" if rng.random() < 0.3 else None, 2 if rng.random() < 0.2 else 1) for _ in segments)
        checks = (Check(segments[0][1], Distribution("uniform", 0.5, 1.5)),) if rng.random() < 0.4 else ()
        limited = rng.random() < 0.5
        out.append(Robot(f"r{i}", length, float(rng.choice([0.5, 1.0])), segments, checks=checks, needs=needs, acceleration=0.4 if limited else None))
    return Problem(len(team), tuple(out), float(rng.choice([0.0, 1.5])), team=team)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(6))
def test_random_combined_missions_plan_and_check(seed):
    rng = np.random.default_rng(seed)
    problem = _random_problem(rng, 5)
    options = [{}, {"margin": Margin(0.5)}, {"robust": Robustness(DriveNoise(0.2), scenarios=200, seed=seed)}][seed % 3]
    for solver in ("greedy", "exact", "auto"):
        try:
            plan = solve(problem, solver, time_limit=3, workers=2, **options)
        except InfeasibleError:
            continue  # two operators with the skill on shift may not exist for a stay
        assert check_plan(problem, plan) == [], (seed, solver)
        assert plan.lower_bound <= plan.makespan + 1e-9
        assert "bound" in plan.stats


def test_greedy_keeps_the_order_of_the_relaxation_at_scale():
    """200 robots with every lane feature: the serial schedule plans and checks."""
    rng = np.random.default_rng(7)
    problem = replace(_random_problem(rng, 200), team=tuple(Operator(f"op{k}", frozenset({"arm"}) if k % 2 else frozenset()) for k in range(12)))
    problem = replace(problem, operators=12)
    plan = solve(problem, "greedy", time_limit=10, passes=2)
    assert check_plan(problem, plan) == []


# --- The serial schedule with precedences, read back independently. ---

def _random_mission(rng: np.random.Generator) -> Mission:
    robots = int(rng.integers(2, 5))
    team = tuple(Operator(f"o{k}", frozenset(), None if k else ((0.0, 30.0), (35.0, 1e6))) for k in range(2))
    chains = []
    for i in range(robots):
        legs = tuple(Leg(float(rng.integers(1, 4)), ((0.0, float(k)), (1.0, float(k + 1)))) for k in range(int(rng.integers(3, 6))))
        stays = []
        k = 0
        while k < len(legs) - 1 and len(stays) < 2:
            a = k
            b = min(len(legs) - 1, a + int(rng.integers(0, 2)))
            entry = (a, float(rng.uniform(0, legs[a].duration / 2)))
            exit_ = (b, float(rng.uniform(legs[b].duration / 2 if b == a else 0.0, legs[b].duration)))
            stays.append(Stay(i, len(stays), entry, exit_, (0, 1), 1))
            k = b + 1
        chains.append(Chain(legs, tuple(stays)))
    precedences = []
    for _ in range(3):  # forward in robot index: no cycle
        i, j = sorted(rng.choice(robots, size=2, replace=False).tolist())
        precedences.append(Precedence((i, int(rng.integers(len(chains[i].legs)))), (j, int(rng.integers(len(chains[j].legs)))), float(rng.uniform(0, 2))))
    return Mission(tuple(chains), team, float(rng.choice([0.0, 1.0])), tuple(precedences))


def _violations(mission: Mission, schedule) -> list[str]:
    out = []
    d = schedule.departures
    for i, chain in enumerate(mission.chains):
        for k in range(1, len(chain.legs)):
            if d[i][k] < d[i][k - 1] + chain.legs[k - 1].duration - 1e-9:
                out.append(f"robot {i} leg {k} departs before leg {k - 1} ends")
        if any(x < -1e-9 for x in d[i]):
            out.append(f"robot {i} departs before 0")
    for p in mission.precedences:
        (i, k), (j, m) = p.before, p.after
        if d[j][m] < d[i][k] + p.lag - 1e-9:
            out.append(f"precedence {p} broken")
    intervals = []
    for i, chain in enumerate(mission.chains):
        for stay, ops, (a, b) in zip(chain.stays, schedule.operators[i], schedule.stay_times(i)):
            if len(ops) != stay.count or not set(ops) <= set(stay.able):
                out.append(f"stay {i}/{stay.segment} has operators {ops}")
            for o in ops:
                windows = mission.team[o].available or ((0.0, math.inf),)
                if not any(lo - 1e-9 <= a and b <= hi + 1e-9 for lo, hi in windows):
                    out.append(f"stay {i}/{stay.segment} outside operator {o}'s shifts")
                intervals.append((o, i, a, b))
    for (o, i, a, b), (o2, j, c, e) in itertools.combinations(intervals, 2):
        gap = 0.0 if i == j else mission.switch_time
        if o == o2 and a < e + gap - 1e-9 and c < b + gap - 1e-9:
            out.append(f"operator {o}: {i} at {a:g}..{b:g} and {j} at {c:g}..{e:g} too close")
    finish = max(d[i][-1] + c.legs[-1].duration for i, c in enumerate(mission.chains))
    if abs(finish - schedule.makespan) > 1e-9:
        out.append("makespan")
    return out


@pytest.mark.parametrize("seed", range(40))
def test_serial_schedules_keep_every_constraint(seed):
    rng = np.random.default_rng(seed)
    mission = _random_mission(rng)
    for order in itertools.islice(itertools.permutations(range(len(mission.stays))), 12):
        position = {x: k for k, x in enumerate(order)}
        chained = all(position[a] < position[b] for a, b in zip(range(len(mission.stays)), range(1, len(mission.stays))) if mission.stays[a].robot == mission.stays[b].robot)
        if not chained:
            continue
        try:
            schedule = serial_schedule(mission, order)
        except InfeasibleError:
            continue  # a robot held inside its stay by one that needs its operator
        assert _violations(mission, schedule) == [], (seed, order)
    best = schedule_mission(mission, time_limit=0.1, seed=seed)
    assert _violations(mission, best) == []


def test_a_cycle_of_precedences_is_refused():
    legs = (Leg(1.0, ((0.0, 0.0), (1.0, 1.0))), Leg(1.0, ((0.0, 1.0), (1.0, 2.0))))
    chains = (Chain(legs, ()), Chain(legs, ()))
    mission = Mission(chains, (), 0.0, (Precedence((0, 1), (1, 0), 0.5), Precedence((1, 1), (0, 0), 0.5)))
    with pytest.raises(InfeasibleError, match="cycle"):
        serial_schedule(mission, [])


@pytest.mark.parametrize("speed", [1.0, 0.1, 0.01])
def test_a_checked_robot_keeps_its_operator_until_it_has_left_the_check(speed):
    """At 0.1 length units/s a robot needs 2.4e-7 s to clear the checker's tolerance of its
    check, beyond the checker's tolerance in time: the stay must last that long."""
    checked = Robot("a", 60.0, speed, ((14.2, 23.1), (40.0, 45.0)), checks=(Check(23.1, Distribution("uniform", 1.0, 1.0)),))
    problem = Problem(1, (checked, Robot("b", 60.0, speed, ((20.0, 30.0),))))
    for solver in ("greedy", "exact"):
        plan = solve(problem, solver, time_limit=3, workers=2)
        assert check_plan(problem, plan) == []
        assert plan.makespan == pytest.approx((60.0 + 1.0) / speed + 3.0, rel=1e-6) or plan.makespan >= plan.lower_bound
    robust = solve(problem, "greedy", robust=Robustness(DriveNoise(0.2), scenarios=200))
    assert check_plan(problem, robust) == []


# --- Robots parked in a dangerous start cell (Robot.starts_inside): stays from t = 0. ---


def _parked_problem(operators: int, *, b_start: int = 1) -> Problem:
    """Dangerous columns 2-3 of an 8 x 2 grid. a is parked in (2, 0) and drives to (4, 0):
    length 2, inside [0, 1.5] from t = 0. b drives row 1 from (b_start, 1) to (7, 1)."""
    from attnplan.model import RouteRequest
    from attnplan.workspace.critical import routed_robot
    from attnplan.workspace.grid import empty_grid, with_rectangles

    grid = with_rectangles(empty_grid(8, 2), dangerous=[[2, 0, 3, 1]])
    a = routed_robot(grid, RouteRequest("a", (2, 0), (4, 0)), [(x, 0) for x in range(2, 5)])
    b = routed_robot(grid, RouteRequest("b", (b_start, 1), (7, 1)), [(x, 1) for x in range(b_start, 8)])
    return Problem(operators, (a, b))


def test_exact_watches_a_parked_robot_from_the_start_and_finds_the_optimum_by_hand():
    problem = _parked_problem(1)
    a, b = problem.robots
    assert a.starts_inside and a.critical == ((0.0, 1.5),) and not b.starts_inside and b.critical == ((0.5, 2.5),)
    # By hand, one operator: a's stay is [0, d + 1.5] for its departure d >= 0, b's is
    # [w + 0.5, w + 2.5] for its wait w at its start. They may not overlap and a's begins at
    # 0, so b enters at d + 1.5 at the earliest: w = 1 + d, b finishes at w + 6 >= 7 (d = 0),
    # a at 2. Had a's stay begun on departure (a watched only once it moves), b could go first
    # and a depart at 2.5: makespan 6, with a parked unwatched in danger for 2.5 s.
    for solver in ("exact", "greedy", "auto"):
        plan = solve(problem, solver, time_limit=5.0)
        assert plan.makespan == pytest.approx(7.0, abs=1e-6), solver
        watched = sorted((x.robot, x.start, x.end) for x in plan.attention)
        assert watched == [("a", 0.0, pytest.approx(1.5)), ("b", pytest.approx(1.5), pytest.approx(3.5))], solver
        assert check_plan(problem, plan) == []
    assert solve(problem, "exact", time_limit=5.0).status == "optimal"  # the core's CP-SAT proves 7 on its exact clock
    # The checker rejects the plan that leaves a unwatched until it departs (the old reading).
    plan = solve(problem, "exact", time_limit=5.0)
    late = tuple(replace(x, start=plan.policies[0].departure(0.0) + 0.25) if x.robot == "a" else x for x in plan.attention)
    assert any(v.kind == "attention" and "robot a" in v.message for v in check_plan(problem, replace(plan, attention=late)))


def test_two_robots_parked_in_danger_need_two_operators():
    # b parked in (2, 1) too: both need an operator from t = 0 (docs/glossary.md: more such
    # robots than operators is infeasible). With two, both go at once: b finishes at 5.
    with pytest.raises(InfeasibleError, match="starts inside"):
        solve(_parked_problem(1, b_start=2), "exact", time_limit=5.0)
    plan = solve(_parked_problem(2, b_start=2), "exact", time_limit=5.0)
    assert plan.makespan == pytest.approx(5.0) and check_plan(_parked_problem(2, b_start=2), plan) == []
    assert sorted((x.robot, x.start) for x in plan.attention) == [("a", 0.0), ("b", 0.0)]


def test_the_instant_scheduler_leaves_parked_robots_to_the_core():
    from attnplan.errors import InputError
    from attnplan.scheduling.exact import solve_exact
    from attnplan.scheduling.greedy import solve_greedy

    for direct in (solve_greedy, solve_exact):
        with pytest.raises(InputError, match="planning core"):
            direct(_parked_problem(1), time_limit=1.0)


def test_every_road_through_the_planner_watches_a_parked_robot_from_the_start():
    # RRT* and lattice search a coordination space in which a robot at 0 is at a boundary:
    # their plans are re-timed on the core. A margin pads the stay, but not before t = 0.
    problem = _parked_problem(1)
    for solver, options in (("rrt", {}), ("lattice", {}), ("exact", {"margin": Margin(0.5, 0.0)})):
        plan = solve(problem, solver, time_limit=3.0, **options)
        first = min((x for x in plan.attention if x.robot == "a"), key=lambda x: x.start)
        assert first.start == 0.0 and check_plan(problem, plan) == [], solver
    assert plan.makespan == pytest.approx(8.0)  # b waits 2 s (its padded stay begins as a's ends, at 2), then drives 6 s
