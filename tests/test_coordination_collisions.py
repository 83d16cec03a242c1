"""Robot-robot collisions as obstacles of the coordination space (its original use)."""

from __future__ import annotations

import numpy as np
import pytest

from attnplan import coordination as cs
from attnplan.check import check_collisions
from attnplan.model import DEFAULT_ROBOT_RADIUS, Problem, Robot
from attnplan.planning.planner import solve
from attnplan.workspace.grid import empty_grid, path_length

R = DEFAULT_ROBOT_RADIUS


def _robot(name, path, speed=1.0):
    return Robot(name, path_length(path), speed, (), tuple(path))


def _position(robot: Robot, s):
    """Where a robot is at arc length s (a number or an array of them): plain interpolation
    along its path (written apart)."""
    cells = np.array(robot.path, float)
    if len(cells) == 1:
        return np.broadcast_to(cells[0], np.shape(s) + (2,))
    at = np.r_[0.0, np.cumsum(np.hypot(*np.diff(cells, axis=0).T))]
    return np.stack([np.interp(s, at, cells[:, 0]), np.interp(s, at, cells[:, 1])], axis=-1)


def _random_robots(rng, count=3):
    grid = empty_grid(4, 4)  # small, so that paths come close
    robots = []
    for k in range(count):
        path = [tuple(int(v) for v in rng.integers(0, 4, 2))]
        for _ in range(int(rng.integers(1, 5))):
            moves = [(path[-1][0] + dx, path[-1][1] + dy) for dx, dy in grid.moves()]
            path.append([m for m in moves if grid.inside(m)][int(rng.integers(0, 3))])
        robots.append(_robot(f"r{k}", path))
    return robots


def _closest(robots, x):
    return min(np.hypot(*(_position(robots[i], x[i]) - _position(robots[j], x[j]))) for i in range(len(robots)) for j in range(i + 1, len(robots)))


def _closest_along(robots, points):
    """The closest approach of any two robots at each row of points (one row per sample)."""
    at = [_position(robot, points[:, i]) for i, robot in enumerate(robots)]
    return np.min([np.linalg.norm(at[i] - at[j], axis=-1) for i in range(len(robots)) for j in range(i + 1, len(robots))], axis=0)


def test_the_point_test_is_the_distance_of_the_discs():
    colliding = free = 0
    for seed in range(6):
        rng = np.random.default_rng(seed)
        robots = _random_robots(rng)
        space = cs.coordination_space(Problem(3, tuple(robots), robot_radius=R))
        points = rng.uniform(0, 1, (300, 3)) * space.lengths
        expected = np.array([_closest(robots, x) < 2 * R - 1e-9 for x in points])
        assert (cs.points_collide(space, points) == expected).all(), seed
        colliding, free = colliding + expected.sum(), free + (~expected).sum()
    assert colliding >= 100 and free >= 100  # both kinds were drawn


@pytest.mark.parametrize("seed", range(5))
def test_the_edge_test_finds_the_first_overlap_found_by_dense_sampling(seed):
    rng = np.random.default_rng(seed)
    robots = _random_robots(rng)
    space = cs.coordination_space(Problem(3, tuple(robots), robot_radius=R))
    decided = 0
    for _ in range(40):
        x, y = (np.sort(rng.uniform(0, 1, (2, 3)), axis=0) * space.lengths)
        first = cs.first_collision(space, x, y[None])[0]
        lams = np.linspace(0, 1, 1001)
        hits = _closest_along(robots, x + lams[:, None] * (y - x)) < 2 * R - 1e-6
        if hits.any():
            # The sampled first hit is at or after the exact one, within a sample.
            assert first <= lams[hits.argmax()] + 1e-9
            assert first >= lams[max(hits.argmax() - 1, 0)] - 1e-9
            decided += 1
        elif first < 1.0:
            # An overlap shorter than a sample, or within the sampling margin: it must be tiny.
            end = x + first * (y - x)
            assert _closest(robots, end) < 2 * R + 1e-3
        else:
            decided += 1
    assert decided >= 35


def test_the_lattice_keeps_crossing_robots_apart():
    a = _robot("a", [(0, 2), (1, 2), (2, 2), (3, 2), (4, 2)])
    b = _robot("b", [(2, 0), (2, 1), (2, 2), (2, 3), (2, 4)])
    free = Problem(1, (a, b))
    together = solve(free, "lattice", resolution=0.5)
    assert check_collisions(list(together.robots), list(together.policies), R)  # both straight through
    apart = solve(Problem(1, (a, b), robot_radius=R), "lattice", resolution=0.5)
    assert check_collisions(list(apart.robots), list(apart.policies), R) == []
    assert apart.makespan > together.makespan


def test_the_compiled_kernel_agrees_with_the_reference():
    from attnplan.scheduling import rrt_kernel as kernel
    from attnplan.scheduling.rrt import packed_patches

    agree = hits = 0
    for seed in range(5):
        rng = np.random.default_rng(seed)
        robots = _random_robots(rng)
        space = cs.coordination_space(Problem(3, tuple(robots), robot_radius=R))
        patches, limit = packed_patches(space)
        for _ in range(60):
            x, y = np.sort(rng.uniform(0, 1, (2, 3)), axis=0) * space.lengths
            reference = cs.first_collision(space, x, y[None])[0]
            compiled = kernel.first_collision(x, y, patches, limit)[0]
            assert (compiled > 1.0) == (reference >= 1.0)
            if reference < 1.0:
                assert compiled == pytest.approx(reference, abs=1e-9)
                hits += 1
            assert kernel.collides(x, patches, limit) == bool(cs.points_collide(space, x)[0])
            agree += 1
    assert hits >= 50


def test_rrt_keeps_crossing_robots_apart():
    a = _robot("a", [(0, 2), (1, 2), (2, 2), (3, 2), (4, 2)])
    b = _robot("b", [(2, 0), (2, 1), (2, 2), (2, 3), (2, 4)])
    solved = 0
    for seed in range(5):
        plan = solve(Problem(1, (a, b), robot_radius=R), "rrt", samples=2000, seed=seed)
        assert check_collisions(list(plan.robots), list(plan.policies), R) == []
        solved += 1
    assert solved == 5


def test_the_checker_finds_collisions_of_a_problem_with_bodies_and_schedulers_refuse_one():
    a = _robot("a", [(0, 2), (1, 2), (2, 2), (3, 2), (4, 2)])
    b = _robot("b", [(2, 0), (2, 1), (2, 2), (2, 3), (2, 4)])
    from dataclasses import replace

    from attnplan.check import check_plan
    from attnplan.errors import InputError

    crossing = solve(Problem(1, (a, b)), "lattice", resolution=0.5)
    bodies = Problem(1, (a, b), robot_radius=R)
    found = {v.kind for v in check_plan(bodies, replace(crossing, robot_radius=R))}
    assert "collision" in found
    apart = solve(bodies, "lattice", resolution=0.5)
    assert check_plan(bodies, apart) == [] and apart.robot_radius == R
    # A plan that does not say its robots have bodies is not one the controller keeps apart.
    assert "problem" in {v.kind for v in check_plan(bodies, replace(apart, robot_radius=None))}
    with pytest.raises(InputError, match="does not keep robots that share a map apart"):
        solve(bodies, "exact")
