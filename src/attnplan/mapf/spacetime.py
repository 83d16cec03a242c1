"""Space-time A*: one robot's earliest arrival around the fixed paths of the others.

A* over (vertex, step) states against a reservation table of the other robots' paths, as in
cooperative pathfinding (Silver, "Cooperative Pathfinding", AIIDE 2005); here with the
conflicts of ``discrete`` (vertex, swap, crossing diagonals, rotations: ``_rotates``) and the
operators' capacity as a resource: at most ``operators`` robots may need one at a step,
or, with ``soft`` (the operators' repair), the path minimises the steps over capacity first.
The large-neighbourhood search (``lns``) and the operators' repair (``repair``) re-plan
robots with it one after another.

The tables it reads are written here too: ``write_path`` marks a robot's path in the
occupancy table, ``supervision`` adds a path's steps that need an operator to the load per
step. The kernels are compiled with numba (``cache=True``) and call only kernels of this file
(numba's cache does not notice a change to a compiled function of another file).
"""

from __future__ import annotations

import heapq

import numpy as np
from numba import njit


@njit(cache=True)
def _rotates(occupancy, position, now, nxt, j, v):
    """Would a robot leaving v follow robot j into j's cell and close a cycle back into v?
    The chain of robots moving into the cell the next one leaves, by the table."""
    w = j
    for _ in range(position.shape[1]):
        here, there = position[now, w], position[nxt, w]
        if there == -1 or there == here:
            return False  # it stays (or is being re-planned: it checks when it is)
        if there == v:
            return True
        w = occupancy[now, there]
        if w == -1:
            return False
    return True


@njit(cache=True)
def space_time_astar(robot, start, goal, occupancy, position, horizon, to_goal, neighbours, degree, xs, ys,
                     index, parent, seen, stamp, max_expansions, danger, supervised, operators, soft):
    """Earliest-arrival path of one robot around the others, arriving no later than ``horizon``.

    ``supervised[t]`` robots need an operator during step t -> t + 1 (zero beyond the array):
    a step of this robot that needs one too (``_needs_operator``) is taken only while fewer
    than ``operators`` do; with ``soft``, it may be taken anyway, and the path minimises the
    number of such steps first, then its arrival.

    ``occupancy[t, v]`` is the robot in vertex v after t steps (-1 free; this robot's own entries
    already cleared); beyond the last row every robot stays where the last row has it. The robot
    must arrive after the last step another robot is on its goal and then stays there. Returns
    the vertices after 0..arrival steps, empty when there is none within the horizon.
    ``parent`` and ``seen`` are scratch arrays of at least (horizon + 1) * vertices entries.
    After ``max_expansions`` states the search gives up (also empty): inside the neighbourhood
    search a cheap failure is worth more than an expensive success.
    """
    n = neighbours.shape[0]
    scale = np.int64(horizon + 2) * 4  # above any f, so overloads order first
    last_row = occupancy.shape[0] - 1
    last_other = -1
    for t in range(last_row + 1):
        if occupancy[t, goal] != -1:
            last_other = t
    empty = np.empty(0, np.int32)
    if last_other == last_row or max(to_goal[start], last_other + 1) > horizon:
        return empty
    heap = [(np.int64(max(to_goal[start], last_other + 1)), np.int64(0), np.int64(start), np.int64(0))]
    seen[start] = stamp
    expansions = 0
    while heap:
        _, neg_t, v, overs = heapq.heappop(heap)
        t = -neg_t
        expansions += 1
        if expansions > max_expansions:
            return empty
        if v == goal and t > last_other:
            path = np.empty(t + 1, np.int32)
            for s in range(t, -1, -1):
                path[s] = v
                if s:
                    v = parent[s * n + v]
            return path
        t2 = t + 1
        if t2 > horizon:
            continue
        now = min(t, last_row)
        nxt = min(t2, last_row)
        for c in range(degree[v] + 1):
            u = v if c == 0 else neighbours[v, c - 1]
            # f: steps to the goal, but no arrival before the goal is free for good
            f = max(t2 + to_goal[u], last_other + 1)
            if f > horizon or seen[t2 * n + u] == stamp:
                continue
            if occupancy[nxt, u] != -1:
                continue  # vertex conflict
            over = 0
            if t < supervised.size and supervised[t] >= operators and _needs_operator(danger, v, u, start):
                if not soft:
                    continue  # every operator is busy during this step
                over = 1  # soft (repair): allowed, but each such step counts before time
            if u != v:
                j = occupancy[now, u]
                if j != -1 and occupancy[nxt, v] == j:
                    continue  # swap
                if j != -1 and _rotates(occupancy, position, now, nxt, j, v):
                    continue  # following j would close a rotation back into v (see pibt._follows_back)
                if xs[u] != xs[v] and ys[u] != ys[v]:
                    side1 = index[ys[v], xs[u]]
                    side2 = index[ys[u], xs[v]]
                    j = occupancy[now, side1]
                    if j != -1 and occupancy[nxt, side2] == j:
                        continue  # crossing diagonals
                    j = occupancy[now, side2]
                    if j != -1 and occupancy[nxt, side1] == j:
                        continue
            seen[t2 * n + u] = stamp
            parent[t2 * n + u] = v
            # every step costs one, so f = t + h; among equal f the deeper state first; when
            # soft, overloads come first (counted along the path that reached the state)
            excess = overs + over
            heapq.heappush(heap, (np.int64(excess * scale + f), np.int64(-t2), np.int64(u), np.int64(excess)))
    return empty


@njit(cache=True)
def _needs_operator(danger, v, u, start):
    """Whether a step from vertex v to u (u = v: a wait) needs an operator: a move touching a
    dangerous cell, or a wait in one, its start included (a robot parked in danger is watched
    from t = 0: docs/glossary.md). A robot at its goal for good is past its route: no wait
    there. (``start`` is kept for the callers' signature.)"""
    if u != v:
        return danger[u] or danger[v]
    return danger[v]


@njit(cache=True)
def supervision(path, danger, load, value):
    """Add ``value`` to ``load[t]`` for each step t -> t + 1 of ``path`` (held at its end after
    its arrival) that needs an operator: a move touching a dangerous cell, or a wait in one,
    before the first move too (``needs_operator`` of ``mapf.fixed``, in steps). A robot that
    never moves is at its goal from the start: it needs nobody."""
    moves = False
    for t in range(path.size - 1):
        if path[t + 1] != path[t]:
            moves = True
            break
    for t in range(path.size - 1):
        v, u = path[t], path[t + 1]
        if u != v:
            if danger[u] or danger[v]:
                load[t] += value
        elif moves and danger[v]:
            load[t] += value


@njit(cache=True)
def write_path(occupancy, where, path, robot, value):
    """Mark (value = robot) or clear (value = -1) a robot's path, held at its end, in the table
    (``occupancy[t, vertex]``: the robot there) and in ``where[t, robot]`` (its vertex)."""
    for t in range(occupancy.shape[0]):
        occupancy[t, path[min(t, path.size - 1)]] = value
        where[t, robot] = -1 if value == -1 else path[min(t, path.size - 1)]
