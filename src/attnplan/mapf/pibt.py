"""PIBT: one step of all robots (a successor configuration) under LaCAM's constraints.

Priority Inheritance with Backtracking (Okumura, Machida, Defago and Tamura, "Priority
Inheritance with Backtracking for Iterative Multi-agent Path Finding", Artificial
Intelligence 2022): robots choose their next vertex in priority order, best first; a robot
that wants an occupied vertex pushes its occupant, which inherits its priority and must move
first, and a push that fails is undone so the pusher tries its next option. Here it has
LaCAM3's swap operation (Okumura, "Engineering LaCAM*: Towards Real-time, Large-scale, and
Near-optimal Multi-agent Pathfinding", AAMAS 2024): in a corridor a robot retreats and pulls
the one it faces instead of pushing it into a dead end. It refuses, besides vertex and swap
conflicts, crossing diagonals and rotations (``_follows_back``; see ``discrete``).

All of it is compiled with numba (``cache=True``); ``next_configuration`` is what LaCAM calls.
The kernels call only kernels of this file (numba's cache does not notice a change to a
compiled function of another file).
"""

from __future__ import annotations

import numpy as np
from numba import njit

PUSH_BUDGET = 32  # pushes per robot and configuration before PIBT gives up (see _pibt)


@njit(cache=True)
def _next_random(rng):
    """xorshift64*: a uniform float in [0, 1); the state lives in rng[0] so runs are seeded."""
    x = rng[0]
    x ^= x >> np.uint64(12)
    x ^= x << np.uint64(25)
    x ^= x >> np.uint64(27)
    rng[0] = x
    return float((x * np.uint64(2685821657736338717)) >> np.uint64(11)) / 9007199254740992.0


@njit(cache=True)
def _crosses(a, u, q_to, occupied_now, xs, ys, index):
    """Would a diagonal move a -> u cross a robot moving along the other diagonal of its 2x2 block?"""
    if xs[a] == xs[u] or ys[a] == ys[u]:
        return False
    side1 = index[ys[a], xs[u]]
    side2 = index[ys[u], xs[a]]
    j = occupied_now[side1]
    if j != -1 and q_to[j] == side2:
        return True
    j = occupied_now[side2]
    return j != -1 and q_to[j] == side1


@njit(cache=True)
def _sorted_candidates(i, a, out, degree, neighbours, dist, occupied_now, rng):
    """Write robot i's options from vertex a into ``out`` (stay and moves), best first; return how many."""
    m = degree[a] + 1
    keys = np.empty(m)
    for c in range(m):
        u = a if c == 0 else neighbours[a, c - 1]
        # Closer to the goal first, ties broken by chance. (Preferring free cells among equals
        # made LaCAM's first solutions 5-10x longer on dense maps: robots stop pushing through.)
        key = dist[i, u] + 0.5 * _next_random(rng)
        b = c - 1
        while b >= 0 and keys[b] > key:  # insertion sort: at most 9 options
            keys[b + 1] = keys[b]
            out[b + 1] = out[b]
            b -= 1
        keys[b + 1] = key
        out[b + 1] = u
    return m


@njit(cache=True)
def _passable(v_pusher, v_puller, neighbours, degree, occupied_now, goals):
    """Exits of v_puller other than v_pusher and dead ends where a robot sits on its goal, and one of them."""
    exits, other = 0, -1
    for c in range(degree[v_puller]):
        u = neighbours[v_puller, c]
        j = occupied_now[u]
        if u == v_pusher or (degree[u] == 1 and j != -1 and goals[j] == u):
            continue
        exits += 1
        other = u
    return exits, other


@njit(cache=True)
def _swap_required(pusher, puller, v_pusher, v_puller, neighbours, degree, dist, occupied_now, goals):
    """Would pushing ``puller`` ahead of ``pusher`` only end in a dead end (so they must trade places)?"""
    for _ in range(neighbours.shape[0]):
        if dist[pusher, v_puller] >= dist[pusher, v_pusher]:
            break
        exits, other = _passable(v_pusher, v_puller, neighbours, degree, occupied_now, goals)
        if exits >= 2:
            return False  # a side branch to step into: PIBT's pushing does it
        if exits <= 0:
            break
        v_pusher, v_puller = v_puller, other
    return dist[puller, v_pusher] < dist[puller, v_puller] and \
        (dist[pusher, v_pusher] == 0 or dist[pusher, v_puller] < dist[pusher, v_pusher])


@njit(cache=True)
def _swap_possible(v_pusher, v_puller, neighbours, degree, occupied_now, goals):
    """Pulling backwards from v_puller, is there a branch where the two robots can pass?"""
    origin = v_pusher
    for _ in range(neighbours.shape[0]):
        if v_puller == origin:
            return False
        exits, other = _passable(v_pusher, v_puller, neighbours, degree, occupied_now, goals)
        if exits >= 2:
            return True
        if exits <= 0:
            return False
        v_pusher, v_puller = v_puller, other
    return False


