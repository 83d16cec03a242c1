"""The receding-horizon planner of a lifelong run: tasks to robots, and each tick's step.

Every tick (H = W = 1 s: PIBT plans one step ahead and it is committed at once; a tick is
LoRR's planning period) the planner
- gives each robot without a task the revealed, unassigned task whose first errand is
  nearest (``assign``; ``first come`` for baseline (c): the oldest task);
- asks operators for robots about to enter a dangerous cell, through the execution's
  attention arbiter (skills, counts, shifts, switch times: the runtime rules, in one place);
- plans the step of all robots with PIBT (``mapf.pibt``), in which a robot outside the
  zones and holding no operator may not enter a dangerous cell (it waits at the boundary,
  and others plan around it); robots inside a zone move first, so they give their
  operators back soon.
Operator-unaware planning (baseline (b)) fences nobody: the executor's arbiter then holds
robots at the boundary, and the robots behind them, when no operator is free.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from ..mapf.graph import UNREACHED, Graph, distance_tables
from ..mapf.pibt import hold, next_configuration

# Distance rows kept per goal cell: (rows x free cells x 4 bytes) stays under ~1 GB on the
# largest LoRR maps, and the robots' goals and the pool's first errands fit.
MAX_CACHED_BYTES = 1 << 30


class Distances:
    """Steps from every vertex to a goal vertex, through the zones or around them
    (``around``: dangerous vertices left out, the goal excepted), computed once per goal
    (breadth-first, in batches) and kept in a least-recently-used cache."""

    def __init__(self, graph: Graph, danger: np.ndarray) -> None:
        self.graph = graph
        self.rows: OrderedDict[tuple[int, bool], np.ndarray] = OrderedDict()
        self.limit = max(64, MAX_CACHED_BYTES // (4 * max(1, len(graph.xs))))
        # The graph without its dangerous vertices: each vertex's safe neighbours first.
        safe = np.where(graph.neighbours >= 0, ~danger[np.maximum(graph.neighbours, 0)], False)
        order = np.argsort(~safe, axis=1, kind="stable")
        self.safe_neighbours = np.where(np.take_along_axis(safe, order, 1), np.take_along_axis(graph.neighbours, order, 1), -1).astype(np.int32)
        self.safe_degree = safe.sum(axis=1).astype(np.int32)
        self.safe_degree[danger] = 0  # nothing leads on from a dangerous vertex
        self.danger = danger

    def ensure(self, goals, around: bool = False) -> None:
        """Compute the rows of ``goals`` not cached yet, in one batch."""
        missing = sorted({int(g) for g in goals} - {g for g, a in self.rows if a == around})
        graph = self.graph
        neighbours, degree = (self.safe_neighbours, self.safe_degree) if around else (graph.neighbours, graph.degree)
        for k in range(0, len(missing), 256):
            batch = np.asarray(missing[k : k + 256], np.int32)
            table = distance_tables(neighbours, degree, batch) if not around else self._around(batch)
            for g, row in zip(batch.tolist(), table):
                self.rows[g, around] = row
        while len(self.rows) > self.limit:
            self.rows.popitem(last=False)

    def _around(self, goals: np.ndarray) -> np.ndarray:
        """Distances avoiding dangerous vertices; none to a dangerous goal (there is no way
        around entering its zone)."""
        out = distance_tables(self.safe_neighbours, self.safe_degree, goals)
        out[self.danger[goals]] = UNREACHED
        return out

    def row(self, goal: int, around: bool = False) -> np.ndarray:
        key = (goal, around)
        row = self.rows.get(key)
        if row is None:
            self.ensure((goal,), around)
            row = self.rows[key]
        self.rows.move_to_end(key)
        return row


class StepPlanner:
    """PIBT over the whole fleet, one tick at a time, with the fence at the zones."""

    def __init__(self, graph: Graph, danger: np.ndarray, robots: int, seed: int) -> None:
        self.graph, self.danger = graph, danger
        self.distances = Distances(graph, danger)
        self.dist = np.zeros((robots, len(graph.xs)), np.int32)
        self.goal_of_row = np.full(robots, -1, np.int64)
        self.key_of_row = np.full(robots, -1, np.int64)  # 2 * goal + around
        self.buffers = np.full(len(graph.xs), -1, np.int32), np.full(len(graph.xs), -1, np.int32)
        self.rng = np.random.default_rng(seed)
        self.pibt_rng = np.array([self.rng.integers(1, 2**63)], np.uint64)

    def set_goals(self, goals: np.ndarray, around: np.ndarray | None = None) -> None:
        """Robot i heads for vertex goals[i] (its own cell when it has nothing to do), around
        the zones where ``around[i]``."""
        around = np.zeros(goals.size, bool) if around is None else around
        keys = 2 * goals + around
        changed = np.nonzero(keys != self.key_of_row)[0]
        if changed.size:
            for flag in (False, True):
                subset = changed[around[changed] == flag]
                if subset.size:
                    self.distances.ensure(goals[subset], flag)
            for i in changed.tolist():
                self.dist[i] = self.distances.row(int(goals[i]), bool(around[i]))
            self.goal_of_row[changed] = goals[changed]
            self.key_of_row[changed] = keys[changed]

    def detour_pays(self, here: np.ndarray, goals: np.ndarray, allowance: float = 1.0, extra: float = 0.0) -> np.ndarray:
        """Per robot: whether going around the zones is at most ``1 + allowance`` times the
        way through plus 5 steps, or the way through plus ``extra`` (the expected wait for an
        operator): then a robot without an operator goes around rather than waiting for one."""
        out = np.zeros(here.size, bool)
        for g in np.unique(goals).tolist():
            mine = np.nonzero(goals == g)[0]
            through = self.distances.row(g)[here[mine]]
            around = self.distances.row(g, True)[here[mine]]
            out[mine] = (around < UNREACHED) & (around <= np.maximum(through * (1 + allowance) + 5, through + extra))
        return out

    def next_cells(self, here: np.ndarray) -> np.ndarray:
        """Per robot, the neighbour vertex nearest its goal (itself when at its goal): where
        it would go if nobody were in the way."""
        graph = self.graph
        options = graph.neighbours[here]  # (robots, moves), -1 padded
        rows = np.arange(here.size)[:, None]
        d = np.where(options >= 0, self.dist[rows, np.maximum(options, 0)], UNREACHED)
        best = options[np.arange(here.size), np.argmin(d, axis=1)]
        at_goal = self.dist[np.arange(here.size), here] == 0
        return np.where(at_goal | (best < 0), here, best)

    def step(self, here: np.ndarray, order: np.ndarray, fenced: np.ndarray) -> np.ndarray:
        """A conflict-free next configuration (vertex per robot)."""
        graph = self.graph
        q_to = np.full(here.size, -1, np.int32)
        goals = self.goal_of_row.astype(np.int32)
        ok = next_configuration(graph.neighbours, graph.degree, graph.xs, graph.ys, graph.index, self.dist, goals,
                                here.astype(np.int32), q_to, order.astype(np.int32), self.buffers[0], self.buffers[1],
                                self.pibt_rng, fenced, self.danger)
        if ok:
            return q_to.astype(np.int64)
        # PIBT gave up (its push budget): the robots it placed move, the others wait, and so
        # does every robot that would move into the cell of one that waits.
        waits = q_to < 0
        return hold(here, np.where(waits, here, q_to), waits, len(graph.xs))


def stay_estimate(planner: StepPlanner, entry: int, goal: int, limit: int = 10_000) -> int:
    """Ticks a robot entering dangerous vertex ``entry`` stays in danger on its way to
    ``goal`` at full speed: the shortest path's run of dangerous cells (for the shifts)."""
    graph, danger = planner.graph, planner.danger
    row = planner.distances.row(goal)
    v, ticks = entry, 1
    while danger[v] and row[v] > 0 and ticks < limit:
        options = graph.neighbours[v, : graph.degree[v]]
        v = int(options[np.argmin(row[options])])
        ticks += 1
    return ticks
