"""Discrete MAPF (LaCAM + PIBT, LNS): every solution goes through a conflict checker written here."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from attnplan.errors import InfeasibleError, InputError, NoPlanFoundError
from attnplan.mapf.discrete import DiscreteSolution, solve_discrete
from attnplan.workspace.astar import shortest_path
from attnplan.workspace.grid import Grid, empty_grid, with_rectangles
from attnplan.workspace.movingai import load_map
from attnplan.workspace.scen import parse_scen

MAPS = Path(__file__).resolve().parents[3] / "shared" / "maps"


def conflicts(grid: Grid, starts, goals, solution: DiscreteSolution) -> list[str]:
    """Everything wrong with a solution, checked from the paths alone (no solver code)."""
    problems = []
    paths = solution.paths
    if len(paths) != len(starts):
        return [f"{len(paths)} paths for {len(starts)} robots"]
    if not paths:
        return []
    steps = len(paths[0]) - 1
    if any(len(p) != steps + 1 for p in paths):
        problems.append("paths of different lengths")
        return problems
    if steps != solution.makespan_steps:
        problems.append(f"paths have {steps} steps, makespan says {solution.makespan_steps}")
    arrivals = []
    for r, (path, start, goal) in enumerate(zip(paths, starts, goals)):
        if tuple(path[0]) != tuple(start):
            problems.append(f"robot {r} starts at {path[0]}, not {start}")
        if tuple(path[-1]) != tuple(goal):
            problems.append(f"robot {r} ends at {path[-1]}, not {goal}")
        for t in range(steps):
            a, b = path[t], path[t + 1]
            if a != b and not grid.step_allowed(a, b):
                problems.append(f"robot {r}: illegal move {a} -> {b} at step {t}")
        arrival = max([t + 1 for t in range(steps + 1) if path[t] != tuple(goal)], default=0)
        arrivals.append(arrival)
        if any(path[t] != tuple(goal) for t in range(arrival, steps + 1)):
            problems.append(f"robot {r} leaves its goal after arriving")
    if steps != max(arrivals):
        problems.append(f"{steps} steps but the last robot arrives after {max(arrivals)}")
    if sum(arrivals) != solution.sum_of_costs:
        problems.append(f"sum of costs {solution.sum_of_costs}, recomputed {sum(arrivals)}")
    for t in range(steps + 1):
        where: dict = {}
        for r, path in enumerate(paths):
            if path[t] in where:
                problems.append(f"robots {where[path[t]]} and {r} both in {path[t]} at step {t}")
            where[path[t]] = r
    for t in range(steps):
        moves = {}
        for r, path in enumerate(paths):
            if path[t] != path[t + 1]:
                moves[(path[t], path[t + 1])] = r
        for (a, b), r in moves.items():
            other = moves.get((b, a))
            if other is not None and other > r:
                problems.append(f"robots {r} and {other} swap {a} <-> {b} at step {t}")
            if a[0] != b[0] and a[1] != b[1]:
                # the other diagonal of the same 2x2 block, in either direction
                for c, d in (((b[0], a[1]), (a[0], b[1])), ((a[0], b[1]), (b[0], a[1]))):
                    other = moves.get((c, d))
                    if other is not None and other > r:
                        problems.append(f"robots {r} and {other} cross diagonals in step {t}")
        # Rotations: robots moving into each other's cells in a cycle (a plan graph cannot time them).
        at = {path[t]: r for r, path in enumerate(paths)}
        follows = {r: at[b] for (a, b), r in moves.items() if b in at and at[b] != r}
        for first in follows:
            seen, r = {first}, follows[first]
            while r in follows and r not in seen:
                seen.add(r)
                r = follows[r]
            if r == first:
                problems.append(f"robots {sorted(seen)} rotate into each other's cells at step {t}")
                break
    return problems


def assert_valid(grid, starts, goals, solution):
    found = conflicts(grid, starts, goals, solution)
    assert not found, found[:5]


def corridor(pocket: bool) -> Grid:
    """A corridor of 7 cells (row 0) with, optionally, one side pocket below its middle."""
    grid = with_rectangles(empty_grid(7, 2, 4), obstacles=[(0, 1, 6, 1)])
    if pocket:
        blocked = grid.blocked.copy()
        blocked[1, 3] = False
        grid = Grid(7, 2, blocked, grid.dangerous, 4)
    return grid


# ---------------------------------------------------------------------------------------------
# the checker itself


def test_checker_catches_each_kind_of_conflict():
    grid = empty_grid(2, 2, 8)
    starts, goals = [(0, 0), (1, 0)], [(1, 1), (0, 1)]
    crossing = DiscreteSolution((((0, 0), (1, 1)), ((1, 0), (0, 1))), 1, 2, "hand")
    assert any("cross" in p for p in conflicts(grid, starts, goals, crossing))
    swap = DiscreteSolution((((0, 0), (1, 0)), ((1, 0), (0, 0))), 1, 2, "hand")
    assert any("swap" in p for p in conflicts(grid, [(0, 0), (1, 0)], [(1, 0), (0, 0)], swap))
    vertex = DiscreteSolution((((0, 0), (1, 0), (1, 1)), ((1, 1), (1, 0), (0, 1))), 2, 4, "hand")
    assert any("both in" in p for p in conflicts(grid, [(0, 0), (1, 1)], [(1, 1), (0, 1)], vertex))
    jump = DiscreteSolution((((0, 0), (1, 1)),), 1, 1, "hand")
    assert any("illegal" in p for p in conflicts(empty_grid(2, 2, 4), [(0, 0)], [(1, 1)], jump))
    following = DiscreteSolution((((0, 0), (1, 0)), ((1, 0), (1, 1))), 1, 2, "hand")
    assert conflicts(grid, [(0, 0), (1, 0)], [(1, 0), (1, 1)], following) == []
    ring = [(0, 0), (1, 0), (1, 1)]
    rotation = DiscreteSolution(tuple((c, ring[(k + 1) % 3]) for k, c in enumerate(ring)), 1, 3, "hand")
    assert any("rotate" in p for p in conflicts(grid, ring, ring[1:] + ring[:1], rotation))


# ---------------------------------------------------------------------------------------------
# hand-checkable instances


def test_corridor_swap_uses_the_side_pocket():
    grid = corridor(pocket=True)
    starts, goals = [(0, 0), (6, 0)], [(6, 0), (0, 0)]
    solution = solve_discrete(grid, starts, goals, time_limit=10.0)
    assert_valid(grid, starts, goals, solution)
    # one robot must step into the pocket and out again: 6 + 2 steps, and 8 suffice
    assert solution.makespan_steps == 8
    assert any((3, 1) in path for path in solution.paths)


@pytest.mark.parametrize("improve", [False, True])
def test_trading_places_in_a_dead_end(improve):
    # a dead end (1, 1)-(1, 2) off a 3-cell row; the robot inside wants the middle, the one in
    # the middle wants inside: both must come out, one steps aside, 5 steps at best
    grid = with_rectangles(empty_grid(3, 3, 8), obstacles=[(0, 1, 0, 2), (2, 1, 2, 2)])
    starts, goals = [(1, 2), (1, 1)], [(1, 1), (1, 2)]
    solution = solve_discrete(grid, starts, goals, time_limit=10.0, improve=improve)
    assert_valid(grid, starts, goals, solution)
    if improve:
        assert solution.makespan_steps == 5


def test_corridor_swap_without_a_pocket_is_infeasible():
    with pytest.raises(InfeasibleError):
        solve_discrete(corridor(pocket=False), [(0, 0), (6, 0)], [(6, 0), (0, 0)], time_limit=10.0)


@pytest.mark.parametrize("connectivity", [4, 8])
@pytest.mark.parametrize("robots", [3, 4])
def test_following_into_a_hole_takes_one_step_and_a_full_rotation_is_impossible(connectivity, robots):
    grid = empty_grid(2, 2, connectivity)
    ring = [(0, 0), (1, 0), (1, 1), (0, 1)]
    starts, goals = ring[:robots], (ring[1:] + ring[:1])[:robots]
    if robots == 4:
        # Four robots turning around a full block would rotate into each other's cells, which
        # no timing of the plan graph can keep: there is no plan.
        with pytest.raises((InfeasibleError, NoPlanFoundError)):
            solve_discrete(grid, starts, goals, time_limit=5.0)
        return
    goals = ring[1:4]  # three robots and a hole: each moves into the cell ahead, the last into the hole
    solution = solve_discrete(grid, starts, goals, time_limit=10.0)
    assert_valid(grid, starts, goals, solution)
    assert solution.makespan_steps == 1  # everyone follows the robot ahead, the chain ends in the hole
    assert solution.sum_of_costs == robots


def test_crossing_diagonals_are_refused():
    grid = empty_grid(2, 2, 8)
    starts, goals = [(0, 0), (1, 0)], [(1, 1), (0, 1)]
    solution = solve_discrete(grid, starts, goals, time_limit=10.0)
    assert_valid(grid, starts, goals, solution)
    assert solution.makespan_steps == 2


@pytest.mark.parametrize("connectivity", [4, 8])
def test_crowded_room(connectivity):
    rng = np.random.default_rng(5)
    grid = empty_grid(8, 8, connectivity)
    cells = [(x, y) for y in range(8) for x in range(8)]
    picks = rng.permutation(len(cells))
    starts = [cells[k] for k in picks[:40]]
    goals = [cells[k] for k in rng.permutation(picks[:48])[:40]]
    solution = solve_discrete(grid, starts, goals, time_limit=5.0, patience=300)
    assert_valid(grid, starts, goals, solution)
    assert solution.makespan_steps >= solution.stats["bound_makespan"]
    assert solution.sum_of_costs <= solution.stats["lacam_sum_of_costs"]  # improvement never hurts


def test_robot_already_at_its_goal_and_no_robots():
    grid = empty_grid(3, 3, 8)
    solution = solve_discrete(grid, [(1, 1)], [(1, 1)])
    assert solution.paths == (((1, 1),),) and solution.makespan_steps == 0 and solution.sum_of_costs == 0
    empty = solve_discrete(grid, [], [])
    assert empty.paths == () and empty.makespan_steps == 0


def test_same_seed_same_paths_without_improvement():
    grid = empty_grid(8, 8, 8)
    rng = np.random.default_rng(2)
    cells = [(x, y) for y in range(8) for x in range(8)]
    starts = [cells[k] for k in rng.permutation(64)[:30]]
    goals = [cells[k] for k in rng.permutation(64)[:30]]
    a = solve_discrete(grid, starts, goals, improve=False, seed=3)
    b = solve_discrete(grid, starts, goals, improve=False, seed=3)
    assert a.paths == b.paths and a.solver == "lacam"
    assert_valid(grid, starts, goals, a)


# ---------------------------------------------------------------------------------------------
# random instances: success rate over seeds


def random_instance(seed: int, connectivity: int, size: int = 12, robots: int = 24):
    rng = np.random.default_rng(seed)
    blocked = rng.random((size, size)) < 0.2
    grid = Grid(size, size, blocked, np.zeros_like(blocked), connectivity)
    free = [(int(x), int(y)) for y, x in np.argwhere(~blocked)]
    order = rng.permutation(len(free))
    starts = [free[k] for k in order[:robots]]
    goals = [free[k] for k in rng.permutation(order)[:robots]]
    pairs = [(s, g) for s, g in zip(starts, goals) if shortest_path(grid, s, g) is not None]
    return grid, [s for s, _ in pairs], [g for _, g in pairs]


@pytest.mark.slow
@pytest.mark.parametrize("connectivity", [4, 8])
@pytest.mark.parametrize("size, robots, rate", [(12, 24, 0.95), (8, 30, 0.9)])
def test_random_small_maps_success_rate(connectivity, size, robots, rate):
    # 8x8 with 30 robots is dense (about 60% of the free cells); an instance there may also
    # have no solution at all, which LaCAM cannot prove in the time given
    solved = tried = 0
    for seed in range(25):
        grid, starts, goals = random_instance(seed, connectivity, size, robots)
        tried += 1
        try:
            solution = solve_discrete(grid, starts, goals, time_limit=1.5, seed=seed, patience=100)
        except (NoPlanFoundError, InfeasibleError):
            continue
        assert_valid(grid, starts, goals, solution)
        assert solution.makespan_steps <= solution.stats["lacam_makespan"]
        solved += 1
    assert solved >= rate * tried


# ---------------------------------------------------------------------------------------------
# errors


def test_shared_start_or_goal_is_an_input_error():
    grid = empty_grid(4, 4, 8)
    with pytest.raises(InputError, match="share the start"):
        solve_discrete(grid, [(0, 0), (0, 0)], [(1, 1), (2, 2)])
    with pytest.raises(InputError, match="share the goal"):
        solve_discrete(grid, [(0, 0), (1, 0)], [(2, 2), (2, 2)])
    with pytest.raises(InputError, match="outside"):
        solve_discrete(grid, [(0, 0)], [(4, 0)])
    with pytest.raises(InputError, match="blocked"):
        solve_discrete(with_rectangles(grid, obstacles=[(3, 3, 3, 3)]), [(0, 0)], [(3, 3)])
    with pytest.raises(InputError, match="goals"):
        solve_discrete(grid, [(0, 0)], [])


def test_unreachable_goal_is_infeasible():
    grid = with_rectangles(empty_grid(5, 5, 8), obstacles=[(2, 0, 2, 4)])
    with pytest.raises(InfeasibleError, match="robot 1"):
        solve_discrete(grid, [(0, 0), (0, 1)], [(1, 1), (4, 4)])


def test_no_time_is_no_plan_found():
    grid, starts, goals = random_instance(1, 8)
    with pytest.raises(NoPlanFoundError):
        solve_discrete(grid, starts, goals, time_limit=0.0)


# ---------------------------------------------------------------------------------------------
# the shared benchmark maps (skipped when ../shared/maps is absent)


def scen_rows(name: str, scen: int, count: int):
    rows = parse_scen((MAPS / "scen" / f"{name}-random-{scen}.scen").read_text())[:count]
    return [r.start for r in rows], [r.goal for r in rows]


@pytest.mark.skipif(not (MAPS / "scen" / "random-32-32-20-random-1.scen").exists(), reason="../shared/maps is not beside the project")
@pytest.mark.parametrize("connectivity", [4, 8])
def test_random_32_32_20_hundred_robots(connectivity):
    grid = load_map(MAPS / "random-32-32-20.map", connectivity)
    starts, goals = scen_rows("random-32-32-20", 1, 100)
    solution = solve_discrete(grid, starts, goals, time_limit=4.0, patience=300)
    assert_valid(grid, starts, goals, solution)
    assert solution.makespan_steps >= solution.stats["bound_makespan"]


def operator_load(grid: Grid, solution: DiscreteSolution) -> list[int]:
    """Robots needing an operator during each step, counted along each robot's route with
    the rule of mapf.fixed (a move touching danger; a wait in danger before the route's last
    cell, at its start too), independently of the solver's own vertex-level count."""
    from attnplan.mapf.fixed import needs_operator

    load = [0] * solution.makespan_steps
    for path in solution.paths:
        route, index = [path[0]], [0]
        for a, b in zip(path, path[1:]):
            if b != a:
                route.append(b)
            index.append(len(route) - 1)
        last = max((t for t in range(len(path)) if path[t] != path[-1]), default=-1) + 1  # final arrival
        danger = [bool(grid.is_dangerous(c)) for c in route]
        for t in range(min(last, solution.makespan_steps)):
            load[t] += needs_operator(danger, index[t], index[t + 1])
    return load