@njit(cache=True)
def _swap_partner(i, best, q_from, q_to, neighbours, degree, dist, occupied_now, goals):
    """The robot that robot i should pull behind it instead of pushing (LaCAM3's swap), or -1.

    In a corridor, two robots that each need the other's side cannot pass by pushing: PIBT
    would push one into the dead end forever. Instead i retreats and pulls j into its cell,
    step after step, until a branch lets them pass (Okumura, AAMAS 2024, the swap operation).
    """
    a = q_from[i]
    if best == a:
        return -1
    j = occupied_now[best]
    if j != -1 and q_to[j] == -1 and \
            _swap_required(i, j, a, best, neighbours, degree, dist, occupied_now, goals) and \
            _swap_possible(best, a, neighbours, degree, occupied_now, goals):
        return j
    # the "clear" case: a robot behind i must get past i, which is heading where it came from
    for c in range(degree[a]):
        u = neighbours[a, c]
        k = occupied_now[u]
        if k != -1 and best != q_from[k] and \
                _swap_required(k, i, a, best, neighbours, degree, dist, occupied_now, goals) and \
                _swap_possible(best, a, neighbours, degree, occupied_now, goals):
            return k
    return -1


@njit(cache=True)
def _follows_back(k, a, q_from, q_to, occupied_now):
    """Would following robot k close a rotation back into vertex ``a``? Walk the chain of
    robots that move into the cell the next one leaves; True when it reaches ``a``.

    A rotation (robots moving into each other's cells in a cycle at one step) is allowed in
    discrete MAPF but no timing of the temporal plan graph can keep it, so it is a conflict.
    """
    w = k
    for _ in range(q_from.size):
        v = q_to[w]
        if v == -1 or v == q_from[w]:
            return False  # the chain ends in a robot that stays (or has not chosen yet)
        if v == a:
            return True
        w = occupied_now[v]
        if w == -1:
            return False  # it ends in a cell that was free
    return True  # longer than every robot: a cycle not through a (be safe)


@njit(cache=True)
def _enter_frame(frames, depth, i, q_from, q_to, neighbours, degree, dist, occupied_now, goals, rng, fenced, fence):
    """Set up robot i's frame: its options best first, reversed when it should pull a robot
    (not a fenced one into a fenced vertex: it could not follow, and i would retreat for ever)."""
    frames[depth, 0] = i
    frames[depth, 1] = 0
    m = _sorted_candidates(i, q_from[i], frames[depth, 5:], degree, neighbours, dist, occupied_now, rng)
    frames[depth, 2] = m
    partner = _swap_partner(i, frames[depth, 5], q_from, q_to, neighbours, degree, dist, occupied_now, goals)
    if partner != -1 and fenced[partner] and fence[q_from[i]]:
        partner = -1
    frames[depth, 4] = partner
    if partner != -1:
        frames[depth, 5: 5 + m] = frames[depth, 5: 5 + m][::-1].copy()


