"""Seeded random Problem-1 instances (robots with trajectories and critical segments)."""

from __future__ import annotations

import numpy as np

from .model import Problem, Robot, merge_segments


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
