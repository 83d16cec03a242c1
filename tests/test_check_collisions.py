"""Robots as discs: the checker's exact collision test against hand cases and dense sampling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from attnplan.check import check_collisions
from attnplan.model import Policy, Robot
from attnplan.workspace.grid import empty_grid

R = math.sqrt(2) / 4  # the continuous-time MAPF grid convention


def robot(name: str, path: list, speed: float = 1.0) -> Robot:
    length = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(path, path[1:]))
    return Robot(name, length, speed, (), tuple(path))


def full_speed(r: Robot, wait: float = 0.0) -> Policy:
    if r.length == 0:
        return Policy(((0.0, 0.0),))
    points = [(0.0, 0.0)] + ([(wait, 0.0)] if wait else []) + [(wait + r.length / r.speed, r.length)]
    return Policy(tuple(points))


def pairs(robots, policies, radius=R):
    return [v.message for v in check_collisions(robots, policies, radius)]


def test_a_swap_in_a_corridor_collides_where_the_cells_would_not_say_so():
    a, b = robot("a", [(0, 0), (1, 0), (2, 0)]), robot("b", [(2, 0), (1, 0), (0, 0)])
    found = pairs([a, b], [full_speed(a), full_speed(b)])
    # Centres 2 apart closing at 2 cells/s reach 2r = 0.7071 at t = (2 - 0.7071) / 2.
    assert len(found) == 1 and "robots a and b collide at t=0.646447: centres 0 apart" in found[0]


def test_passing_diagonally_beside_a_stopped_robot_just_touches_and_is_allowed():
    a, b = robot("a", [(0, 0), (1, 1)]), robot("b", [(1, 0)])
    assert pairs([a, b], [full_speed(a), full_speed(b)]) == []
    # A slightly larger body does collide there.
    assert pairs([a, b], [full_speed(a), full_speed(b)], radius=R * 1.001)


def test_two_diagonals_crossing_in_a_block_collide():
    a, b = robot("a", [(0, 0), (1, 1)]), robot("b", [(1, 0), (0, 1)])
    assert pairs([a, b], [full_speed(a), full_speed(b)])
    # One second apart they pass: b starts once a has left the block's centre far enough.
    assert pairs([a, b], [full_speed(a), full_speed(b, wait=1.3)]) == []


def test_robots_stay_at_their_goal_and_are_at_their_start_from_time_zero():
    parked = robot("parked", [(3, 0), (2, 0)])  # arrives at (2, 0) at t = 1 and stays
    late = robot("late", [(0, 0), (1, 0), (2, 0), (3, 0), (4, 0)])
    assert any("parked and late" in m for m in pairs([parked, late], [full_speed(parked), full_speed(late, wait=5)]))
    waiting = robot("waiting", [(1, 0), (1, 1)])  # sits on (1, 0) until t = 10
    runner = robot("runner", [(0, 0), (1, 0), (2, 0)])
    assert pairs([waiting, runner], [full_speed(waiting, wait=10), full_speed(runner)])
    assert pairs([waiting, runner], [full_speed(waiting), full_speed(runner, wait=2)]) == []


def test_following_one_cell_behind_is_fine_and_fixed_trajectories_have_no_body():
    lead, follow = robot("lead", [(1, 0), (2, 0), (3, 0)]), robot("follow", [(0, 0), (1, 0), (2, 0)])
    assert pairs([lead, follow], [full_speed(lead), full_speed(follow)]) == []
    lane = Robot("lane", 2.0, 1.0, ())
    assert pairs([lead, lane], [full_speed(lead), Policy(((0, 0), (2, 2)))]) == []


def _sampled_positions(r: Robot, policy: Policy, times: np.ndarray) -> np.ndarray:
    """Centre positions by plain interpolation: policy -> arc length -> path (written apart)."""
    t, s = np.array(policy.breakpoints, float).T
    arc = np.interp(times, t, s)
    cells = np.array(r.path, float)
    steps = np.r_[0.0, np.cumsum(np.hypot(*np.diff(cells, axis=0).T))] if len(cells) > 1 else np.zeros(1)
    if len(cells) == 1:
        return np.repeat(cells, len(times), axis=0)
    return np.stack([np.interp(arc, steps, cells[:, 0]), np.interp(arc, steps, cells[:, 1])], axis=1)


@pytest.mark.parametrize("seed", range(6))
def test_exact_distances_agree_with_dense_sampling(seed):
    rng = np.random.default_rng(seed)
    grid = empty_grid(6, 6)
    robots, policies = [], []
    for k in range(6):
        cell = tuple(int(v) for v in rng.integers(0, 6, 2))
        path = [cell]
        for _ in range(int(rng.integers(0, 6))):
            moves = [(path[-1][0] + dx, path[-1][1] + dy) for dx, dy in grid.moves()]
            moves = [m for m in moves if grid.inside(m)]
            path.append(moves[int(rng.integers(len(moves)))])
        r = robot(f"r{k}", path, speed=float(rng.choice([0.5, 1.0, 2.0])))
        points, t, s = [(0.0, 0.0)], 0.0, 0.0
        while s < r.length:
            if rng.random() < 0.4:
                t += float(rng.uniform(0.1, 2.0))  # a wait
            else:
                step = min(r.length - s, float(rng.uniform(0.2, 2.0)))
                t, s = t + step / r.speed * float(rng.uniform(1.0, 1.5)), s + step
            points.append((t, s))
        robots.append(r)
        policies.append(Policy(tuple(points)))
    horizon = max(p.breakpoints[-1][0] for p in policies) + 1
    dt = 1e-3
    times = np.arange(0, horizon, dt)
    where = [_sampled_positions(r, p, times) for r, p in zip(robots, policies)]
    found = {tuple(m.split(" collide")[0].split()[1::2]) for m in pairs(robots, policies)}
    decided = 0
    for i in range(len(robots)):
        for j in range(i + 1, len(robots)):
            sampled = float(np.hypot(*(where[i] - where[j]).T).min())
            drift = (robots[i].speed + robots[j].speed) * dt  # how far the true minimum can hide
            if sampled < 2 * R - 1e-6:
                assert (robots[i].name, robots[j].name) in found, (i, j, sampled)
                decided += 1
            elif sampled - drift > 2 * R + 1e-6:
                assert (robots[i].name, robots[j].name) not in found, (i, j, sampled)
                decided += 1
    assert decided >= 12  # of the 15 pairs, nearly all are clear-cut
