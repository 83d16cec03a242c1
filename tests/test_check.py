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
