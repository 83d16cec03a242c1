"""LaCAM: a depth-first search over configurations whose successors PIBT generates lazily.

LaCAM (Okumura, "LaCAM: Search-Based Algorithm for Quick Multi-Agent Pathfinding", AAAI 2023):
each configuration (one vertex per robot) keeps a queue of constraints (robots pinned to
vertices, in priority order); expanding it takes the next constraint and asks PIBT
(``pibt.next_configuration``) for one successor that keeps it. Enumerating every constraint
enumerates every successor, so the search is complete: it proves an instance unsolvable by
exhausting the configurations. A configuration met again goes back on the stack and, as in
LaCAM* (Okumura, "Improving LaCAM for Scalable Eventually Optimal Multi-Agent Pathfinding",
IJCAI 2023), is re-parented when reached in fewer steps, so the plan is the shortest chain
the search has seen. LaCAM*'s search on after the first solution is not done here (see
``discrete``: restarts and ``lns`` use that time instead).
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np

from ..errors import InfeasibleError
from .graph import Graph
from .pibt import next_configuration


class _Node:
    """A configuration with its parent, PIBT priorities and the queue of untried constraints."""

    __slots__ = ("config", "parent", "depth", "successors", "priorities", "order", "constraints")

    def __init__(self, config, parent, priorities):
        self.config = config
        self.parent = parent
        self.depth = 0 if parent is None else parent.depth + 1
        self.successors = []  # configurations reached from this one, for LaCAM*'s rewiring
        self.priorities = priorities
        self.order = np.argsort(-priorities, kind="stable").astype(np.int32)
        # Constraints are (robots, vertices) tuples, tried breadth first: the empty one lets
        # PIBT choose freely; deeper ones pin robots in priority order. Enumerating all of
        # them enumerates every successor, which is what makes LaCAM complete.
        self.constraints = deque([((), ())])


def _rewire(node: _Node, known: _Node) -> None:
    """LaCAM*'s cost update for unit steps: ``known`` is reached sooner through ``node``.

    Breadth first through the explored successors, every configuration keeps the parent that
    reaches it in the fewest steps, so the goal's chain is the shortest the search has seen.
    """
    known.parent, known.depth = node, node.depth + 1
    queue = deque([known])
    while queue:
        here = queue.popleft()
        for nxt in here.successors:
            if here.depth + 1 < nxt.depth:
                nxt.parent, nxt.depth = here, here.depth + 1
                queue.append(nxt)


def lacam_search(graph: Graph, dist: np.ndarray, starts: np.ndarray, goals: np.ndarray,
                 deadline: float, rng: np.random.Generator) -> tuple[np.ndarray | None, dict]:
    """Configurations from starts to goals (array (T+1, robots)), or None at the deadline.

    Raises InfeasibleError when every reachable configuration was explored without the goal.
    """
    robots = len(starts)
    neighbours, degree = graph.neighbours, graph.degree
    buffers = np.full(len(graph.xs), -1, np.int32), np.full(len(graph.xs), -1, np.int32)
    pibt_rng = np.array([rng.integers(1, 2**63)], np.uint64)
    unfenced, no_fence = np.zeros(robots, np.bool_), np.zeros(len(graph.xs), np.bool_)  # LaCAM's robots may go anywhere
    # Initial priorities only break ties (all in [0, 1)): robots farther from their goal first.
    start_dist = dist[np.arange(robots), starts].astype(float)
    priorities = start_dist / (start_dist.max() + 1.0)
    root = _Node(starts.copy(), None, priorities)
    goal_key = goals.tobytes()
    explored = {starts.tobytes(): root}
    stack = [root]
    generated = failed = 0
    found = None
    while stack:
        node = stack[-1]
        if node.config.tobytes() == goal_key:
            found = node
            break
        if generated % 64 == 0 and time.perf_counter() > deadline:
            break
        if not node.constraints:
            stack.pop()
            continue
        who, where = node.constraints.popleft()
        depth = len(who)
        if depth < robots:
            robot = int(node.order[depth])
            v = int(node.config[robot])
            options = [v] + [int(u) for u in neighbours[v, : degree[v]]]
            rng.shuffle(options)
            for u in options:
                node.constraints.append((who + (robot,), where + (u,)))
        q_to = np.full(robots, -1, np.int32)
        if depth:
            q_to[list(who)] = where
        generated += 1
        if not next_configuration(neighbours, degree, graph.xs, graph.ys, graph.index, dist, goals, node.config,
                                  q_to, node.order, buffers[0], buffers[1], pibt_rng, unfenced, no_fence):
            failed += 1
            continue
        key = q_to.tobytes()
        known = explored.get(key)
        if known is not None:
            node.successors.append(known)
            if node.depth + 1 < known.depth:
                _rewire(node, known)
            # Back onto the stack (LaCAM): its untried constraints are where new successors are.
            stack.append(known)
            continue
        # PIBT's dynamic priorities: a robot away from its goal gains one per step, one at its
        # goal drops back to its tie-breaker; this is what breaks PIBT's livelocks.
        at_goal = q_to == goals
        new_priorities = np.where(at_goal, node.priorities - np.floor(node.priorities), node.priorities + 1.0)
        child = _Node(q_to, node, new_priorities)
        node.successors.append(child)
        explored[key] = child
        stack.append(child)
    stats = {"lacam_configurations": len(explored), "lacam_generated": generated, "lacam_failed": failed}
    if found is None:
        if not stack:
            raise InfeasibleError("no collision-free plan exists: LaCAM explored every reachable configuration")
        return None, stats
    configs = []
    while found is not None:
        configs.append(found.config)
        found = found.parent
    return np.array(configs[::-1], np.int32), stats
