"""Property tests on random problems: valid plans, exact <= greedy, bounds below the optimum,
and exact equal to the brute-force reference on tiny instances."""

from __future__ import annotations

import math

import pytest
from helpers import as_reference, assert_valid
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reference import brute_force_makespan

from attnplan.bounds import best_lower_bound, lower_bounds
from attnplan.errors import NoPlanFoundError
from attnplan.model import Problem, Robot, merge_segments
from attnplan.planning.planner import solve
from attnplan.scheduling.jobs import job_chains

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


@SETTINGS
@given(problems(max_robots=3, max_segments=2, max_jobs=5, decimals=True))
def test_rounded_times_keep_plans_valid_and_bounds_sound(p):
    p = Problem(1, p.robots, p.switch_time)
    optimum = brute_force_makespan(as_reference(p), 1, p.switch_time)
    exact = solve(p, "exact", time_limit=20)
    assert_valid(p, exact)
    assert exact.lower_bound <= optimum + 1e-6
    assert exact.makespan == pytest.approx(optimum, rel=2e-3, abs=1e-2)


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


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems(max_robots=4, max_segments=2))
def test_coordination_space_planners_are_valid(p):
    p = Problem(p.operators, p.robots, 0.0)
    bound = best_lower_bound(job_chains(p)).value
    small = math.prod(r.length + 1 for r in p.robots) <= 30_000  # the lattice's point count
    for name, options in (("rrt", {"samples": 1500}), ("lattice", {"resolution": 1.0})):
        if name == "lattice" and not small:
            continue
        try:
            plan = solve(p, name, **options)
        except NoPlanFoundError:
            continue
        assert_valid(p, plan)
        assert plan.makespan >= bound - 1e-6
