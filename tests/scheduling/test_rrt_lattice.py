"""Attention RRT* (a random planner: success rate over seeds) and the lattice search."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import as_reference, assert_valid, problem
from reference import brute_force_makespan

from attnplan import coordination as cs
from attnplan.cli import main
from attnplan.errors import InputError, NoPlanFoundError
from attnplan.instances import random_problem
from attnplan.io import load_problem
from attnplan.planning.planner import solve
from attnplan.scheduling.exact import solve_exact
from attnplan.scheduling.rrt import rrt_star

FIGURE4 = "examples/figure4.yaml"


@pytest.mark.slow
def test_rrt_succeeds_on_most_seeds_and_every_plan_is_valid():
    successes = 0
    for seed in range(12):
        p = random_problem(4, 1, rng=np.random.default_rng([4, 1, seed]))
        try:
            plan = solve(p, "rrt", seed=seed, samples=3000)
        except NoPlanFoundError:
            continue
        successes += 1
        assert_valid(p, plan)
        assert plan.makespan >= plan.lower_bound - 1e-9
        assert plan.stats["samples"] == 3000 and plan.stats["tree_size"] > 1
    assert successes >= 11


def test_rrt_tree_is_monotone_and_costs_add_up():
    p = random_problem(3, 1, rng=np.random.default_rng(3))
    space = cs.coordination_space(p)
    result = rrt_star(space, samples=2000, rng=np.random.default_rng(0))
    tree = result.tree
    for k in range(1, tree.size):
        parent = tree.parents[k]
        assert (tree.nodes[k] >= tree.nodes[parent] - 1e-12).all()
        step = cs.edge_times(space, tree.nodes[parent], tree.nodes[k][None])[0]
        assert tree.costs[k] == pytest.approx(tree.costs[parent] + step)
        assert cs.edges_are_free(space, tree.nodes[parent], tree.nodes[k][None])[0]
    assert result.path is not None and cs.path_is_free(space, result.path)
    assert result.cost == pytest.approx(sum(cs.edge_times(space, a, b[None])[0] for a, b in zip(result.path, result.path[1:])))


def test_rrt_is_reproducible_for_a_seed():
    p = load_problem(FIGURE4)
    a, b = solve(p, "rrt", seed=5, samples=2000), solve(p, "rrt", seed=5, samples=2000)
    assert a.policies == b.policies


@pytest.mark.parametrize("options", [{"metric": "euclidean"}, {"edge_test": "box"}, {"smooth": False}, {"connect": 1}])
def test_rrt_variants_give_valid_plans(options):
    p = load_problem(FIGURE4)
    plan = solve(p, "rrt", seed=1, samples=4000, **options)
    assert_valid(p, plan)


def test_rrt_rejects_switch_times():
    with pytest.raises(InputError, match="switch_time"):
        solve(problem(1, (10, [(2, 4)]), switch_time=1.0), "rrt")


def test_too_small_a_budget_exits_3_with_how_far_it_got(tmp_path, capsys):
    out = tmp_path / "plan.json"
    code = main(["solve", FIGURE4, "--solver", "rrt", "--samples", "1", "--goal-bias", "0", "-o", str(out)])
    assert code == 3
    err = capsys.readouterr().err
    assert "no path to the goal after 1 samples" in err and "of the way" in err
    assert not out.exists()


def test_save_tree_writes_the_tree(tmp_path):
    tree = tmp_path / "tree.json"
    assert main(["solve", FIGURE4, "--solver", "rrt", "--samples", "500", "--save-tree", str(tree), "-q"]) == 0
    data = json.loads(tree.read_text())
    assert data["format"] == "attnplan.tree/1" and data["robots"] == ["r1", "r2", "r3"]
    assert len(data["nodes"]) == len(data["parents"]) == len(data["costs"]) > 1
    assert data["path"][0] == [0.0, 0.0, 0.0] and data["path"][-1] == [60.0, 58.0, 55.0]


def test_solver_specific_options_are_checked(capsys):
    assert main(["solve", FIGURE4, "--solver", "exact", "--samples", "10"]) == 2
    assert "--samples applies to the rrt solver only, not exact" in capsys.readouterr().err


@pytest.mark.parametrize("seed", range(8))
def test_lattice_equals_exact_on_small_integer_instances(seed):
    rng = np.random.default_rng(seed)
    p = random_problem(int(rng.integers(2, 4)), 1, rng=rng, length=(6, 16), segment_length=(1, 5), decimals=0)
    lattice = solve(p, "lattice")
    exact = solve_exact(p)
    assert_valid(p, lattice)
    assert exact.status == "optimal"
    assert lattice.makespan == pytest.approx(exact.makespan)
    assert lattice.status == "optimal"  # a complete search on a lattice that holds an optimum
    if sum(len(r.critical) for r in p.robots) <= 5:
        assert lattice.makespan == pytest.approx(brute_force_makespan(as_reference(p), 1))


def test_lattice_refuses_huge_lattices():
    with pytest.raises(InputError, match="points at resolution"):
        solve(problem(1, *[(1000, [(1, 2)]) for _ in range(4)]), "lattice")
