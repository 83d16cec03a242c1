"""Property tests on random problems: valid plans, exact <= greedy, bounds below the optimum,
and exact equal to the brute-force reference on tiny instances."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import as_reference, assert_valid
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reference import brute_force_makespan

from attnplan.scheduling.bounds import best_lower_bound, lower_bounds, preemptive_bound
from attnplan.coordination import coordination_space, edges_are_free
from attnplan.errors import NoPlanFoundError
from attnplan.model import Problem, Robot, merge_segments
from attnplan.planning.planner import solve
from attnplan.scheduling.jobs import choose_scale, job_chains, scale_chains
from attnplan.scheduling.lattice import lattice_is_exact

SETTINGS = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def robots(draw, max_segments: int, decimals: bool = False):
    length = draw(st.integers(4, 30))
    points = sorted(draw(st.sets(st.integers(0, length), max_size=2 * max_segments)))
    if len(points) % 2:
        points = points[:-1]
    segments = [(points[k], points[k + 1]) for k in range(0, len(points), 2)]
    speed = draw(st.sampled_from([1.0, 1.0, 0.5, 2.0])) if not decimals else draw(st.sampled_from([1.0, 0.7, 1.3]))
    return float(length), speed, segments


@st.composite
def problems(draw, *, max_robots: int, max_segments: int, max_jobs: int | None = None, decimals: bool = False):
    count = draw(st.integers(1, max_robots))
    specs = [draw(robots(max_segments, decimals)) for _ in range(count)]
    if max_jobs is not None:
        budget = max_jobs
        trimmed = []
        for length, speed, segments in specs:
            segments = merge_segments(segments)[: max(0, budget)]
            budget -= len(segments)
            trimmed.append((length, speed, segments))
        specs = trimmed
    operators = draw(st.integers(1, 3))
    switch = draw(st.sampled_from([0.0, 0.0, 1.0, 2.5]))
    built = tuple(Robot(f"r{k}", length, speed, merge_segments(seg)) for k, (length, speed, seg) in enumerate(specs))
    return Problem(operators, built, switch)


@SETTINGS
@given(problems(max_robots=3, max_segments=2, max_jobs=5))
def test_exact_equals_brute_force_on_tiny_instances(p):
    operators = min(p.operators, 2)  # keeps the reference's operator choices small
    p = Problem(operators, p.robots, p.switch_time)
    optimum = brute_force_makespan(as_reference(p), p.operators, p.switch_time)
    exact = solve(p, "exact", time_limit=20)
    assert_valid(p, exact)
    assert exact.status == "optimal"
    assert exact.makespan == pytest.approx(optimum, abs=1e-6)
    greedy = solve(p, "greedy")
    assert_valid(p, greedy)
    assert greedy.makespan >= optimum - 1e-6
    for bound in lower_bounds(job_chains(p)):
        assert bound.value <= optimum + 1e-6, bound
    # On the solver's integer data too, where the preemptive (max-flow) bound joins them.
    real = job_chains(p)
    scaled = scale_chains(real, choose_scale(real))
    for bound in lower_bounds(scaled.chains):
        assert scaled.real_bound(bound.value) <= optimum + 1e-6, bound


@SETTINGS
@given(problems(max_robots=4, max_segments=2, max_jobs=6))
def test_the_preemptive_bound_is_sound_with_one_operator(p):
    p = Problem(1, p.robots, 0.0)
    optimum = brute_force_makespan(as_reference(p), 1)
    real = job_chains(p)
    scaled = scale_chains(real, choose_scale(real))
    bound = preemptive_bound(scaled.chains, 0)
    assert scaled.real_bound(bound.value) <= optimum + 1e-6


@pytest.mark.slow
@SETTINGS
@given(problems(max_robots=3, max_segments=2, max_jobs=5, decimals=True))
def test_rounded_times_keep_plans_valid_and_bounds_sound(p):
    p = Problem(1, p.robots, p.switch_time)
    optimum = brute_force_makespan(as_reference(p), 1, p.switch_time)
    exact = solve(p, "exact", time_limit=20)
    assert_valid(p, exact)
    assert exact.lower_bound <= optimum + 1e-6
    assert exact.makespan == pytest.approx(optimum, rel=2e-3, abs=1e-2)


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems(max_robots=8, max_segments=3))
def test_every_solver_is_valid_and_ordered(p):
    bound = best_lower_bound(job_chains(p)).value
    plans = {name: solve(p, name, time_limit=2) for name in ("greedy", "exact", "auto")}
    for plan in plans.values():
        assert_valid(p, plan)
        assert plan.makespan >= bound - 1e-6
        assert plan.lower_bound <= plan.makespan + 1e-6
    assert plans["exact"].makespan <= plans["greedy"].makespan + 1e-6
    assert plans["auto"].makespan <= plans["greedy"].makespan + 1e-6


def small_integer_problem(rng: np.random.Generator) -> Problem:
    """1-4 robots of integer length 4..30 with up to 2 integer segments, speeds 1, 0.5 or 2,
    and fewer operators than robots (else the straight line to the goal is usually free)."""
    robots = []
    count = int(rng.integers(1, 5))
    for k in range(count):
        length = int(rng.integers(4, 31))
        points = sorted(set(rng.integers(0, length + 1, int(rng.integers(2, 5))).tolist()))
        if len(points) % 2:
            points = points[:-1]
        segments = [(float(points[j]), float(points[j + 1])) for j in range(0, len(points), 2)]
        robots.append(Robot(f"r{k}", float(length), float(rng.choice([1.0, 1.0, 0.5, 2.0])), merge_segments(segments)))
    return Problem(int(rng.integers(1, max(2, count))), tuple(robots), 0.0)


@pytest.mark.slow
def test_coordination_space_planners_are_valid():
    """RRT* is a random planner: it is judged by its success rate over seeds, on the
    instances where the straight line to the goal is blocked (elsewhere it starts with a
    plan). With 1,500 samples it solved 157 of the 159 blocked ones among seeds 0..299; requiring
    all but 2 of the blocked ones among these 40 leaves room for a change of luck (with 2
    samples it solves 8 of 19). The lattice is a complete search: on
    these integer instances it must always find a plan, and with a single speed it must
    equal the exact optimum."""
    blocked, rrt_solved, lattice_runs, lattice_exact = 0, 0, 0, 0
    for seed in range(40):
        p = small_integer_problem(np.random.default_rng([11, seed]))
        optimum = solve(p, "exact", time_limit=20)
        assert optimum.status == "optimal"
        space = coordination_space(p)
        straight = bool(edges_are_free(space, space.start, space.goal[None])[0])
        blocked += not straight
        try:
            rrt = solve(p, "rrt", samples=1500, seed=seed)
        except NoPlanFoundError:
            assert not straight, f"seed {seed}: RRT* failed with a free straight line to the goal"
        else:
            rrt_solved += not straight
            assert_valid(p, rrt)
            assert rrt.makespan >= optimum.makespan - 1e-6
        # The lattice has one point per unit of arc length per robot; skip the big ones (the two
        # above 10,000 points took two thirds of the test's time, and have several speeds).
        if math.prod(r.length + 1 for r in p.robots) > 10_000:
            continue
        lattice = solve(p, "lattice", resolution=1.0, time_limit=math.inf)
        lattice_runs += 1
        assert_valid(p, lattice)
        assert lattice.makespan >= optimum.makespan - 1e-6
        if lattice_is_exact(p, 1.0):
            lattice_exact += 1
            assert lattice.makespan == pytest.approx(optimum.makespan, abs=1e-6)
    # Seeds 0..39 give 19 blocked instances, 31 lattice-sized ones and 15 of those with a
    # single speed: make sure the generator still produces enough of each for the
    # checks above to mean something.
    assert blocked >= 15 and lattice_runs >= 25 and lattice_exact >= 10, (blocked, lattice_runs, lattice_exact)
    assert rrt_solved >= blocked - 2, (rrt_solved, blocked)
