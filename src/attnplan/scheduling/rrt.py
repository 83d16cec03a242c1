"""Attention RRT* (the paper's Algorithms 1-3), fixed as in docs/glossary.md, over the coordination space.

Fixes: line 9 adds x_new to V (union); line 13 picks the cheapest collision-free parent
(against c_min); obstacles are ``> p`` robots inside; the tree is monotone (every node
dominates its parent), so no robot ever reverses. The inner loop is compiled
(``rrt_kernel.py``); its point and edge tests are those of ``coordination.py``.

Two choices of ours: steering stops where the edge first becomes blocked (instead of
discarding the whole edge), and from a blocked point it holds the robots about to enter a
critical segment (they wait at its boundary, which needs no operator) whose entry the free
operators could not take (identical operators: all but as many as are free), while the
others move on. With ``edge_test="box"`` steering is the
paper's: all or nothing.

Named operators (skills, segments needing several, shifts, switch times): the point and
edge tests are the matching test (coordination.py), which holds instant by instant but knows
neither shifts nor switch times nor that one operator watches a whole stay. The path is
therefore always re-timed: its order of entering segments goes through the team's serial
schedule (``lanes.retime_policies``, the planning core), and that schedule is the plan.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from .. import coordination as cs
from .bounds import LowerBound, problem_lower_bound, team_lower_bound
from ..errors import InfeasibleError, InputError, NoPlanFoundError
from ..model import Plan, Policy, Problem, Progress
from . import rrt_kernel as kernel
from .greedy import serial_schedule
from .jobs import job_chains, require_operators
from .plans import plan_from_policies, policy_from_starts, stays_from_policies
from .jobs import named_operators
from .lanes import retime_policies

logger = logging.getLogger(__name__)

METRICS = ("time", "euclidean")
EDGE_TESTS = ("exact", "box")


@dataclass(frozen=True)
class Tree:
    """The RRT* tree: node coordinates in X, parents (-1 for the root) and costs from the root."""

    nodes: np.ndarray
    parents: np.ndarray
    costs: np.ndarray

    @property
    def size(self) -> int:
        return len(self.nodes)

    def path_to(self, node: int) -> np.ndarray:
        path = []
        while node >= 0:
            path.append(self.nodes[node])
            node = int(self.parents[node])
        return np.array(path[::-1])


@dataclass(frozen=True)
class RRTResult:
    """What the search found: the best path (None if none), the tree, and how it went."""

    path: np.ndarray | None
    cost: float
    tree: Tree
    samples: int
    first_solution_seconds: float | None
    first_solution_sample: int | None
    history: list[tuple[int, float, float]]  # (sample, seconds, best cost) on every improvement
    closest_to_goal: float                    # the tree's least remaining cost to the goal


def _cost_function(space: cs.CoordinationSpace, metric: str) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    return (lambda a, b: cs.edge_times(space, a, b)) if metric == "time" else (lambda a, b: cs.edge_lengths(space, a, b))


_compiled = False


def compile_kernel() -> None:
    """Compile (or load from numba's cache) the kernel once, outside any time limit."""
    global _compiled
    if not _compiled:
        space = cs.CoordinationSpace(np.ones(1), np.ones(1), np.zeros(1, np.int64), np.zeros(1), np.ones(1) / 2, 0)
        rrt_star(space, samples=1, rng=np.random.default_rng(0), warm=False)
        _compiled = True


def packed_patches(space: cs.CoordinationSpace) -> tuple[np.ndarray, float]:
    """The space's collision patches as the kernel's rows (none: robots without bodies)."""
    c = space.collisions
    if c is None or not len(c.a):
        return np.zeros((0, kernel.PATCH_COLUMNS)), 0.0
    rows = np.column_stack([c.a, c.a_lo, c.a_hi, c.a_at, c.a_dir, c.b, c.b_lo, c.b_hi, c.b_at, c.b_dir]).astype(float)
    return np.ascontiguousarray(rows), float(c.limit)


def kernel_segments(space: cs.CoordinationSpace) -> tuple[np.ndarray, ...]:
    """The space's critical segments as the kernel takes them: robot, start, end, and the
    matching test's kind and weight per segment and capacity per set of kinds."""
    return (
        space.segment_robot.astype(np.int64), space.segment_start.astype(float), space.segment_end.astype(float),
        space.segment_kind.astype(np.int64), space.segment_weight.astype(np.int64), space.kind_capacity.astype(np.int64),
    )


def rrt_star(
    space: cs.CoordinationSpace,
    *,
    samples: int = 25_000,
    steer: float | None = None,
    gamma: float | None = None,
    goal_bias: float = 0.05,
    metric: str = "time",
    edge_test: str = "exact",
    rng: np.random.Generator,
    time_limit: float = math.inf,
    connect: int = 32,
    batch: int = 500,
    progress: Callable[[int, float, float], None] | None = None,
    warm: bool = True,
) -> RRTResult:
    """Grow a monotone RRT* tree from (0..0) towards (l_1..l_m); anytime.

    Parameters
    ----------
    space : CoordinationSpace
    samples : int
        Number of samples drawn (the paper's n); samples that land in obstacles count.
    steer : float, optional
        Longest edge, in the metric's units; default a quarter of the longest trajectory.
    gamma : float, optional
        Rewiring radius constant: radius = min(steer, gamma (log n / n)^(1/d)); default
        twice the longest trajectory.
    goal_bias : float
        Share of samples that are the goal itself.
    metric : {"time", "euclidean"}
        Edge cost: time (max_i |dx_i| / v_i, the makespan) or the paper's Euclidean length.
    edge_test : {"exact", "box"}
        The exact lambda sweep, or the paper's bounding-box test (Algorithm 3).
    rng : numpy.random.Generator
    time_limit : float
        Seconds; the best path so far is kept when it stops the search (checked every
        ``batch`` samples).
    connect : int
        A goal sample extends the tree up to this many steps in a row (1: plain RRT*).
    progress : callable, optional
        ``progress(sample, seconds, best_cost)`` on every improvement.
    """
    if warm:
        compile_kernel()  # the first call compiles for seconds: keep that out of the clock
    started = time.monotonic()
    m = space.dimension
    metric_id = kernel.TIME if metric == "time" else kernel.EUCLIDEAN
    test_id = kernel.EXACT if edge_test == "exact" else kernel.BOX
    scale = float((space.lengths / (space.speeds if metric == "time" else 1.0)).max())
    steer = float(steer or scale / 4)
    gamma = float(gamma or 2 * scale)
    goal = space.goal
    # Goal samples may extend up to `connect` times: room for every node they can add.
    capacity = int(samples * (1 + 2 * goal_bias * connect)) + connect + 1
    nodes = np.zeros((capacity, m))
    parents = np.full(capacity, -1, np.int64)
    costs = np.full(capacity, np.inf)
    costs[0] = 0.0
    first_child = np.full(capacity, -1, np.int64)
    next_sibling = np.full(capacity, -1, np.int64)
    goal_cost = np.full(capacity, np.inf)
    linked = np.zeros(capacity, np.int64)
    kd_left, kd_right, kd_dim = np.full(capacity, -1, np.int64), np.full(capacity, -1, np.int64), np.zeros(capacity, np.int64)
    found = np.zeros((capacity, 2))
    segments = kernel_segments(space)
    scratch = (np.empty(len(space.segment_robot)), np.empty(len(space.segment_robot)), np.zeros(len(space.kind_capacity), np.int64))
    patches, limit = packed_patches(space)
    if kernel.edge_free(space.start, goal, *segments, test_id, *scratch, patches, limit):
        goal_cost[0] = kernel.distance(space.start, goal, space.speeds, metric_id)
    state = np.array([1, 0 if goal_cost[0] < np.inf else -1, 0, 1 if goal_cost[0] < np.inf else 0], np.int64)
    history: list[tuple[int, float, float]] = []
    if state[1] == 0:
        history.append((0, 0.0, float(goal_cost[0])))
    done = count = 0
    while done < samples and time.monotonic() - started <= time_limit:
        size = min(batch, samples - done)
        targets = rng.uniform(0.0, space.lengths, (size, m))
        targets[rng.random(size) < goal_bias] = goal
        before = count
        count = kernel.grow(
            nodes, parents, costs, first_child, next_sibling, goal_cost, linked, state, kd_left, kd_right, kd_dim, targets,
            space.lengths, space.speeds, *segments, steer, gamma, metric_id, test_id,
            connect, found, count, patches, limit,
        )
        done += size
        seconds = round(time.monotonic() - started, 4)
        for k in range(before, count):  # timed to the batch that found them
            history.append((int(found[k, 0]), seconds, float(found[k, 1])))
            if progress:
                progress(int(found[k, 0]), seconds, float(found[k, 1]))
    size, best = int(state[0]), int(state[1])
    tree = Tree(nodes[:size].copy(), parents[:size].copy(), costs[:size].copy())
    to_goal = _cost_function(space, metric)(goal, tree.nodes)
    path, cost = None, math.inf
    if best >= 0:
        path = np.vstack([tree.path_to(best), goal])
        cost = float(costs[best] + goal_cost[best])
    first = history[0] if history else None
    return RRTResult(
        path, cost, tree, done, first[1] if first else None, first[0] if first else None, history, float(to_goal.min())
    )


def shortcut(space: cs.CoordinationSpace, path: np.ndarray, *, rng: np.random.Generator, rounds: int = 200, metric: str = "time") -> np.ndarray:
    """Shortcut a monotone path: replace stretches by straight edges the exact test accepts."""
    path = np.asarray(path, float)
    cost_of = _cost_function(space, metric)
    for _ in range(rounds):
        if len(path) <= 2:
            break
        a, b = sorted(rng.choice(len(path), size=2, replace=False))
        if b - a < 2:
            continue
        straight = float(cost_of(path[a], path[b][None])[0])
        current = sum(float(cost_of(path[k], path[k + 1][None])[0]) for k in range(a, b))
        if straight < current - 1e-12 and cs.edges_are_free(space, path[a], path[b][None])[0]:
            path = np.vstack([path[: a + 1], path[b:]])
    return path


def entry_order(problem: Problem, policies: Sequence[Policy]) -> list[tuple[int, int]]:
    """The stays (robot, segment) in the order the robots following ``policies`` enter them."""
    stays = stays_from_policies(problem, policies)
    index = [(i, j) for i, robot in enumerate(problem.robots) for j in range(len(robot.critical))]
    return [index[k] for k in sorted(range(len(stays)), key=lambda k: (stays[k][1], index[k]))]


def _retime(problem: Problem, policies: tuple) -> tuple:
    """Identical operators: keep the order in which the path's robots take operators; start
    every stay as early as that order allows (a left-justification: never later than on the
    path, which is kept when nothing is gained). Named operators: :func:`plan_team_path`."""
    retimed = serial_schedule(job_chains(problem), entry_order(problem, policies))
    if retimed.makespan >= max(p.finish_time for p in policies):
        return policies
    return tuple(policy_from_starts(r, row) for r, row in zip(problem.robots, retimed.starts, strict=True))


def refuse_bodies_with_team(space: cs.CoordinationSpace, solver: str) -> None:
    """Raise :class:`InputError` when robots with bodies could meet: the team's re-timing
    moves stays and does not keep bodies apart."""
    if space.collisions is not None and len(space.collisions.a):
        raise InputError(
            f"the {solver} solver keeps robots with bodies apart only along its own path, which named operators "
            "(skills, shifts, counts) re-time: plan the workspace, whose plan graph keeps bodies apart under any timing"
        )


def plan_team_path(
    problem: Problem, policies: Sequence[Policy], *, bound: LowerBound, solver: str, stats: dict
) -> Plan:
    """Named operators: the plan of a coordination-space path re-timed in its order of
    entering segments by the team's serial schedule (skills, counts, shifts, switch time).

    The re-timed plan is the result even when it is later than the path: the path itself
    may ignore shifts, switch times, or need an operator to change hands in mid-stay.

    Raises
    ------
    NoPlanFoundError
        When, in that order, some stay finds no compatible operators on shift (another order
        may still fit: try the exact solver).
    """
    try:
        plan = retime_policies(problem, policies, solver=solver, stats=stats)
    except InfeasibleError as error:
        raise NoPlanFoundError(f"{solver}: the path's order of stays does not fit the operators' shifts ({error}); try exact") from error
    return replace(plan, lower_bound=min(max(bound.value, plan.lower_bound), plan.makespan), stats={**plan.stats, "bound": bound.name if bound.value >= plan.lower_bound else plan.stats["bound"]})


def solve_rrt(
    problem: Problem,
    *,
    time_limit: float = 10.0,
    seed: int = 0,
    samples: int = 25_000,
    steer: float | None = None,
    gamma: float | None = None,
    goal_bias: float = 0.05,
    metric: str = "time",
    edge_test: str = "exact",
    smooth: bool = True,
    connect: int = 32,
    on_tree: Callable[[Tree, np.ndarray | None], None] | None = None,
    progress: Callable[[Progress], None] | None = None,
) -> Plan:
    """Plan with Attention RRT* in the coordination space; see :func:`rrt_star` for options.

    ``smooth`` shortcuts the found path with straight edges that pass the exact edge test,
    then re-times it (:func:`_retime`). ``on_tree(tree, path)`` receives the final tree and
    the path found in it (before smoothing), e.g. to save them for plotting. With named
    operators the path, smoothed or not, is always re-timed by the team's serial schedule
    (:func:`plan_team_path`), which also handles a switch time.

    Raises
    ------
    NoPlanFoundError
        When the tree never reaches the goal; the message says how close it got.
    """
    require_operators(problem)
    compile_kernel()
    team = named_operators(problem)
    if problem.switch_time > 0 and not team:
        raise InputError("the rrt solver has no notion of named operators; it needs switch_time 0 (use exact or greedy)")
    if metric not in METRICS or edge_test not in EDGE_TESTS:
        raise InputError(f"rrt: metric must be one of {METRICS} and edge test one of {EDGE_TESTS}")
    if samples < 1 or connect < 1 or not 0.0 <= goal_bias <= 1.0 or (steer is not None and not steer > 0):
        raise InputError("rrt: the samples and connect must be >= 1, the goal bias in [0, 1], the steering length > 0")
    started = time.monotonic()
    space = cs.coordination_space(problem)
    if team:
        refuse_bodies_with_team(space, "rrt")
    bound = team_lower_bound(problem) if team else problem_lower_bound(problem)
    rng = np.random.default_rng(seed)

    def report(sample: int, seconds: float, cost: float) -> None:
        if progress and metric == "time":
            progress(Progress("rrt", seconds, cost, bound.value))

    result = rrt_star(
        space, samples=samples, steer=steer, gamma=gamma, goal_bias=goal_bias, metric=metric,
        edge_test=edge_test, rng=rng, time_limit=time_limit, connect=connect, progress=report,
    )
    if on_tree is not None:
        on_tree(result.tree, result.path)
    if result.path is None:
        total = float(cs.edge_times(space, space.start, space.goal[None])[0])
        raise NoPlanFoundError(
            f"rrt: no path to the goal after {result.samples} samples and {time.monotonic() - started:.1f} s; "
            f"the tree got within {result.closest_to_goal:.3f} {'s' if metric == 'time' else 'units'} of the goal "
            f"({100 * (1 - result.closest_to_goal / total):.0f}% of the way); try more samples or a longer time limit"
        )
    path = result.path
    if smooth:
        path = shortcut(space, path, rng=rng, metric=metric)
    policies = cs.path_to_policies(space, path)
    shortcut_makespan = max(p.finish_time for p in policies)
    stats = {
        "seconds": round(time.monotonic() - started, 4),
        "samples": result.samples,
        "tree_size": result.tree.size,
        "first_solution_seconds": result.first_solution_seconds,
        "first_solution_sample": result.first_solution_sample,
        "best_cost_history": [list(h) for h in result.history],
        "tree_cost": result.cost,
        "shortcut_makespan": shortcut_makespan,
        "metric": metric,
        "edge_test": edge_test,
        "bound": bound.name,
    }
    if team:
        return plan_team_path(problem, policies, bound=bound, solver="rrt", stats=stats)
    # Re-timing keeps the order in which robots take operators, not the order in which they
    # pass each other: robots with bodies keep the shortcut path's timing.
    if smooth and space.collisions is None:
        retimed = _retime(problem, policies)
        # The re-timed path must pass the exact edge test like any other path.
        if cs.path_is_free(space, cs.policies_to_path(retimed)):
            policies = retimed
        else:  # pragma: no cover - serial schedules respect capacity
            logger.warning("re-timed RRT* path failed the exact edge test; keeping the shortcut path")
    stats["seconds"] = round(time.monotonic() - started, 4)
    return plan_from_policies(problem, policies, lower_bound=bound.value, status="feasible", solver="rrt", stats=stats)