@pytest.mark.parametrize("operators", [1, 2])
def test_operators_cap_the_robots_in_danger_at_each_step(operators):
    rng = np.random.default_rng(7)
    grid = with_rectangles(empty_grid(14, 14), obstacles=[[4, 4, 5, 9]], dangerous=[[6, 2, 9, 11]])
    free = [(x, y) for x in range(14) for y in range(14) if not grid.is_blocked((x, y))]
    # Starts outside the danger: a robot parked in it needs an operator from the first step
    # on, and more of them than operators could never be attended.
    safe = [c for c in free if not grid.is_dangerous(c)]
    starts = [safe[k] for k in rng.permutation(len(safe))[:20]]
    rest = [c for c in free if c not in starts]
    goals = [rest[k] for k in rng.permutation(len(rest))[:20]]
    unattended = solve_discrete(grid, starts, goals, time_limit=5.0, seed=1, improve=False)
    assert max(operator_load(grid, unattended)) > operators  # the instance needs the repair
    solution = solve_discrete(grid, starts, goals, time_limit=10.0, seed=1, operators=operators)
    assert_valid(grid, starts, goals, solution)
    assert solution.stats["attended"] and max(operator_load(grid, solution)) <= operators


def dense_with_danger(seed: int, robots: int = 60):
    """A 12x12 map at 42% robots, two dangerous rectangles, no start in danger (a robot parked
    there would be watched from t = 0)."""
    rng = np.random.default_rng(seed)
    grid = with_rectangles(empty_grid(12, 12), obstacles=[[3, 3, 3, 7], [8, 5, 9, 5]], dangerous=[[5, 2, 7, 4], [5, 8, 6, 10]])
    free = [(x, y) for x in range(12) for y in range(12) if not grid.is_blocked((x, y))]
    safe = [c for c in free if not grid.is_dangerous(c)]
    starts = [safe[k] for k in rng.permutation(len(safe))[:robots]]
    goals = [free[k] for k in rng.permutation(len(free))[:robots]]
    return grid, starts, goals


