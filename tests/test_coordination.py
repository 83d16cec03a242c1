"""Coordination-space geometry against brute force, and paths <-> policies."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_valid, problem

from attnplan import coordination as cs
from attnplan.instances import random_problem
from attnplan.scheduling import rrt_kernel as kernel
from attnplan.scheduling.plans import plan_from_policies


def brute_inside_count(space, point):
    return sum(s < point[r] < f for r, s, f in zip(space.segment_robot, space.segment_start, space.segment_end))


def brute_edge_free(space, x, y):
    """Count robots inside (by the definition) between every pair of consecutive instants at
    which some robot crosses a segment boundary: free when no such stretch has > p inside."""
    events = {0.0, 1.0}
    for r, s, f in zip(space.segment_robot, space.segment_start, space.segment_end):
        if y[r] != x[r]:
            events |= {lam for lam in ((s - x[r]) / (y[r] - x[r]), (f - x[r]) / (y[r] - x[r])) if 0 < lam < 1}
    events = sorted(events)
    for a, b in zip(events, events[1:]):
        if b - a > 1e-12 and brute_inside_count(space, x + (a + b) / 2 * (y - x)) > space.operators:
            return False
    return True


def random_spaces(count=20):
    rng = np.random.default_rng(7)
    for k in range(count):
        p = random_problem(int(rng.integers(2, 5)), int(rng.integers(1, 3)), rng=rng, length=(10, 30), segment_length=(2, 8), decimals=0)
        yield cs.coordination_space(p), rng


def test_point_test_matches_brute_force():
    for space, rng in random_spaces():
        points = rng.uniform(0, space.lengths, (200, space.dimension)).round()
        expected = [brute_inside_count(space, x) <= space.operators for x in points]
        assert list(cs.points_are_free(space, points)) == expected


def test_boundaries_need_no_operator():
    space = cs.coordination_space(problem(1, (10, [(2, 4)]), (10, [(2, 4)])))
    assert cs.point_is_free(space, np.array([2.0, 3.0]))      # r1 waits at s while r2 is inside
    assert cs.point_is_free(space, np.array([4.0, 3.0]))      # r1 has just left
    assert not cs.point_is_free(space, np.array([3.0, 3.0]))  # both inside


def test_exact_edge_test_matches_dense_sampling():
    agree = 0
    for space, rng in random_spaces():
        for _ in range(30):
            x = rng.uniform(0, space.lengths)
            y = np.minimum(space.lengths, x + rng.uniform(0, 10, space.dimension))
            exact = bool(cs.edges_are_free(space, x, y[None])[0])
            assert exact == brute_edge_free(space, x, y), (x, y)
            agree += 1
    assert agree == 600


def test_edge_through_a_corner_touch_is_free_but_box_test_rejects_it():
    # p = 1: r1 leaves [2, 4] exactly when r2 enters [2, 4]: the diagonal from (2, 0) to (6, 4).
    space = cs.coordination_space(problem(1, (10, [(2, 4)]), (10, [(2, 4)])))
    x, y = np.array([2.0, 0.0]), np.array([6.0, 4.0])
    assert cs.edges_are_free(space, x, y[None])[0]
    assert brute_edge_free(space, x, y)
    assert not cs.edges_are_free_box(space, x, y[None])[0]


def test_first_blocked_is_where_conflict_starts():
    space = cs.coordination_space(problem(1, (10, [(2, 4)]), (10, [(3, 5)])))
    lam = cs.first_blocked(space, np.zeros(2), np.array([[10.0, 10.0]]))[0]
    assert lam == pytest.approx(0.3)  # both inside from s = 3 on


def test_compiled_kernel_agrees_with_the_reference_geometry():
    for space, rng in random_spaces():
        seg = (space.segment_robot.astype(np.int64), space.segment_start, space.segment_end)
        lo, hi = np.empty(len(seg[0])), np.empty(len(seg[0]))
        for _ in range(30):
            x = rng.uniform(0, space.lengths)
            y = np.minimum(space.lengths, x + rng.uniform(0, 10, space.dimension))
            reference = cs.first_blocked(space, x, y[None])[0]
            compiled = kernel.first_blocked(x, y, *seg, space.operators, lo, hi)
            assert (compiled > 1.0) == (reference >= 1.0)
            if reference < 1.0:
                assert compiled == pytest.approx(reference)
            assert kernel.box_free(x, y, *seg, space.operators, space.dimension) == cs.edges_are_free_box(space, x, y[None])[0]
            assert kernel.point_free(x, *seg, space.operators) == cs.point_is_free(space, x)


def test_path_to_policies_and_back():
    p = problem(1, (10, [(2, 4)]), (10, [(2, 4)]))
    space = cs.coordination_space(p)
    # r1 crosses first; r2 waits at its boundary s = 2, then both drive on.
    path = np.array([[0, 0], [2, 2], [4, 2], [6, 4], [10, 8], [10, 10]], float)
    assert cs.path_is_free(space, path)
    policies = cs.path_to_policies(space, path)
    assert [pol.finish_time for pol in policies] == [10.0, 12.0]
    plan = plan_from_policies(p, policies, lower_bound=12.0, status="feasible", solver="test")
    assert_valid(p, plan)
    assert plan.status == "optimal" and plan.makespan == 12.0
    again = cs.policies_to_path(policies)
    assert again[0].tolist() == [0, 0] and again[-1].tolist() == [10, 10]
    assert cs.path_is_free(space, again)


def test_attention_obstacles_are_the_conflict_boxes():
    space = cs.coordination_space(problem(1, (10, [(2, 4), (6, 7)]), (10, [(3, 5)]), (10, [])))
    boxes = cs.attention_obstacles(space, (0, 1))
    assert sorted(b.tolist() for b in boxes) == [[[2, 4], [3, 5]], [[6, 7], [3, 5]]]
    for box in boxes:
        centre = box.mean(axis=1)
        assert not cs.point_is_free(space, np.r_[centre, 0.0])
