"""Attention RRT* and the lattice with named operators: the matching (Hall) test of the
coordination space against brute force, and plans re-timed for skills, counts and shifts."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from helpers import assert_valid

from attnplan import coordination as cs
from attnplan.scheduling.bounds import team_lower_bound
from attnplan.errors import InputError
from attnplan.instances import random_problem
from attnplan.io import problem_from_data
from attnplan.model import Need, Operator, Problem, Robot
from attnplan.scheduling import rrt_kernel as kernel
from attnplan.planning.planner import solve
from attnplan.scheduling.lattice import solve_lattice
from attnplan.scheduling.rrt import kernel_segments, solve_rrt

SKILLS = ("arm", "wheeled", "night")


def random_team_problem(rng: np.random.Generator) -> Problem:
    """2-5 robots of 0-2 segments on a 10-unit trajectory, 1-4 operators with random skills;
    segments ask for a random skill and 1-2 operators (some cannot be watched at all)."""
    team = tuple(
        Operator(f"o{k}", frozenset(s for s in SKILLS if rng.random() < 0.6)) for k in range(int(rng.integers(1, 5)))
    )
    robots = []
    for i in range(int(rng.integers(2, 6))):
        cuts = np.sort(rng.choice(np.arange(1, 10), size=4, replace=False)).astype(float)
        critical = tuple((cuts[2 * k], cuts[2 * k + 1]) for k in range(int(rng.integers(0, 3))))
        needs = tuple(Need(str(rng.choice(SKILLS)) if rng.random() < 0.5 else None, int(rng.integers(1, 3))) for _ in critical)
        robots.append(Robot(f"r{i}", 10.0, critical=critical, needs=needs))
    return Problem(len(team), tuple(robots), team=team)


def segment_needs(problem: Problem) -> list[tuple[int, float, float, set[int], int]]:
    """(robot, start, end, able operators, count) per critical segment, straight from the model."""
    out = []
    for i, robot in enumerate(problem.robots):
        for k, (s, f) in enumerate(robot.critical):
            able = {o for o, op in enumerate(problem.team) if op.can_watch(robot.skills_for(k))}
            out.append((i, s, f, able, robot.need(k).operators))
    return out


def matchable(needs: list[tuple[set[int], int]]) -> bool:
    """Brute force: some choice of ``count`` able operators per segment uses each operator once."""
    choices = [itertools.combinations(sorted(able), count) for able, count in needs]
    return any(len(set().union(*map(set, pick))) == sum(c for _, c in needs) for pick in itertools.product(*choices))


def brute_point_free(problem: Problem, point: np.ndarray) -> bool:
    return matchable([(able, count) for i, s, f, able, count in segment_needs(problem) if s < point[i] < f])


def brute_edge_free(problem: Problem, x: np.ndarray, y: np.ndarray) -> bool:
    """Match at the middle of every stretch between two boundary crossings on the edge."""
    events = {0.0, 1.0}
    for i, s, f, _, _ in segment_needs(problem):
        if y[i] != x[i]:
            events |= {lam for lam in ((s - x[i]) / (y[i] - x[i]), (f - x[i]) / (y[i] - x[i])) if 0 < lam < 1}
    events = sorted(events)
    return all(brute_point_free(problem, x + (a + b) / 2 * (y - x)) for a, b in zip(events, events[1:]) if b - a > 1e-12)


def brute_box_free(problem: Problem, x: np.ndarray, y: np.ndarray) -> bool:
    """No point of the edge's bounding box is an obstacle: every robot in any one of the
    segments the box meets (or in none), all choices."""
    lo, hi = np.minimum(x, y), np.maximum(x, y)
    met: dict[int, list] = {i: [None] for i in range(len(problem.robots))}
    for i, s, f, able, count in segment_needs(problem):
        if max(lo[i], s) < min(hi[i], f) or (lo[i] == hi[i] and s < lo[i] < f):
            met[i].append((able, count))
    return all(matchable([n for n in pick if n is not None]) for pick in itertools.product(*met.values()))


def random_points(rng: np.random.Generator, space: cs.CoordinationSpace, count: int) -> np.ndarray:
    """Points on a half-unit grid: inside segments, on their boundaries, and between."""
    return (rng.uniform(0, space.lengths, (count, space.dimension)) * 2).round() / 2


def test_the_matching_test_agrees_with_a_brute_force_matching():
    rng = np.random.default_rng(11)
    blocked = kinds = 0
    for _ in range(60):
        problem = random_team_problem(rng)
        space = cs.coordination_space(problem)
        kinds = max(kinds, space.kinds)
        segments = kernel_segments(space)
        load = np.zeros(len(space.kind_capacity), np.int64)
        points = random_points(rng, space, 40)
        expected = [brute_point_free(problem, x) for x in points]
        assert list(cs.points_are_free(space, points)) == expected
        assert [kernel.point_free_kinds(x, *segments, load) for x in points] == expected
        blocked += expected.count(False)
    assert blocked >= 200 and kinds >= 4


def test_the_edge_tests_agree_with_a_brute_force_matching():
    rng = np.random.default_rng(12)
    blocked = boxes = 0
    for _ in range(40):
        problem = random_team_problem(rng)
        space = cs.coordination_space(problem)
        segments = kernel_segments(space)
        lo, hi, load = np.empty(len(space.segment_robot)), np.empty(len(space.segment_robot)), np.zeros(len(space.kind_capacity), np.int64)
        for _ in range(15):
            x = random_points(rng, space, 1)[0]
            y = np.minimum(space.lengths, x + rng.uniform(0, 6, space.dimension).round())
            reference = cs.first_blocked(space, x, y[None])[0]
            assert (reference >= 1.0) == brute_edge_free(problem, x, y), (x, y)
            compiled = kernel.first_blocked_kinds(x, y, *segments, lo, hi, load)
            assert (compiled > 1.0) == (reference >= 1.0)
            if reference < 1.0:
                assert compiled == pytest.approx(reference)
                blocked += 1
            box = brute_box_free(problem, x, y)
            assert cs.edges_are_free_box(space, x, y[None])[0] == box
            assert kernel.box_free_kinds(x, y, *segments, space.dimension) == box
            boxes += not box
    assert blocked >= 100 and boxes >= 100


def plain_first_blocked(space: cs.CoordinationSpace, x: np.ndarray, y: np.ndarray) -> float:
    """The test as it was for p identical operators: more than p robots inside (1.0 if never)."""
    intervals = []
    for r, s, f in zip(space.segment_robot, space.segment_start, space.segment_end):
        if y[r] == x[r]:
            lo, hi = (0.0, 1.0) if s < x[r] < f else (2.0, 2.0)
        else:
            a, b = sorted(((s - x[r]) / (y[r] - x[r]), (f - x[r]) / (y[r] - x[r])))
            lo, hi = min(max(a, 0.0), 1.0), min(max(b, 0.0), 1.0)
        intervals.append((lo, hi) if hi - lo > 1e-12 else (2.0, 2.0))
    blocked = [lo for lo, _ in intervals if lo < 1.0 and sum(a <= lo and b > lo + 1e-12 for a, b in intervals) > space.operators]
    return min(blocked, default=1.0)


def test_with_identical_operators_the_tests_are_the_plain_count():
    rng = np.random.default_rng(13)
    blocked = 0
    for _ in range(15):
        problem = random_problem(int(rng.integers(2, 5)), int(rng.integers(1, 3)), rng=rng, length=(10, 30), segment_length=(2, 8), decimals=0)
        space = cs.coordination_space(problem)
        assert space.kinds == 1 and space.kind_capacity.tolist() == [0, problem.operators]
        assert (space.segment_weight == 1).all()
        segments = kernel_segments(space)
        lo, hi, load = np.empty(len(space.segment_robot)), np.empty(len(space.segment_robot)), np.zeros(2, np.int64)
        points = random_points(rng, space, 50)
        counts = [sum(s < x[r] < f for r, s, f in zip(space.segment_robot, space.segment_start, space.segment_end)) for x in points]
        assert list(cs.points_are_free(space, points)) == [c <= problem.operators for c in counts]
        assert [kernel.point_free_kinds(x, *segments, load) for x in points] == [c <= problem.operators for c in counts]
        for x in points[:25]:
            y = np.minimum(space.lengths, x + rng.uniform(0, 10, space.dimension))
            plain = plain_first_blocked(space, x, y)
            assert cs.first_blocked(space, x, y[None])[0] == pytest.approx(plain)
            compiled = kernel.first_blocked_kinds(x, y, *segments, lo, hi, load)
            assert (compiled > 1.0) == (plain >= 1.0) and (plain >= 1.0 or compiled == pytest.approx(plain))
            blocked += plain < 1.0
    assert blocked >= 50


def test_more_than_twelve_kinds_are_refused():
    team = tuple(Operator(f"o{k}", frozenset({f"skill{k}"})) for k in range(13))
    robots = tuple(Robot(f"r{k}", 4.0, critical=((1.0, 2.0),), type=f"skill{k}") for k in range(13))
    with pytest.raises(InputError, match="13 kinds"):
        cs.coordination_space(Problem(13, robots, team=team))


def test_attention_obstacles_of_a_team_are_minimal_conflicts():
    # Two segments needing both operators each: either alone fills the team, so each
    # robot's segment is an obstacle by itself (a box spanning the other robot).
    team = (Operator("ann", frozenset({"arm"})), Operator("bob", frozenset({"arm"})))
    robots = (Robot("a", 10.0, critical=((2.0, 4.0),), needs=(Need("arm", 2),)), Robot("b", 10.0, critical=((5.0, 6.0),), needs=(Need(None, 1),)))
    space = cs.coordination_space(Problem(2, robots, team=team))
    boxes = cs.attention_obstacles(space)
    assert sorted(b.tolist() for b in boxes) == [[[2, 4], [5, 6]]]
    assert not cs.point_is_free(space, np.array([3.0, 5.5])) and cs.point_is_free(space, np.array([3.0, 7.0]))


TEAM = {
    "operators": [
        {"name": "ann", "skills": ["wheeled", "arm"]},
        {"name": "bob", "skills": ["wheeled"], "available": [[0, 9], [14, 1000]]},  # a break from 9 to 14
        {"name": "cy", "skills": ["arm"]},
    ],
    "robots": [
        {"name": "a", "length": 10, "type": "wheeled", "critical": [[1, 7]]},
        {"name": "b", "length": 12, "type": "wheeled", "critical": [[1, 5], [6, 11]]},
        {"name": "c", "length": 10, "critical": [{"span": [1, 7], "skill": "arm", "operators": 2}]},
        {"name": "d", "length": 9, "critical": [[1, 4], {"span": [5, 8], "skill": "arm"}]},
    ],
}


@pytest.mark.parametrize("switch_time", [0.0, 1.0])
@pytest.mark.parametrize("solver", ["rrt", "lattice"])
def test_coordination_space_solvers_plan_named_operators(solver, switch_time):
    problem = problem_from_data({**TEAM, "switch_time": switch_time} if switch_time else TEAM)
    bound = team_lower_bound(problem).value
    optimum = solve(problem, "exact", time_limit=5.0, workers=1).makespan
    runs = [solve_rrt(problem, seed=seed, samples=2000) for seed in range(3)] if solver == "rrt" else [solve_lattice(problem)]
    for plan in runs:
        assert_valid(problem, plan)
        assert plan.team == problem.team and plan.solver == solver
        assert plan.makespan >= bound - 1e-9 and plan.makespan >= optimum - 1e-9
        assert plan.lower_bound <= plan.makespan


@pytest.mark.parametrize("options", [{"smooth": False}, {"edge_test": "box"}, {"metric": "euclidean"}])
def test_rrt_variants_plan_named_operators(options):
    problem = problem_from_data(TEAM)
    plan = solve_rrt(problem, seed=4, samples=1500, **options)
    assert_valid(problem, plan)
    assert plan.makespan >= team_lower_bound(problem).value - 1e-9
