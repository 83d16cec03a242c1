"""Seeded random instances: Problem-1 missions (robots with trajectories and critical
segments) and workspace scenarios (workspace/generate.py's data, validated as a file is)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .io import problem_from_data
from .model import Problem, Robot, Scenario, merge_segments
from .workspace.generate import random_scenario_data


def random_problem(
    robots: int,
    operators: int,
    *,
    rng: np.random.Generator,
    length: tuple[float, float] = (40.0, 120.0),
    segments: tuple[int, int] = (0, 4),
    segment_length: tuple[float, float] = (2.0, 10.0),
    decimals: int = 1,
    switch_time: float = 0.0,
) -> Problem:
    """Robots with lengths uniform in ``length`` and 0..4 disjoint critical segments each.

    Numbers are rounded to ``decimals`` places, so that the exact solver's millisecond
    scaling is exact for them.
    """
    built = []
    for i in range(robots):
        total = round(float(rng.uniform(*length)), decimals)
        count = int(rng.integers(segments[0], segments[1] + 1))
        spans = []
        for _ in range(count):
            size = round(float(rng.uniform(*segment_length)), decimals)
            start = round(float(rng.uniform(0.0, max(0.0, total - size))), decimals)
            spans.append((start, min(total, round(start + size, decimals))))
        built.append(Robot(f"r{i + 1}", total, 1.0, merge_segments(spans)))
    return Problem(operators, tuple(built), switch_time)


def balanced_problem(
    robots: int,
    *,
    rng: np.random.Generator,
    switch_time: float = 0.0,
    speeds: bool = False,
) -> Problem:
    """Missions where the operators' load is close to the longest robot (issue 13's families).

    Lengths 90-110 (integers; one decimal with ``speeds``), 3-6 critical segments of 3-12
    each, the first 2-12 in and the next 3-20 apart (one decimal; segments that would run
    past the goal are dropped); speed 1, or uniform in [0.5, 2] with two decimals.
    p = round(total critical time / longest travel time), at least 1, so that neither the
    travel bound nor the load bound dominates.
    """
    built = []
    for i in range(robots):
        total = round(float(rng.uniform(90.0, 110.0)), 1) if speeds else float(rng.integers(90, 111))
        speed = round(float(rng.uniform(0.5, 2.0)), 2) if speeds else 1.0
        spans, position = [], round(float(rng.uniform(2.0, 12.0)), 1)
        for _ in range(int(rng.integers(3, 7))):
            end = round(position + float(rng.uniform(3.0, 12.0)), 1)
            if end > total:
                break
            spans.append((position, end))
            position = round(end + float(rng.uniform(3.0, 20.0)), 1)
        built.append(Robot(f"r{i + 1}", total, speed, tuple(spans)))
    critical = sum((f - s) / r.speed for r in built for s, f in r.critical)
    longest = max(r.length / r.speed for r in built)
    return Problem(max(1, round(critical / longest)), tuple(built), switch_time)


def random_scenario(robots: int, operators: int, *, rng: np.random.Generator, **options: Any) -> Scenario:
    """:func:`attnplan.workspace.generate.random_scenario_data`, validated into a :class:`Scenario`."""
    return problem_from_data(random_scenario_data(robots, operators, rng=rng, **options), "<generated>")