@njit(cache=True)
def _pibt(first, neighbours, degree, xs, ys, index, dist, goals, q_from, q_to, occupied_now, occupied_next,
          rng, frames, journal, work, fenced, fence):
    """Give robot ``first`` its next vertex, pushing (priority inheritance) robots in its way.

    PIBT is recursive; this runs it with an explicit stack (``frames``: robot, options tried,
    option count, journal mark, swap partner, options) because deep recursion in compiled
    code is fragile. Every assignment is journalled, and a push that fails is undone with
    everything it assigned downstream, so those robots choose again later instead of being
    stuck in place. Undoing makes the search exponential in the worst case, so it may push at
    most ``work[0]`` robots (shared by one configuration); past that it gives up. A robot
    with ``fenced[i]`` never moves onto a vertex with ``fence[v]`` (nor is pushed there).
    Returns whether the robot got a vertex.
    """
    depth = 0
    _enter_frame(frames, 0, first, q_from, q_to, neighbours, degree, dist, occupied_now, goals, rng, fenced, fence)
    size = journal[0]  # journal[0] is its length, entries from journal[1]
    returned = -1  # -1: entering a frame, 0 / 1: the pushed robot failed / succeeded
    while depth >= 0:
        i = frames[depth, 0]
        a = q_from[i]
        if returned == 0:
            mark = frames[depth, 3]
            while size > mark:  # undo this robot's choice and all the failed push assigned
                j = journal[size]
                size -= 1
                if occupied_next[q_to[j]] == j:
                    occupied_next[q_to[j]] = -1
                q_to[j] = -1
            frames[depth, 1] += 1  # and try the next option
        if returned != 1:
            returned = -1
            pushed = False
            while frames[depth, 1] < frames[depth, 2]:
                u = frames[depth, 5 + frames[depth, 1]]
                k = occupied_now[u]
                if occupied_next[u] != -1 or (k != -1 and k != i and q_to[k] == a) or (u != a and fenced[i] and fence[u]) or \
                        _crosses(a, u, q_to, occupied_now, xs, ys, index) or \
                        (u != a and k != -1 and k != i and q_to[k] != -1 and _follows_back(k, a, q_from, q_to, occupied_now)):
                    frames[depth, 1] += 1  # vertex conflict, swap, crossing diagonals or rotation
                    continue
                frames[depth, 3] = size
                occupied_next[u] = i
                q_to[i] = u
                size += 1
                journal[size] = i
                if k == -1 or k == i or q_to[k] != -1:
                    returned = 1
                    break
                work[0] -= 1
                if work[0] < 0:
                    journal[0] = size
                    return False  # too much backtracking: LaCAM tries other constraints instead
                depth += 1  # push robot k out of the way first
                _enter_frame(frames, depth, k, q_from, q_to, neighbours, degree, dist, occupied_now, goals, rng, fenced, fence)
                pushed = True
                break
            if pushed:
                continue
        if returned == 1:
            # Robot i has its vertex. If it retreated with its first (reversed) option, pull
            # its partner into the cell it leaves.
            partner = frames[depth, 4]
            if frames[depth, 1] == 0 and partner != -1 and q_to[partner] == -1 and occupied_next[a] == -1 \
                    and not (fenced[partner] and fence[a]) \
                    and q_to[i] != q_from[partner] and not _crosses(q_from[partner], a, q_to, occupied_now, xs, ys, index) \
                    and not _follows_back(i, q_from[partner], q_from, q_to, occupied_now):
                occupied_next[a] = partner
                q_to[partner] = a
                size += 1
                journal[size] = partner
            depth -= 1
            continue  # success travels up the whole chain
        # Every option failed, staying included: the pusher wants this cell (it will try
        # elsewhere) or a constrained robot took it.
        returned = 0
        depth -= 1
    journal[0] = size
    return returned == 1


@njit(cache=True)
def next_configuration(neighbours, degree, xs, ys, index, dist, goals, q_from, q_to, order, occupied_now,
                       occupied_next, rng, fenced, fence):
    """Fill q_to (-1 = free, else a constraint) with a conflict-free successor of q_from in
    which no robot with ``fenced[i]`` has moved onto a vertex with ``fence[v]`` (a robot
    that may not enter a dangerous cell without an operator: lifelong planning; LaCAM
    fences none).

    ``occupied_now`` and ``occupied_next`` are all -1 on entry and on exit (reused buffers).
    Returns False when the constraints conflict or PIBT cannot place every robot.
    """
    robots = q_from.size
    for i in range(robots):
        occupied_now[q_from[i]] = i
    ok = True
    for i in range(robots):
        v = q_to[i]
        if v == -1:
            continue
        j = occupied_now[v]
        if occupied_next[v] != -1 or (j != -1 and j != i and q_to[j] == q_from[i]) or \
                _crosses(q_from[i], v, q_to, occupied_now, xs, ys, index) or \
                (v != q_from[i] and j != -1 and j != i and q_to[j] != -1 and _follows_back(j, q_from[i], q_from, q_to, occupied_now)):
            ok = False  # constraints that conflict, or rotate robots into each other's cells
            break
        occupied_next[v] = i
    if ok:
        frames = np.empty((robots, 5 + neighbours.shape[1] + 1), np.int32)
        journal = np.zeros(robots + 1, np.int32)
        work = np.array([PUSH_BUDGET * robots], np.int64)
        for i in order:
            if q_to[i] == -1 and not _pibt(i, neighbours, degree, xs, ys, index, dist, goals, q_from, q_to,
                                           occupied_now, occupied_next, rng, frames, journal, work, fenced, fence):
                ok = False
                break
    for i in range(robots):
        occupied_now[q_from[i]] = -1
        if q_to[i] != -1:
            occupied_next[q_to[i]] = -1
    return ok


def hold(here: np.ndarray, q_to: np.ndarray, stay: np.ndarray, vertices: int) -> np.ndarray:
    """The step with robots in ``stay`` standing still, and every robot whose next cell is
    held by one standing still too (to a fixed point): the moves kept are a subset of a
    conflict-free step, so they stay conflict-free (a plain Python helper, not a kernel)."""
    q = np.where(stay, here, q_to).astype(np.int64)
    occupant = np.full(vertices, -1, np.int64)
    occupant[here] = np.arange(here.size)
    while True:
        j = occupant[q]
        blocked = (q != here) & (j >= 0) & (j != np.arange(here.size))
        blocked &= q[np.maximum(j, 0)] == here[np.maximum(j, 0)]
        if not blocked.any():
            return q
        q = np.where(blocked, here, q)
