"""The independent checker: accepts valid plans and names what is wrong with invalid ones."""

from __future__ import annotations

from dataclasses import replace

from helpers import problem

from attnplan.check import check_plan
from attnplan.model import Attention, Plan, Policy

TWO = problem(1, (10, [(2, 4)]), (10, [(2, 4)]))


def plan_of(p, policies, attention, makespan, *, lower_bound=0.0, status="feasible") -> Plan:
    return Plan(
        operators=p.operators,
        switch_time=p.switch_time,
        robots=p.robots,
        policies=tuple(Policy(tuple(map(tuple, pts))) for pts in policies),
        attention=tuple(Attention(*a) for a in attention),
        makespan=makespan,
        lower_bound=lower_bound,
        status=status,
        solver="hand",
    )


# r1 drives straight through; r2 waits at s = 2 (outside the segment) until r1 has left it.
VALID = plan_of(
    TWO,
    [[(0, 0), (10, 10)], [(0, 0), (2, 2), (4, 2), (12, 10)]],
    [(0, "r1", 2, 4), (0, "r2", 4, 6)],
    12.0,
    lower_bound=12.0,
    status="optimal",
)


def kinds(p, plan):
    return sorted({v.kind for v in check_plan(p, plan)})


def test_hand_over_at_one_instant_is_valid():
    assert check_plan(TWO, VALID) == []


def test_both_inside_at_once_is_a_capacity_violation():
    plan = plan_of(TWO, [[(0, 0), (10, 10)], [(0, 0), (10, 10)]], [(0, "r1", 2, 4), (0, "r2", 2, 4)], 10.0)
    violations = check_plan(TWO, plan)
    assert "capacity" in {v.kind for v in violations}
    assert any("2 robots (r1, r2) need an operator at t=2" in v.message for v in violations)
    # ... and the operator is asked to watch both at once.
    assert any(v.kind == "attention" and "overlaps" in v.message for v in violations)


def test_tiny_overlap_beyond_tolerance_is_caught():
    # r2 enters 0.001 s before r1 leaves.
    plan = plan_of(
        TWO,
        [[(0, 0), (10, 10)], [(0, 0), (2, 2), (3.999, 2), (11.999, 10)]],
        [(0, "r1", 2, 4), (0, "r2", 3.999, 5.999)],
        11.999,
    )
    assert "capacity" in kinds(TWO, plan)


def test_pausing_inside_a_segment_keeps_the_operator_busy():
    # r1 pauses at s = 3, inside [2, 4], until t = 5: its stay is 2..6, which r2's 4..6 overlaps.
    plan = plan_of(
        TWO,
        [[(0, 0), (3, 3), (5, 3), (12, 10)], [(0, 0), (2, 2), (4, 2), (12, 10)]],
        [(0, "r1", 2, 4), (0, "r2", 4, 6)],
        12.0,
    )
    violations = check_plan(TWO, plan)
    assert "capacity" in {v.kind for v in violations}
    assert any("stay 2..6 is supervised by no operator" in v.message for v in violations)


def test_too_fast_reversing_and_incomplete_policies():
    too_fast = replace(VALID, policies=(Policy(((0, 0), (5, 10))), VALID.policies[1]))
    assert any("speed 2 > 1" in v.message for v in check_plan(TWO, too_fast))
    reverse = replace(VALID, policies=(Policy(((0, 0), (5, 5), (6, 4), (12, 10))), VALID.policies[1]))
    assert any("reverses" in v.message for v in check_plan(TWO, reverse))
    short = replace(VALID, policies=(Policy(((0, 0), (8, 8))), VALID.policies[1]))
    assert any("not at its length 10" in v.message for v in check_plan(TWO, short))
    late_start = replace(VALID, policies=(Policy(((1, 0), (11, 10))), VALID.policies[1]))
    assert any("not (0, 0)" in v.message for v in check_plan(TWO, late_start))


def test_attention_must_cover_every_stay_with_a_real_operator():
    missing = replace(VALID, attention=VALID.attention[:1])
    assert any("r2: stay 4..6 is supervised by no operator" in v.message for v in check_plan(TWO, missing))
    wrong_operator = replace(VALID, attention=(VALID.attention[0], Attention(1, "r2", 4, 6)))
    assert any("operator 1 is not in 0..0" in v.message for v in check_plan(TWO, wrong_operator))
    orphan = replace(VALID, attention=(*VALID.attention, Attention(0, "r1", 8, 9)))
    assert any("attention[2]" in v.message for v in check_plan(TWO, orphan))
    unknown = replace(VALID, attention=(*VALID.attention, Attention(0, "zz", 8, 9)))
    assert any("unknown robot zz" in v.message for v in check_plan(TWO, unknown))


def test_switch_time_between_different_robots():
    p = replace(TWO, switch_time=1.0)
    plan = replace(VALID, switch_time=1.0)
    assert any("less than the switch time 1" in v.message for v in check_plan(p, plan))
    later = plan_of(
        p,
        [[(0, 0), (10, 10)], [(0, 0), (2, 2), (5, 2), (13, 10)]],
        [(0, "r1", 2, 4), (0, "r2", 5, 7)],
        13.0,
    )
    assert check_plan(p, later) == []


def test_claims_are_checked():
    assert "makespan" in kinds(TWO, replace(VALID, makespan=11.0))
    assert "bound" in kinds(TWO, replace(VALID, lower_bound=13.0))
    assert "status" in kinds(TWO, replace(VALID, lower_bound=11.0))


