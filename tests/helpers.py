"""Small builders shared by the tests."""

from __future__ import annotations

from attnplan.check import check_plan
from attnplan.model import Plan, Problem, Robot, merge_segments


def problem(operators: int, *robots: tuple, switch_time: float = 0.0) -> Problem:
    """Problem from (length, [(s, f), ...]) or (length, speed, [(s, f), ...]) tuples."""
    built = []
    for k, spec in enumerate(robots):
        length, speed, segments = (spec[0], 1.0, spec[1]) if len(spec) == 2 else spec
        built.append(Robot(f"r{k + 1}", float(length), float(speed), merge_segments(segments)))
    return Problem(operators, tuple(built), switch_time)


def as_reference(p: Problem) -> list:
    """The problem in the brute-force reference's format."""
    return [(r.length, r.speed, list(r.critical)) for r in p.robots]


def assert_valid(p: Problem, plan: Plan) -> None:
    violations = check_plan(p, plan)
    assert violations == [], [str(v) for v in violations]