@pytest.mark.parametrize("seed", range(3))
def test_attended_pibt_plans_a_dense_map_within_the_operators(seed, monkeypatch):
    # With the repair of the operator-blind plan switched off, the operators are kept by
    # attended PIBT (mapf/gated.py: operators as tokens, fences), repaired where it stalled.
    import attnplan.mapf.discrete as discrete

    monkeypatch.setattr(discrete, "REPAIR_ITERATIONS", 0)
    grid, starts, goals = dense_with_danger(seed)
    unattended = solve_discrete(grid, starts, goals, time_limit=5.0, seed=1, improve=False)
    assert max(operator_load(grid, unattended)) > 1  # the instance needs attending
    solution = solve_discrete(grid, starts, goals, time_limit=10.0, seed=1, operators=1, budget=200)
    assert_valid(grid, starts, goals, solution)
    assert solution.stats["attend_method"].startswith("gated")
    assert solution.stats["attended"] and max(operator_load(grid, solution)) <= 1


def test_attended_pibt_alone_never_lets_a_robot_without_an_operator_into_danger():
    from attnplan.mapf.gated import attended_pibt
    from attnplan.mapf.graph import grid_graph

    grid, starts, goals = dense_with_danger(0)
    graph = grid_graph(grid)
    s = np.array([graph.vertex(c) for c in starts], np.int32)
    g = np.array([graph.vertex(c) for c in goals], np.int32)
    danger = grid.dangerous[graph.ys, graph.xs].astype(np.bool_)
    for seed in range(4):
        configs = attended_pibt(graph, s, g, danger, 1, 2000, np.random.default_rng(seed))
        assert configs is not None
        paths = tuple(tuple((int(graph.xs[v]), int(graph.ys[v])) for v in configs[:, r]) for r in range(len(starts)))
        arrivals = [max([t + 1 for t in range(len(p)) if p[t] != tuple(goal)], default=0) for p, goal in zip(paths, goals)]
        solution = DiscreteSolution(paths, len(configs) - 1, sum(arrivals), "gated")
        assert_valid(grid, starts, goals, solution)
        # It never stalls here (past gated.STALL steps plain PIBT would finish, unfenced).
        assert len(configs) - 1 < 60 and max(operator_load(grid, solution)) <= 1
