"""The temporal plan graph: precedences from discrete paths, and collision-free timings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from attnplan.check import check_collisions
from attnplan.errors import InfeasibleError
from attnplan.mapf.schedule import earliest_departures
from attnplan.mapf.tpg import policy_breakpoints, temporal_plan_graph, tight_lag
from attnplan.model import Policy, Robot
from attnplan.workspace.grid import empty_grid, path_length

R = math.sqrt(2) / 4


def _collisions(graph, speeds, departures):
    robots, policies = [], []
    for r, route in enumerate(graph.routes):
        robots.append(Robot(f"r{r}", path_length(route), speeds[r], (), route))
        policies.append(Policy(policy_breakpoints(route, departures[r], speeds[r])))
    return check_collisions(robots, policies, R)


def test_a_follower_waits_until_the_leader_has_left_each_cell():
    leader = [(1, 0), (2, 0), (3, 0)]
    follower = [(0, 0), (1, 0), (2, 0)]
    graph = temporal_plan_graph([leader, follower])
    assert graph.routes == (tuple(leader), tuple(follower))
    # The follower enters (1, 0) after the leader's first move ends, (2, 0) after its second.
    assert {(p.before, p.before_move, p.after, p.after_move) for p in graph.precedences} == {(0, 0, 1, 0), (0, 1, 1, 1)}
    departures = earliest_departures(graph, [1.0, 1.0])
    assert departures == [[0.0, 1.0], [1.0, 2.0]]


def test_waits_in_the_discrete_paths_are_dropped_and_crossing_orders_kept():
    # r1 crosses the column x = 1 first; r2 waits a step at (1, 2) in the discrete solution.
    r1 = [(0, 1), (1, 1), (2, 1), (2, 1)]
    r2 = [(1, 2), (1, 2), (1, 1), (1, 0)]
    graph = temporal_plan_graph([r1, r2])
    assert graph.routes[1] == ((1, 2), (1, 1), (1, 0)) and graph.steps[1] == (1, 2)
    assert [(p.before, p.after) for p in graph.precedences] == [(0, 1)]
    departures = earliest_departures(graph, [1.0, 1.0])
    assert departures[1][0] == 2.0  # after r1's move out of (1, 1) ends at t = 2
    assert _collisions(graph, [1.0, 1.0], departures) == []


def test_swaps_rotations_and_shared_cells_cannot_be_timed():
    with pytest.raises(InfeasibleError, match="cyclic"):
        temporal_plan_graph([[(0, 0), (1, 0)], [(1, 0), (0, 0)]])
    rotation = [[(0, 0), (1, 0)], [(1, 0), (1, 1)], [(1, 1), (0, 1)], [(0, 1), (0, 0)]]
    with pytest.raises(InfeasibleError, match="cyclic"):
        temporal_plan_graph(rotation)
    with pytest.raises(InfeasibleError, match="at once"):
        temporal_plan_graph([[(0, 0), (1, 0)], [(2, 0), (1, 0)]])
    with pytest.raises(InfeasibleError, match="block"):
        temporal_plan_graph([[(0, 0), (1, 1)], [(1, 0), (0, 1)]])


def _random_walks(rng, size: int, robots: int, steps: int):
    """Conflict-free synchronous paths: robots decide in turn, moving only into cells that are
    empty or whose occupant has already moved out this step (chains, never cycles)."""
    grid = empty_grid(size, size)
    cells = [tuple(int(v) for v in c) for c in rng.permutation([(x, y) for x in range(size) for y in range(size)])[:robots]]
    paths = [[c] for c in cells]
    for _ in range(steps):
        now = {p[-1]: r for r, p in enumerate(paths)}
        claimed, blocks, moved_out = set(), set(), set()
        for r in rng.permutation(robots):
            here = paths[r][-1]
            options = [here]
            for dx, dy in grid.moves():
                nxt = (here[0] + dx, here[1] + dy)
                if not grid.inside(nxt) or nxt in claimed:
                    continue
                if nxt in now and now[nxt] not in moved_out:
                    continue
                if dx and dy and (min(here[0], nxt[0]), min(here[1], nxt[1])) in blocks:
                    continue
                options.append(nxt)
            if here in claimed:  # someone follows into our cell only after we left it
                options.remove(here)
            choice = options[int(rng.integers(len(options)))]
            claimed.add(choice)
            if choice != here:
                moved_out.add(r)
                if choice[0] != here[0] and choice[1] != here[1]:
                    blocks.add((min(here[0], choice[0]), min(here[1], choice[1])))
            paths[r].append(choice)
    return paths


@pytest.mark.parametrize("seed", range(8))
def test_every_timing_of_the_graph_is_collision_free(seed):
    rng = np.random.default_rng(seed)
    paths = _random_walks(rng, 6, 10, 25)
    graph = temporal_plan_graph(paths)
    speeds = [float(v) for v in rng.choice([0.5, 1.0, 2.0], len(paths))]
    delays = [[float(rng.exponential(0.7)) if rng.random() < 0.3 else 0.0 for _ in range(len(route) - 1)] for route in graph.routes]
    assert _collisions(graph, speeds, earliest_departures(graph, speeds)) == []
    assert _collisions(graph, speeds, earliest_departures(graph, speeds, delays=delays)) == []


def test_the_same_paths_timed_without_the_graph_collide():
    """The test above has teeth: ignoring the precedences (each robot on its own discrete
    clock, at its own speed) drives robots through each other."""
    hits = 0
    for seed in range(8):
        rng = np.random.default_rng(seed)
        paths = _random_walks(rng, 6, 10, 25)
        graph = temporal_plan_graph(paths)
        speeds = [float(v) for v in rng.choice([0.5, 1.0, 2.0], len(paths))]
        own_clock = []
        for r, route in enumerate(graph.routes):
            departures, free_at = [], 0.0
            for m, step in enumerate(graph.steps[r]):
                departures.append(max(float(step), free_at))  # the discrete clock, as far as it can
                free_at = departures[-1] + math.dist(route[m], route[m + 1]) / speeds[r]
            own_clock.append(departures)
        hits += bool(_collisions(graph, speeds, own_clock))
    assert hits >= 6


def test_tight_lags_let_a_convoy_drive_as_one_and_keep_a_sharp_turn_apart():
    # Straight behind the leader: no lag. Perpendicular: the discs just touch, no lag.
    assert tight_lag(((1, 0), (2, 0)), 1.0, ((0, 0), (1, 0)), 1.0, R) == 0.0
    assert tight_lag(((1, 0), (1, 1)), 1.0, ((0, 0), (1, 0)), 1.0, R) == 0.0
    # The leader turns back beside the follower (45 degrees): the follower must wait, less
    # than the strict lag (the leader's whole move), and not a moment less than needed.
    lag = tight_lag(((1, 0), (0, 1)), 1.0, ((0, 0), (1, 0)), 1.0, R)
    assert 0.0 < lag < math.sqrt(2)
    robots = [Robot("a", math.sqrt(2), 1.0, (), ((1, 0), (0, 1))), Robot("b", 1.0, 1.0, (), ((0, 0), (1, 0)))]
    def hits(start):
        return check_collisions(robots, [Policy(policy_breakpoints(r.path, [d], 1.0)) for r, d in zip(robots, (0.0, start))], R)
    assert hits(lag) == [] and hits(lag * 0.99) != []
    # A faster follower must wait longer behind a straight leader.
    assert tight_lag(((1, 0), (2, 0)), 1.0, ((0, 0), (1, 0)), 4.0, R) > 0.0
    leader = [(1, 0), (2, 0), (3, 0), (4, 0)]
    graph = temporal_plan_graph([leader, [(0, 0), (1, 0), (2, 0), (3, 0)]])
    assert earliest_departures(graph, [1.0, 1.0], radius=R) == [[0.0, 1.0, 2.0], [0.0, 1.0, 2.0]]


@pytest.mark.parametrize("seed", range(8))
def test_every_delayed_timing_with_tight_lags_is_collision_free(seed):
    rng = np.random.default_rng(100 + seed)
    paths = _random_walks(rng, 6, 12, 25)
    graph = temporal_plan_graph(paths)
    speeds = [float(v) for v in rng.choice([0.5, 1.0, 2.0], len(paths))]
    delays = [[float(rng.exponential(0.7)) if rng.random() < 0.3 else 0.0 for _ in range(len(route) - 1)] for route in graph.routes]
    tight = earliest_departures(graph, speeds, radius=R)
    assert _collisions(graph, speeds, tight) == []
    assert _collisions(graph, speeds, earliest_departures(graph, speeds, delays=delays, radius=R)) == []
    strict = earliest_departures(graph, speeds)
    assert max(d[-1] for d in tight if d) <= max(d[-1] for d in strict if d) + 1e-9
