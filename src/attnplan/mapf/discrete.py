"""Discrete multi-agent path finding on grids: LaCAM over PIBT, then large-neighbourhood search.

Robots move in synchronous unit steps on a 4- or 8-connected grid (every move, straight or
diagonal, takes one step; a wait is a step too). Two robots conflict at a step when they are in
one cell (vertex), exchange cells (swap), or, on 8-connected grids, move along the two
diagonals of one 2x2 block (crossing). Moving into a cell that its occupant leaves in the same
step (following) is allowed: a temporal plan graph serialises it when the plan is timed. A
cycle of following robots (a rotation) is a conflict: no timing of the plan graph can keep it
(``pibt._follows_back`` in PIBT and LaCAM's constraints, ``spacetime._rotates`` in space-time A*).

This module is the entry point, ``solve_discrete``; each algorithm has its own module:

- ``lacam``: the first solution, from LaCAM (Okumura, AAAI 2023) with LaCAM*'s re-parenting
  (Okumura, IJCAI 2023): complete (it proves an instance unsolvable by exhausting the
  configurations), but its first solution can be far from optimal in dense instances.
- ``pibt``: LaCAM's successors, one at a time, by PIBT (Okumura et al., AIJ 2022) with
  LaCAM3's swap (Okumura, AAMAS 2024).
- ``lns``: large-neighbourhood search on the makespan, then the sum of costs (in the style of
  MAPF-LNS, Li et al., IJCAI 2021), spending the time LaCAM* would spend searching on after
  its first solution (what makes it eventually optimal, not done here); a few LaCAM restarts
  with fresh random choices come first (``_restart`` here).
- ``repair``: with operators, the repair that keeps at most that many robots needing one at
  each step (in the manner of MAPF-LNS2, Li et al., AAAI 2022).
- ``spacetime``: space-time A* against the others' fixed paths, which ``lns`` and ``repair``
  re-plan robots with, and the tables it reads (occupancy, operator load).
- ``graph``: the grid as a graph of vertices, distance tables, plans as vertex arrays.

The hot loops (distance tables, a PIBT step, space-time A*) are compiled with numba; the
LaCAM search and the neighbourhood choice stay in Python. No compiled function calls one of
another file: numba's cache (``cache=True``) does not notice when such a callee changes.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import InfeasibleError, InputError, NoPlanFoundError
from ..workspace.grid import Cell, Grid
from .graph import UNREACHED, Graph, arrival_steps, distance_tables, grid_graph
from .lacam import lacam_search
from .lns import improve_paths, objective
from .gated import attended_pibt
from .repair import repair_for_operators
from .spacetime import supervision

log = logging.getLogger(__name__)

RESTART_SHARE = 0.15  # of the time limit, for LaCAM restarts before the neighbourhood search
MAX_RESTARTS = 16
# The operators' repair of the plan made without them gives up after this many groups or this
# share of the time left; attended PIBT then plans anew (``_attend``).
REPAIR_ITERATIONS, REPAIR_SHARE = 600, 0.4
# Attended PIBT runs (fresh random choices): at most GATED_SEEDS, ending at the GATED_KEEP-th
# plan within capacity (their makespans vary by up to 1.5x, and the shortest is kept; each
# run costs time the search after it then lacks).
GATED_SEEDS, GATED_KEEP = 4, 2
GATED_STEPS = 20  # attended PIBT's steps: this many times the longest shortest path (plus 4 per robot)


@dataclass(frozen=True)
class DiscreteSolution:
    """Synchronous paths of all robots: ``paths[i][t]`` is robot i's cell after t steps.

    All paths have ``makespan_steps + 1`` cells; each ends on its robot's goal, and the robot
    stays there from its arrival on. ``sum_of_costs`` adds, over the robots, the step after
    which each robot never leaves its goal again.
    """

    paths: tuple[tuple[Cell, ...], ...]
    makespan_steps: int
    sum_of_costs: int
    solver: str
    stats: dict = field(default_factory=dict, compare=False)


def _restart(graph: Graph, dist: np.ndarray, starts: np.ndarray, goals: np.ndarray, configs: np.ndarray,
             until: float, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """The best of LaCAM's first solution and fresh LaCAM runs (new random choices) until ``until``.

    LaCAM's first solutions on one dense instance vary by 2-3x in makespan with the seed, and
    the neighbourhood search improves a short plan much faster than a long one (its space-time
    searches grow with the makespan). Restarts stop once the plan is within 1.2x the bound.
    """
    bound = int(dist[np.arange(len(starts)), starts].max())
    best = objective(arrival_steps(configs, goals))
    restarts = 0
    while best[0] > 1.2 * bound and restarts < MAX_RESTARTS and time.perf_counter() < until:
        other, _ = lacam_search(graph, dist, starts, goals, until, rng)
        if other is None:
            break
        restarts += 1
        key = objective(arrival_steps(other, goals))
        if key < best:
            configs, best = other, key
    return configs, restarts


def _excess(paths: np.ndarray, goals: np.ndarray, danger: np.ndarray, operators: int) -> int:
    """Steps over capacity, summed: robots needing an operator beyond ``operators``."""
    arrivals = arrival_steps(paths, goals)
    load = np.zeros(paths.shape[0], np.int32)
    for r in range(paths.shape[1]):
        supervision(paths[: arrivals[r] + 1, r].copy(), danger, load, 1)
    return int(np.maximum(load - operators, 0).sum())


def _attend(graph: Graph, dist: np.ndarray, starts: np.ndarray, goals: np.ndarray, configs: np.ndarray,
            danger: np.ndarray, operators: int, deadline: float, rng: np.random.Generator) -> tuple[np.ndarray | None, dict]:
    """Paths with at most ``operators`` robots needing one per step, or None.

    First the repair of the plan made without the operators (``repair``), for at most
    ``REPAIR_ITERATIONS`` groups and ``REPAIR_SHARE`` of the time left: it keeps that plan's
    quality, and succeeds quickly up to 200 robots on a 32x32 map. On denser maps its
    re-planned robots rarely find room, so then attended PIBT (``gated``) plans anew with
    the operators as tokens (``GATED_SEEDS``, ``GATED_KEEP``); the least overloaded plan
    (the shortest among equals) is used, repaired when the fences had to be dropped.
    """
    now = time.perf_counter()
    repaired, stats = repair_for_operators(graph, dist, starts, goals, configs, danger, operators,
                                           now + REPAIR_SHARE * (deadline - now), rng, max_iterations=REPAIR_ITERATIONS)
    stats["attend_method"] = "repair"
    if repaired is not None:
        return repaired, stats
    limit = GATED_STEPS * int(dist[np.arange(len(starts)), starts].max()) + 4 * len(starts)
    best, within = None, 0
    for k in range(GATED_SEEDS):
        if best is not None and time.perf_counter() > deadline:
            break
        plan = attended_pibt(graph, starts, goals, danger, operators, limit, np.random.default_rng(int(rng.integers(2**32))))
        if plan is not None:
            key = (_excess(plan, goals, danger, operators), plan.shape[0])
            if best is None or key < best[0]:
                best = key, plan
            within += key[0] == 0
        if within >= GATED_KEEP:
            break
    stats["gated_seeds"] = k + 1
    if best is None:
        return None, stats
    (excess, _), plan = best
    stats.update(attend_method="gated", gated_excess=excess, gated_makespan=int(arrival_steps(plan, goals).max()))
    if excess == 0:
        return plan, stats
    again, more = repair_for_operators(graph, dist, starts, goals, plan, danger, operators, deadline, rng)
    stats.update({f"gated_{k}": v for k, v in more.items()}, attend_method="gated+repair")
    return again, stats


def _vertices(graph: Graph, grid: Grid, cells: Sequence[Cell], what: str) -> np.ndarray:
    out = []
    for k, cell in enumerate(cells):
        try:
            x, y = int(cell[0]), int(cell[1])
        except (TypeError, ValueError, IndexError):
            raise InputError(f"{what} of robot {k}: {cell!r} is not an (x, y) cell") from None
        if not grid.inside((x, y)):
            raise InputError(f"{what} of robot {k}: {(x, y)} is outside the {grid.width}x{grid.height} map")
        if grid.is_blocked((x, y)):
            raise InputError(f"{what} of robot {k}: {(x, y)} is a blocked cell")
        out.append(graph.vertex((x, y)))
    seen: dict[int, int] = {}
    for k, v in enumerate(out):
        if v in seen:
            raise InputError(f"robots {seen[v]} and {k} share the {what} {graph.cell(v)}")
        seen[v] = k
    return np.array(out, np.int32)


def solve_discrete(grid: Grid, starts: Sequence[Cell], goals: Sequence[Cell], *, time_limit: float = 30.0,
                   seed: int = 0, improve: bool = True, patience: int = 2000,
                   operators: int | None = None, budget: int | None = None) -> DiscreteSolution:
    """Conflict-free synchronous paths for robots from ``starts`` to ``goals`` on ``grid``.

    Parameters
    ----------
    grid : Grid
        The map; its connectivity (4 or 8) gives the moves, each taking one step.
    starts, goals : sequences of (x, y) cells
        One start and one goal per robot, all distinct.
    time_limit : float
        Wall-clock seconds for the whole solve (LaCAM, then improvement).
    seed : int
        Seeds every random choice: equal inputs and seed give equal paths up to timing.
    improve : bool
        Spend the time left after LaCAM's first solution on improving it: LaCAM restarts
        (up to 15% of the limit, while the makespan is above 1.2x its bound), then
        large-neighbourhood search.
    patience : int
        Stop improving after this many neighbourhoods without progress on the makespan (a
        shorter one, or fewer robots arriving last), or half as many without any progress;
        once the makespan equals its lower bound, after this many more in all.
    operators : int, optional
        With operators, at most that many robots may need one at a step (a move touching a
        grid's dangerous cell, or a wait in one after the robot's first move): LaCAM's plan
        is improved for a tenth of the time left, repaired for the operators (``repair``),
        then improved within that capacity.
    budget : int, optional
        The most neighbourhoods the large-neighbourhood search tries (with operators, a
        tenth before the repair, the rest after it): a stopping rule that does not depend on
        the machine's speed, so that equal inputs give equal paths whenever the time limit
        is not reached first (the limit stays a cap; then the phase before the repair may
        take up to half the time left).

    Returns
    -------
    DiscreteSolution
        ``stats`` holds the seconds for LaCAM and for the improvement, the first solution's
        makespan and sum of costs, and the lower bounds (longest and summed shortest paths);
        with operators, ``attended`` says whether the repair succeeded (if not, the paths
        are the unrepaired ones).

    Raises
    ------
    InputError
        A start or goal outside the map or blocked, a robot without both, or two robots
        sharing a start or a goal.
    InfeasibleError
        A goal cannot be reached from its start, or no conflict-free plan exists at all.
    NoPlanFoundError
        LaCAM found no plan within the time limit.

    Examples
    --------
    >>> from attnplan.workspace.grid import empty_grid
    >>> solution = solve_discrete(empty_grid(3, 1, 4), [(0, 0)], [(2, 0)])
    >>> solution.paths, solution.makespan_steps
    ((((0, 0), (1, 0), (2, 0)),), 2)
    """
    started = time.perf_counter()
    deadline = started + time_limit
    if len(starts) != len(goals):
        raise InputError(f"{len(starts)} starts but {len(goals)} goals")
    graph = grid_graph(grid)
    start_v = _vertices(graph, grid, starts, "start")
    goal_v = _vertices(graph, grid, goals, "goal")
    if len(start_v) == 0:
        return DiscreteSolution((), 0, 0, "lacam", {})
    dist = distance_tables(graph.neighbours, graph.degree, goal_v)
    shortest = dist[np.arange(len(start_v)), start_v]
    if (shortest >= UNREACHED).any():
        k = int(np.argmax(shortest >= UNREACHED))
        raise InfeasibleError(f"robot {k}: goal {tuple(goals[k])} cannot be reached from start {tuple(starts[k])}")
    rng = np.random.default_rng(seed)
    configs, stats = lacam_search(graph, dist, start_v, goal_v, deadline, rng)
    lacam_seconds = time.perf_counter() - started
    if configs is None:
        raise NoPlanFoundError(f"LaCAM found no plan for {len(start_v)} robots within {time_limit:g} s")
    arrivals = arrival_steps(configs, goal_v)
    stats.update(lacam_seconds=lacam_seconds, lacam_makespan=int(arrivals.max()), lacam_sum_of_costs=int(arrivals.sum()),
                 bound_makespan=int(shortest.max()), bound_sum_of_costs=int(shortest.sum()))
    solver = "lacam"
    if improve:
        configs, restarts = _restart(graph, dist, start_v, goal_v, configs, started + RESTART_SHARE * time_limit, rng)
        arrivals = arrival_steps(configs, goal_v)
        stats.update(lacam_restarts=restarts, restart_makespan=int(arrivals.max()),
                     restart_sum_of_costs=int(arrivals.sum()))
        attend = operators is not None and bool(grid.dangerous.any())
        before = None if budget is None else (budget // 10 if attend else budget)
        share = 10 if budget is None else 2  # with a budget, the time is only a cap
        until = time.perf_counter() + (deadline - time.perf_counter()) / share if attend else deadline
        configs, more = improve_paths(graph, dist, start_v, goal_v, configs, until, rng, patience, budget=before)
        stats.update(more)
        solver = "lacam+lns"
    if operators is not None:
        danger = grid.dangerous[graph.ys, graph.xs].astype(np.bool_)
        load = np.zeros(configs.shape[0], np.int32)
        arrivals = arrival_steps(configs, goal_v)
        for r in range(len(start_v)):
            supervision(configs[: arrivals[r] + 1, r].copy(), danger, load, 1)
        stats["attended"] = bool(load.max(initial=0) <= operators)
        if not stats["attended"]:
            repaired, more = _attend(graph, dist, start_v, goal_v, configs, danger, operators, deadline, rng)
            stats.update(more, attend_seconds=time.perf_counter() - started)
            if repaired is not None:
                configs, stats["attended"] = repaired, True
                if improve:
                    after = None if budget is None else budget - stats["lns_iterations"]
                    configs, more = improve_paths(graph, dist, start_v, goal_v, configs, deadline, rng, patience, danger, operators, budget=after)
                    stats.update({f"attended_{k}": v for k, v in more.items()})
                solver += "+attend"
    arrivals = arrival_steps(configs, goal_v)
    makespan = int(arrivals.max())
    configs = configs[: makespan + 1]
    stats["seconds"] = time.perf_counter() - started
    log.debug("solve_discrete: %d robots, makespan %d (bound %d), sum of costs %d, %.2f s", len(start_v), makespan,
              stats["bound_makespan"], int(arrivals.sum()), stats["seconds"])
    xs, ys = graph.xs[configs].tolist(), graph.ys[configs].tolist()
    paths = tuple(tuple((xs[t][r], ys[t][r]) for t in range(makespan + 1)) for r in range(len(start_v)))
    return DiscreteSolution(paths, makespan, int(arrivals.sum()), solver, stats)
