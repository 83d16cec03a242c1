"""Greedy and exact schedulers on hand-checked instances; every plan goes through the checker."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import as_reference, assert_valid, problem
from reference import brute_force_makespan

from attnplan.scheduling.bounds import best_lower_bound, problem_lower_bound
from attnplan.errors import InfeasibleError
from attnplan.instances import random_problem
from attnplan.io import load_problem
from attnplan.model import Problem, Robot
from attnplan.planning.planner import SOLVERS, solve
from attnplan.scheduling.exact import solve_exact
from attnplan.scheduling.greedy import _static_rules, dispatch, justify, solve_greedy
from attnplan.scheduling.jobs import job_chains
from attnplan.scheduling.plans import plan_from_starts

EXAMPLES = Path(__file__).parents[2] / "examples"

# (problem, optimal makespan), each worked out by hand.
HAND = {
    # Both reach [2, 4] at t = 2; one waits 2 s at the boundary: 12.
    "two robots one segment": (problem(1, (10, [(2, 4)]), (10, [(2, 4)])), 12.0),
    # Enough operators: everybody at full speed.
    "operators for all": (problem(2, (10, [(2, 4)]), (12, [(2, 4)])), 12.0),
    # Three identical robots, two operators: the third waits 2 s: 12.
    "three robots two operators": (problem(2, (10, [(2, 4)]), (10, [(2, 4)]), (10, [(2, 4)])), 12.0),
    # r1 at speed 2 reaches [4, 8] at t = 2 and needs 2 s in it, then 1 s to its goal; r2 at
    # speed 1 is inside [0, 4] from t = 0 to 4. r2 first: r1 waits until 4 and ends at 7
    # (r1 first would hold r2 back until 4 and end at 10).
    "speeds": (problem(1, (10, 2.0, [(4, 8)]), (6, 1.0, [(0, 4)])), 7.0),
    # Switch time 2 between the two robots' stays [0, 5]: 5 + 2 + 5 = 12.
    "switch time": (problem(1, (5, [(0, 5)]), (5, [(0, 5)]), switch_time=2.0), 12.0),
    # The same operator may stay with one robot across its two segments without switching.
    "switch same robot": (problem(1, (10, [(1, 2), (3, 4)]), switch_time=5.0), 10.0),
    # A long tail should go first: r2 (tail 20) before r1 (tail 0): r2 0..2, r1 2..4 -> 4 vs 22.
    "longest tail first": (problem(1, (2, [(0, 2)]), (22, [(0, 2)])), 22.0),
    # The example shipped for `make demo` (paper's Figure 4 shape): 69 without re-planning.
    "figure 4": (load_problem(EXAMPLES / "figure4.yaml"), 69.0),
}


@pytest.mark.parametrize("case", sorted(HAND))
@pytest.mark.parametrize("solver", ["exact", "auto"])
def test_exact_finds_the_hand_checked_optimum(case, solver):
    p, optimum = HAND[case]
    plan = solve(p, solver, time_limit=10)
    assert_valid(p, plan)
    assert plan.makespan == pytest.approx(optimum)
    assert plan.status == "optimal"
    assert plan.lower_bound == pytest.approx(optimum)


@pytest.mark.parametrize("case", sorted(HAND))
def test_greedy_is_valid_and_no_better_than_the_optimum(case):
    p, optimum = HAND[case]
    plan = solve(p, "greedy")
    assert_valid(p, plan)
    assert plan.makespan >= optimum - 1e-9
    assert plan.lower_bound <= optimum + 1e-9


@pytest.mark.parametrize("case", sorted(HAND))
def test_brute_force_reference_agrees_with_the_hand_optimum(case):
    p, optimum = HAND[case]
    assert brute_force_makespan(as_reference(p), p.operators, p.switch_time) == pytest.approx(optimum)


def test_greedy_proves_optimality_when_it_meets_the_bound():
    p, _ = HAND["two robots one segment"]
    plan = solve_greedy(p)
    assert plan.status == "optimal" and plan.makespan == 12.0


@pytest.mark.parametrize("solver", sorted(SOLVERS))
def test_zero_operators_with_critical_segments_is_infeasible(solver):
    with pytest.raises(InfeasibleError, match="0 operators"):
        SOLVERS[solver](problem(0, (10, [(2, 4)])))


def test_three_decimal_data_are_solved_exactly():
    p = problem(1, (10.125, [(2.001, 4.002)]), (10.0, [(2.0, 4.5)]))
    exact = solve_exact(p)
    assert_valid(p, exact)
    assert exact.status == "optimal"
    assert exact.stats["rounding_dilation"] == 0.0
    assert exact.makespan == pytest.approx(brute_force_makespan(as_reference(p), 1))


def test_irrational_times_round_up_and_stay_valid():
    # Speeds like 0.7 give times that are no whole number of milliseconds: the rounded
    # model must still yield a valid plan, and the reported bound must stay below the optimum.
    p = problem(1, (10, 0.7, [(1, 2.5)]), (9, 0.3, [(0.5, 1.1)]), (7, 1.3, [(1.2, 3.3)]))
    optimum = brute_force_makespan(as_reference(p), 1)
    plan = solve_exact(p)
    assert_valid(p, plan)
    assert plan.lower_bound <= optimum + 1e-9
    assert plan.makespan == pytest.approx(optimum, rel=1e-3)


def test_exact_is_reproducible_for_a_seed():
    p = load_problem(EXAMPLES / "figure4.yaml")
    a, b = solve_exact(p, seed=7), solve_exact(p, seed=7)
    assert a.policies == b.policies and a.attention == b.attention


def test_exact_with_switch_time_uses_named_operators():
    # Two operators and a switch time of 1: the third robot must take an operator who has
    # finished with another robot at least 1 s earlier.
    p = problem(2, (10, [(2, 4)]), (10, [(2, 4)]), (10, [(2, 4)]), switch_time=1.0)
    plan = solve_exact(p)
    assert_valid(p, plan)
    assert plan.makespan == pytest.approx(13.0) and plan.status == "optimal"


@pytest.mark.slow
def test_greedy_handles_20000_robots():
    robots = tuple(
        Robot(f"r{i}", 50.0 + i % 7, 1.0, ((10.0 + i % 5, 14.0 + i % 5), (30.0, 31.0 + i % 3)) if i % 4 else ())
        for i in range(20_000)
    )
    p = Problem(400, robots)
    plan = solve(p, "greedy", passes=1)
    assert plan.makespan >= plan.lower_bound > 0
    assert plan.makespan >= 56.0  # the longest robot, 50 + 6, at speed 1
    assert len(plan.attention) == 2 * 15_000  # every robot but each fourth has two segments
    # Each stay is supervised exactly as long as its segment takes: 4 s, then 1 + i % 3 s.
    assert sum(a.end - a.start for a in plan.attention) == pytest.approx(sum(4 + 1 + i % 3 for i in range(20_000) if i % 4))


def test_bound_rounds_up_to_the_time_quantum():
    # Three robots inside [0, 1] at once, two operators: the resource bound is 1.5, but with
    # whole-second data the optimum is a whole number: 2.
    p = problem(2, (1, [(0, 1)]), (1, [(0, 1)]), (1, [(0, 1)]))
    assert best_lower_bound(job_chains(p)).value == pytest.approx(1.5)
    assert problem_lower_bound(p).value == pytest.approx(2.0)
    plan = solve_greedy(p)
    assert plan.status == "optimal" and plan.makespan == 2.0


def test_justify_never_worsens_a_dispatch():
    for seed in range(5):
        p = random_problem(40, 3, rng=np.random.default_rng(seed))
        chains = job_chains(p)
        first = dispatch(chains, _static_rules(chains)["first-come"])
        better = justify(chains, first)
        assert better.makespan <= first.makespan
        operators = [o for row in better.operators for o in row]
        plan = plan_from_starts(p, better.starts, operator_of_stay=operators, lower_bound=0.0, status="feasible", solver="test")
        assert_valid(p, plan)


def test_exact_survives_a_warm_start_that_meets_the_bound():
    """CP-SAT 9.15's presolve raised IndexError on a model whose makespan domain is fixed
    (the greedy warm start already meets the bound); the solver now skips CP-SAT then."""
    # Four robots, each critical on [0, 1] and [2, 3] of a 4-long lane, one operator: the
    # eight 1 s stays run back to back (robot i's second stay fits 1 s after its first) and
    # the last robot drives 1 s more: 9, which is also the load bound 8 + 1.
    p = problem(1, *[(4, [(0, 1), (2, 3)])] * 4)
    plan = solve_exact(p, time_limit=5)
    assert_valid(p, plan)
    assert plan.makespan == pytest.approx(9.0) and plan.status == "optimal"


def test_the_switch_bound_counts_switches_and_a_robots_own_gaps():
    from attnplan.scheduling.bounds import resource_bound, switch_bound

    # One operator, four robots with one stay of 2 s after 1 s: it must switch three times.
    robots = tuple(Robot(f"r{k}", 4.0, 1.0, ((1.0, 3.0),)) for k in range(4))
    p = Problem(1, robots, 3.0)
    optimum = brute_force_makespan(as_reference(p), 1, 3.0)
    assert optimum == pytest.approx(1 + 4 * 2 + 3 * 3 + 1)
    assert switch_bound(job_chains(p)).value == pytest.approx(optimum)
    assert resource_bound(job_chains(p)).value < optimum - 8
    best = best_lower_bound(job_chains(p))
    assert best.value == pytest.approx(optimum) and "switch" in best.name
    # A robot's own next stay 0.5 s on costs only that wait, not the switch time.
    p = Problem(1, (Robot("a", 10.0, 1.0, ((1.0, 3.0), (3.5, 5.5))), Robot("b", 10.0, 1.0, ((1.0, 3.0),))), 3.0)
    bound = switch_bound(job_chains(p)).value
    assert bound == pytest.approx(1 + (6 + 0.5 + 3.0) / 1 + 4.5)  # its gap 0.5, and one switch to b
    assert bound <= brute_force_makespan(as_reference(p), 1, 3.0) + 1e-9


def test_rational_data_are_scaled_exactly_and_proven_optimal():
    from attnplan.scheduling.jobs import choose_scale, scale_chains

    # Speeds 0.3 and 0.7: 3 / 0.3 and 3.7 / 0.7 are whole at no power of ten, but at 210.
    robots = (Robot("a", 10.0, 0.3, ((1.0, 4.0), (5.0, 7.1))), Robot("b", 9.1, 0.7, ((1.3, 5.0),)), Robot("c", 8.0, 0.7, ((0.1, 4.2),)))
    p = Problem(1, robots, 0.0)
    chains = job_chains(p)
    scaled = scale_chains(chains, choose_scale(chains))
    assert scaled.dilation == 0.0 and choose_scale(chains) % 21 == 0
    plan = solve_exact(p, time_limit=10)
    assert_valid(p, plan)
    assert plan.status == "optimal"
    assert plan.makespan == pytest.approx(brute_force_makespan(as_reference(p), 1))
    # sqrt 2 is no ratio of small integers: milliseconds, and a dilated proof.
    chains = job_chains(Problem(1, (Robot("d", 2**0.5 * 3, 1.0, ((0.0, 2**0.5),)),), 0.0))
    assert choose_scale(chains) == 1000.0


def test_balanced_missions_load_the_operators_like_the_longest_robot():
    from attnplan.instances import balanced_problem

    p = balanced_problem(40, rng=np.random.default_rng(3), speeds=True)
    critical = sum(r.critical_time for r in p.robots)
    longest = max(r.length / r.speed for r in p.robots)
    assert p.operators == round(critical / longest)
    for r in p.robots:
        assert 90 <= r.length <= 110 and 0.5 <= r.speed <= 2.0 and round(r.speed, 2) == r.speed
        assert r.critical and r.critical[-1][1] <= r.length
        assert all(3.0 <= f - s <= 12.0 + 1e-9 for s, f in r.critical)


@pytest.mark.parametrize("seed", range(12))
def test_the_destructive_bound_never_passes_the_optimum(seed):
    from attnplan.scheduling.bounds import ceil_bound
    from attnplan.scheduling.exact import destructive_bound
    from attnplan.scheduling.jobs import scale_chains

    rng = np.random.default_rng(seed)
    p = random_problem(3, 1, rng=rng, segments=(1, 2), length=(10.0, 20.0), segment_length=(3.0, 8.0), decimals=0, switch_time=float(seed % 2))
    optimum = brute_force_makespan(as_reference(p), 1, p.switch_time)
    chains = scale_chains(job_chains(p), 1.0).chains
    static = ceil_bound(best_lower_bound(chains).value)
    raised, steps = destructive_bound(chains, static, round(optimum) + 5, time_limit=5.0)
    assert raised <= optimum + 1e-9
    assert raised == static + steps


def test_a_refuted_makespan_raises_the_bound_to_the_optimum():
    from attnplan.scheduling.exact import destructive_bound
    from attnplan.scheduling.jobs import scale_chains

    # One operator; stays [3, 7], [0, 5] and [5, 8] of robots 13, 8 and 14 long. The load
    # bounds say 16; the best order needs 18 (found by brute force).
    p = problem(1, (13, [(3, 7)]), (8, [(0, 5)]), (14, [(5, 8)]))
    optimum = brute_force_makespan(as_reference(p), 1)
    chains = scale_chains(job_chains(p), 1.0).chains
    static = int(best_lower_bound(chains).value)
    assert static == 16 and optimum == 18
    raised, _ = destructive_bound(chains, static, int(optimum), time_limit=5.0)
    assert raised == optimum


def test_switch_times_at_scale_are_routed_not_refused():
    from attnplan.instances import balanced_problem

    # 64 robots with a switch time: the per-operator pair model had over 400,000 terms.
    p = balanced_problem(64, rng=np.random.default_rng(5), switch_time=1.5)
    plan = solve_exact(p, time_limit=4, workers=2)
    assert_valid(p, plan)
    greedy = solve_greedy(p, time_limit=1)
    assert plan.lower_bound == pytest.approx(greedy.lower_bound) or plan.lower_bound > greedy.lower_bound
    assert plan.lower_bound <= plan.makespan <= greedy.makespan * 1.01
    assert (plan.makespan - plan.lower_bound) / plan.makespan < 0.03


@pytest.mark.slow
def test_lns_keeps_switch_schedules_valid_and_never_worse(monkeypatch):
    from attnplan.scheduling import exact
    from attnplan.scheduling.greedy import dispatch as run_dispatch
    from attnplan.scheduling.jobs import scale_chains
    from attnplan.scheduling.lns import improve

    p = random_problem(12, 3, rng=np.random.default_rng(8), segments=(2, 4), segment_length=(4.0, 12.0), switch_time=2.0)
    chains = scale_chains(job_chains(p), 10.0).chains
    # A poor start: first come, first served.
    start = run_dispatch(chains, lambda i, j, rem, t: t)
    result = improve(chains, start, time_limit=3.0, seed=1)
    assert result.best.makespan <= start.makespan
    starts = [[s / 10.0 for s in row] for row in result.best.starts]
    plan = plan_from_starts(p, starts, operator_of_stay=[o for row in result.best.operators for o in row], lower_bound=0.0, status="feasible", solver="lns")
    assert_valid(p, plan)
    assert plan.makespan == pytest.approx(result.best.makespan / 10.0)
    # solve_exact takes this road when the routing model would be too big.
    monkeypatch.setattr(exact, "MAX_ROUTE_ARCS", 0)
    plan = solve_exact(p, time_limit=3)
    assert_valid(p, plan)
    assert "LNS" in plan.stats["cp_sat_status"]


def test_the_preemptive_bound_sees_idle_operators_the_window_bounds_miss():
    from attnplan.scheduling.bounds import lower_bounds, preemptive_bound
    from attnplan.scheduling.jobs import scale_chains

    # Two operators; stays [4, 12], [4, 7], [1, 6], [1, 7] of robots 14, 15, 14, 9 long.
    # The load and window bounds say 15; fitting the stays into their windows even in
    # pieces needs 16, which is the optimum (brute force).
    p = problem(2, (14, [(4, 12)]), (15, [(4, 7)]), (14, [(1, 6)]), (9, [(1, 7)]))
    chains = scale_chains(job_chains(p), 1.0).chains
    assert max(b.value for b in lower_bounds(chains) if b.name != "preemptive") == 15
    assert preemptive_bound(chains, 15).value == 16 == brute_force_makespan(as_reference(p), 2)
    plan = solve_exact(p, time_limit=5)
    assert_valid(p, plan)
    assert plan.status == "optimal" and plan.makespan == pytest.approx(16.0)


def test_exact_starts_from_the_better_greedy_schedule():
    from attnplan.instances import balanced_problem

    # Greedy in real seconds meets the bound here while greedy on the integer data (whose
    # ties fall differently) ends 0.1 s above it: exact must not end worse than greedy.
    p = balanced_problem(16, rng=np.random.default_rng([16, 3, 3]), switch_time=1.5)
    # Generous limits: both stop as soon as they meet the bound (about 0.1 s each).
    greedy = solve_greedy(p, time_limit=20)
    plan = solve_exact(p, time_limit=20, workers=2)
    assert_valid(p, plan)
    assert plan.makespan <= greedy.makespan + 1e-9
    assert plan.status == "optimal"


def test_dilated_solutions_are_retimed_in_real_seconds_at_any_size(monkeypatch):
    from attnplan.instances import balanced_problem
    from attnplan.scheduling import exact

    # Two-decimal speeds: CP-SAT solves milliseconds rounded up; the plan is re-timed in real
    # seconds by serial generation, or (many stays) by the left shift; both stay valid.
    p = balanced_problem(12, rng=np.random.default_rng(4), speeds=True)
    serial = solve_exact(p, time_limit=3, workers=2)
    monkeypatch.setattr(exact, "SERIAL_TIGHTENING_JOBS", 0)
    shifted = solve_exact(p, time_limit=3, workers=2)
    for plan in (serial, shifted):
        assert_valid(p, plan)
        assert plan.stats["rounding_dilation"] > 0
        assert plan.lower_bound <= plan.makespan


def test_bounds_on_data_rounded_down_never_pass_the_optimum():
    from attnplan.scheduling.bounds import problem_lower_bound

    # Grid-like lengths (sqrt 2): milliseconds round them, so the bound also searches the data
    # rounded down; its search must start from their own bound (14.141 s), not from the
    # real travel time scaled up (14.143), or it "proves" more than the optimum 14.1421.
    r = 2**0.5
    p = Problem(1, (Robot("a", 10 * r, 1.0, ((1.0, 1.0 + r),)),), 0.0)
    assert problem_lower_bound(p).value <= 10 * r + 1e-12
    plan = solve_exact(p, time_limit=5)
    assert_valid(p, plan)
    assert plan.makespan == pytest.approx(10 * r) and plan.lower_bound <= plan.makespan