def test_plan_must_match_the_problem():
    other = problem(2, (10, [(2, 4)]), (10, [(2, 4)]))
    assert "problem" in kinds(other, VALID)
    longer = problem(1, (11, [(2, 4)]), (10, [(2, 4)]))
    assert any("differ from the problem" in v.message for v in check_plan(longer, VALID))
    three = problem(1, (10, [(2, 4)]), (10, [(2, 4)]), (5, []))
    assert any("no policy for robot(s) r3" in v.message for v in check_plan(three, VALID))


# --- Tampered plans that a per-breakpoint or magnitude-scaled tolerance let through. ---

LANE = problem(1, (20, [(5, 10)]), (20, [(5, 10)]))


def _late_pair(shift: float, early: float) -> Plan:
    """r1 leaves 0 at ``shift``; r2 enters the segment ``early`` seconds before r1 leaves it."""
    go2 = shift + 5 - early
    return plan_of(
        LANE,
        [[(0, 0), (shift, 0), (shift + 20, 20)], [(0, 0), (go2, 0), (go2 + 20, 20)]],
        [(0, "r1", shift + 5, shift + 10), (0, "r2", go2 + 5, go2 + 10)],
        go2 + 20,
    )


def test_late_overlaps_are_caught_whatever_the_elapsed_time():
    for shift, early in ((1_000.0, 0.0005), (100_000.0, 0.05)):
        assert check_plan(LANE, _late_pair(shift, 0.0)) == []  # a hand-over at one instant
        found = kinds(LANE, _late_pair(shift, early))
        assert "capacity" in found and "attention" in found, (shift, early, found)


def _equal_pieces(length: float, pieces: int, faster: float) -> list:
    step = length / pieces
    return [(k * step / (1 + faster), k * step) for k in range(pieces + 1)]


def test_excess_speed_split_into_many_pieces_adds_up():
    free = problem(1, (20, []), (20, []))
    for faster, pieces in ((0.001, 2_000), (0.01, 20_000), (0.1, 250_000)):
        points = _equal_pieces(20.0, pieces, faster)
        plan = plan_of(free, [points, [(0, 0), (20, 20)]], [], 20.0)
        messages = [v.message for v in check_plan(free, plan) if v.kind == "policy"]
        assert any("r1: speed" in m and "> 1" in m for m in messages), (faster, messages)


def test_time_stepping_back_in_many_small_steps_is_caught():
    free = problem(1, (20, []), (20, []))
    points = [(0.0, 0.0), (10.0, 10.0)]
    points += [(10.0 - k * 1.8e-5, 10.0) for k in range(1, 200_001)]
    points.append((points[-1][0] + 10.0, 20.0))
    plan = plan_of(free, [points, [(0, 0), (20, 20)]], [], 20.0)
    assert any("r1: time goes back" in v.message for v in check_plan(free, plan))


def test_crossing_a_segment_in_zero_time_is_caught():
    creep = [(0.0, 0.0), (5.0, 5.0)] + [(5.0, min(10.0, 5 + k * 0.000019)) for k in range(1, 263_159)] + [(15.0, 20.0)]
    plan = plan_of(LANE, [creep, creep], [], 15.0, lower_bound=15.0, status="optimal")
    violations = check_plan(LANE, plan)
    for name in ("r1", "r2"):
        assert any(v.kind == "policy" and f"{name}: speed 2 > 1 between t=0 and t=5" in v.message for v in violations), violations[:4]
    assert any(v.kind == "bound" and "below the checker's own lower bound 20" in v.message for v in violations)


def test_claims_below_the_checkers_own_bounds_are_refuted():
    # Valid policies, but the claimed makespan and bound are below the longest travel time.
    assert "bound" in kinds(TWO, replace(VALID, makespan=9.0, lower_bound=9.0))
    # The load bound: 4 robots with 10 s of critical time each and one operator need >= 40 s.
    busy = problem(1, *[(12, [(1, 11)])] * 4)
    from attnplan.check import own_lower_bound

    assert own_lower_bound(busy) == 40.0
    assert own_lower_bound(problem(0, (12, []))) == 12.0


def test_duplicate_policies_and_non_finite_numbers_are_refused():
    twice = replace(VALID, robots=(VALID.robots[0], VALID.robots[0]))
    assert any("more than one policy for robot(s) r1" in v.message for v in check_plan(TWO, twice))
    nan_attention = replace(VALID, attention=(Attention(0, "r1", float("nan"), 4.0), VALID.attention[1]))
    assert "attention" in kinds(TWO, nan_attention)
    nan_policy = replace(VALID, policies=(Policy(((0, 0), (float("nan"), 10))), VALID.policies[1]))
    assert any("not a finite number" in v.message for v in check_plan(TWO, nan_policy))
    assert "makespan" in kinds(TWO, replace(VALID, makespan=float("inf")))


def test_a_long_attention_entry_cannot_hide_behind_a_short_one():
    # Operator 0 watches r1 for 2..12 (longer than needed, which is allowed), and r2 at 4..6.
    # Sorted by start, r2's entry follows a short r1 entry, but the long one still overlaps it.
    plan = replace(VALID, attention=(Attention(0, "r1", 2, 12), Attention(0, "r1", 2.5, 3), Attention(0, "r2", 4, 6)))
    assert any("operator 0: r2 at 4 overlaps r1 until 12" in v.message for v in check_plan(TWO, plan))
