"""The operators' repair: change paths until at most ``operators`` robots need one at each step.

In the manner of MAPF-LNS2 (Li, Chen, Harabor, Stuckey and Koenig, "MAPF-LNS2: Fast Repairing
for Multi-Agent Path Finding via Large Neighborhood Search", AAAI 2022), with the operators'
capacity as the conflict to repair: robots needing an operator at the first step over
capacity are re-planned by space-time A* (``spacetime``, soft capacity) against the others,
and a change is kept when the excess load drops.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from .graph import Graph, arrival_steps, padded
from .spacetime import space_time_astar, supervision, write_path

log = logging.getLogger(__name__)


def repair_for_operators(graph: Graph, dist: np.ndarray, starts: np.ndarray, goals: np.ndarray, paths: np.ndarray,
                         danger: np.ndarray, operators: int, deadline: float,
                         rng: np.random.Generator, max_iterations: int | None = None) -> tuple[np.ndarray | None, dict]:
    """Repair paths (T+1, robots) until at most ``operators`` robots need an operator at each
    step, or None at the deadline or after ``max_iterations`` re-planned groups (a stopping
    rule that does not depend on the machine's speed).

    In the manner of MAPF-LNS2 (Li et al., AAAI 2022) with the operators' capacity as the
    conflict: at the first step over capacity, some of the robots needing an operator there
    are re-planned one after another by space-time A* against the others' paths and the
    operators they use, so each comes back within capacity (waiting outside danger, or
    going round it); the change is kept when the excess load (summed over steps) drops, the
    makespan breaking ties. The table grows when robots must wait longer than the plan.
    """
    robots = len(starts)
    n = len(graph.xs)
    arrivals = arrival_steps(paths, goals)
    routes = [paths[: arrivals[r] + 1, r].copy() for r in range(robots)]
    rows = int(arrivals.max()) + 1
    stats = {"attend_iterations": 0, "attend_accepted": 0}

    def tables(rows):
        occupancy = np.full((rows, n), -1, np.int32)
        where = np.full((rows, robots), -1, np.int32)
        load = np.zeros(rows, np.int32)
        for r in range(robots):
            write_path(occupancy, where, routes[r], r, r)
            supervision(routes[r], danger, load, 1)
        return occupancy, where, load

    def excess(load):
        return int(np.maximum(load - operators, 0).sum())

    rows = 2 * rows + 16
    occupancy, where, load = tables(rows)
    scratch_parent = np.empty(rows * n, np.int32)
    scratch_seen = np.zeros(rows * n, np.int32)
    stamp = 0
    max_expansions = max(200_000, 20 * n)
    current = (excess(load), int(arrivals.max()))
    failures = 0
    while current[0] > 0:
        if time.perf_counter() > deadline or (max_iterations is not None and stats["attend_iterations"] >= max_iterations):
            return None, stats
        stats["attend_iterations"] += 1
        if stats["attend_iterations"] % 200 == 0:
            log.debug("attend: %d iterations, excess %d, makespan %d, table %d rows", stats["attend_iterations"], current[0], current[1], rows)
        step = int(np.argmax(load > operators))
        crowd = [r for r in range(robots) if _needs_at(routes[r], danger, step)]
        size = min(len(crowd), int(load[step]) - operators + int(rng.integers(0, 3)))
        group = [int(r) for r in rng.choice(crowd, size, replace=False)]
        if failures > 8:  # stuck: also free a few other robots (they may be in the way)
            group += [int(r) for r in rng.choice(robots, min(robots, 4), replace=False) if r not in group]
        old = [routes[r] for r in group]
        for r in group:
            write_path(occupancy, where, routes[r], r, -1)
            supervision(routes[r], danger, load, -1)
        new: dict[int, np.ndarray] = {}
        for r in group:
            stamp += 1
            path = space_time_astar(r, int(starts[r]), int(goals[r]), occupancy, where, rows - 1, dist[r],
                                    graph.neighbours, graph.degree, graph.xs, graph.ys, graph.index,
                                    scratch_parent, scratch_seen, stamp, max_expansions, danger, load, operators, True)
            if path.size == 0:
                break
            new[r] = path
            write_path(occupancy, where, path, r, r)
            supervision(path, danger, load, 1)
        proposal = None
        if len(new) == len(group):
            proposal = (excess(load), max(new[r].size - 1 if r in new else routes[r].size - 1 for r in range(robots)))
        if proposal is None or proposal >= current:
            for r, path in new.items():
                write_path(occupancy, where, path, r, -1)
                supervision(path, danger, load, -1)
            for r, path in zip(group, old):
                write_path(occupancy, where, path, r, r)
                supervision(path, danger, load, 1)
            failures += 1
            if failures % 16 == 0 and rows < 8 * (int(arrivals.max()) + 1) + 64:
                # Robots may have to wait longer than the table reaches: make it longer.
                rows *= 2
                occupancy, where, load = tables(rows)
                scratch_parent = np.empty(rows * n, np.int32)
                scratch_seen = np.zeros(rows * n, np.int32)
                stamp = 0
            continue
        for r, path in new.items():
            routes[r] = path
        current = proposal
        failures = 0
        stats["attend_accepted"] += 1
    return padded(routes, max(route.size for route in routes) - 1), stats


def _needs_at(path: np.ndarray, danger: np.ndarray, step: int) -> bool:
    """Whether ``path`` needs an operator during step ``step`` -> ``step + 1``."""
    load = np.zeros(max(path.size, step + 1), np.int32)
    supervision(path, danger, load, 1)
    return bool(load[step])
