"""The complete search of the authors' earlier work: A* over a discretised coordination space.

Each robot's trajectory is cut every ``resolution`` units (plus its end); a move advances any
non-empty set of robots by one cut and costs the time the slowest of them needs at full
speed. With integer data, speed 1 and resolution 1 the lattice holds an optimal schedule
(stays can start at whole seconds), so the search is exact there. It grows as the product
of the trajectories' cut counts: for a few robots only.

With named operators the search uses the matching test (coordination.py), and its path is
re-timed by the core's serial schedule, as RRT*'s is (``rrt.plan_team_path``); the lattice
then proves nothing about optimality.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections.abc import Callable

import numpy as np

from .. import coordination as cs
from .bounds import problem_lower_bound, team_lower_bound
from ..errors import InputError, NoPlanFoundError
from ..model import Plan, Problem, Progress
from .jobs import require_operators
from .plans import plan_from_policies
from .rrt import plan_team_path, refuse_bodies_with_team
from .jobs import named_operators

# Refuse lattices larger than this many points: they would not fit in time or memory.
MAX_POINTS = 20_000_000


def lattice_path(space: cs.CoordinationSpace, resolution: float = 1.0, *, time_limit: float = math.inf) -> tuple[np.ndarray | None, int]:
    """Cheapest monotone lattice path from (0..0) to the goal, and the number of expansions.

    Raises
    ------
    InputError
        When the lattice has more than ``MAX_POINTS`` points.
    """
    started = time.monotonic()
    m = space.dimension
    axes = [np.unique(np.r_[np.arange(0.0, length, resolution), length]) for length in space.lengths]
    shape = tuple(len(a) for a in axes)
    if math.prod(shape) > MAX_POINTS:
        raise InputError(
            f"lattice: {math.prod(shape):,} points at resolution {resolution:g} (more than {MAX_POINTS:,}); "
            "use a coarser resolution or another solver"
        )
    moves = np.array([bits for bits in itertools.product((0, 1), repeat=m) if any(bits)], int)
    goal = tuple(s - 1 for s in shape)
    best = np.full(shape, np.inf)
    came_from = np.full(shape + (m,), -1, np.int64)
    best[(0,) * m] = 0.0

    def point(index: tuple[int, ...]) -> np.ndarray:
        return np.array([axes[i][index[i]] for i in range(m)])

    def heuristic(x: np.ndarray) -> float:
        return float(((space.lengths - x) / space.speeds).max())

    # A counter in the queue so that the heap never compares index tuples of equal cost.
    counter = itertools.count()
    queue = [(heuristic(point((0,) * m)), next(counter), 0.0, (0,) * m)]
    expansions = 0
    while queue:
        if time.monotonic() - started > time_limit:
            return None, expansions
        _, _, cost, index = heapq.heappop(queue)
        if cost > best[index]:
            continue
        if index == goal:
            break
        expansions += 1
        here = np.array(index)
        nexts = here + moves
        inside = (nexts < np.array(shape)).all(axis=1)
        nexts = nexts[inside]
        if not len(nexts):
            continue
        x = point(index)
        ends = np.stack([axes[i][nexts[:, i]] for i in range(m)], axis=1)
        ok = cs.points_are_free(space, ends) & cs.edges_are_free(space, x, ends)
        steps = cs.edge_times(space, x, ends)
        for nxt, step, free in zip(map(tuple, nexts), steps, ok, strict=True):
            if not free:
                continue
            total = cost + float(step)
            if total < best[nxt] - 1e-12:
                best[nxt] = total
                came_from[nxt] = index
                heapq.heappush(queue, (total + heuristic(point(nxt)), next(counter), total, nxt))
    if not np.isfinite(best[goal]):
        return None, expansions
    path = [goal]
    while path[-1] != (0,) * m:
        path.append(tuple(came_from[path[-1]]))
    return np.array([point(index) for index in reversed(path)]), expansions


def solve_lattice(
    problem: Problem,
    *,
    time_limit: float = 10.0,
    seed: int = 0,
    resolution: float = 1.0,
    progress: Callable[[Progress], None] | None = None,
) -> Plan:
    """Plan by A* over the coordination-space lattice (``seed`` is unused: the search is deterministic).

    With named operators the path is re-timed by the team's serial schedule (which also
    handles a switch time) and the bound is :func:`~attnplan.bounds.team_lower_bound`.
    """
    require_operators(problem)
    team = named_operators(problem)
    if problem.switch_time > 0 and not team:
        raise InputError("the lattice solver has no notion of named operators; it needs switch_time 0 (use exact or greedy)")
    if not (resolution > 0 and math.isfinite(resolution)):
        raise InputError(f"lattice: the resolution must be a positive length, not {resolution}")
    started = time.monotonic()
    space = cs.coordination_space(problem)
    if team:
        refuse_bodies_with_team(space, "lattice")
        bound = team_lower_bound(problem)  # before the search: it refuses infeasible shifts at once
    path, expansions = lattice_path(space, resolution, time_limit=time_limit)
    if path is None:
        raise NoPlanFoundError(
            f"lattice: no path found at resolution {resolution:g} ({expansions:,} expansions in "
            f"{time.monotonic() - started:.1f} s); try a finer resolution or a longer time limit"
        )
    policies = cs.path_to_policies(space, path)
    if team:
        stats = {"seconds": round(time.monotonic() - started, 4), "expansions": expansions, "resolution": resolution}
        return plan_team_path(problem, policies, bound=bound, solver="lattice", stats=stats)
    bound = problem_lower_bound(problem)
    makespan = max(p.finish_time for p in policies)
    exact = lattice_is_exact(problem, resolution)
    lower = makespan if exact else bound.value
    stats = {
        "seconds": round(time.monotonic() - started, 4),
        "expansions": expansions,
        "resolution": resolution,
        "bound": "complete lattice search" if exact else bound.name,
    }
    return plan_from_policies(problem, policies, lower_bound=lower, status="feasible", solver="lattice", stats=stats)


def lattice_is_exact(problem: Problem, resolution: float) -> bool:
    """True when the lattice holds an optimal schedule: one speed for all, and every length
    and segment end a multiple of the resolution (stays can then start on the lattice's clock)."""

    def on_grid(x: float) -> bool:
        return abs(x / resolution - round(x / resolution)) <= 1e-9 * max(1.0, x / resolution)

    speeds = {r.speed for r in problem.robots}
    values = [r.length for r in problem.robots] + [x for r in problem.robots for seg in r.critical for x in seg]
    return len(speeds) == 1 and all(on_grid(x) for x in values)
