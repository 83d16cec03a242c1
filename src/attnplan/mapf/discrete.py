"""Discrete multi-agent path finding on grids: LaCAM over PIBT, then large-neighbourhood search.

Robots move in synchronous unit steps on a 4- or 8-connected grid (every move, straight or
diagonal, takes one step; a wait is a step too). Two robots conflict at a step when they are in
one cell (vertex), exchange cells (swap), or, on 8-connected grids, move along the two
diagonals of one 2x2 block (crossing). Moving into a cell that its occupant leaves in the same
step (following) is allowed: a temporal plan graph serialises it when the plan is timed. A
cycle of following robots (a rotation) is a conflict: no timing of the plan graph can keep it
(``_follows_back`` in PIBT and LaCAM's constraints, ``_rotates`` in space-time A*).

The first solution comes from LaCAM (Okumura, AAAI 2023): a depth-first search over
configurations (one cell per robot) whose successors are generated lazily, one at a time,
by PIBT (Okumura et al., AIJ 2022) under a growing set of constraints. LaCAM is complete
(it proves an instance unsolvable by exhausting the configurations) but its first solution
can be far from optimal in dense instances. PIBT here has LaCAM3's swap operation (Okumura,
AAMAS 2024): in a corridor, a robot retreats and pulls the one it faces instead of pushing it
into a dead end. A configuration met again goes back on the stack and, as in LaCAM*
(Okumura, IJCAI 2023), is re-parented when reached in fewer steps, so the plan is the
shortest chain the search has seen. LaCAM*'s search on after the first solution (what makes
it eventually optimal) is not done here: a few LaCAM restarts with fresh random choices and
then large-neighbourhood search (in the style of MAPF-LNS, Li et al. 2021/2022) use that time
instead. The neighbourhood search repeatedly frees a few robots, re-plans them one after
another with space-time A* against the others' fixed paths, and keeps the result when the
makespan, then the sum of costs, improves.

The hot loops (distance tables, a PIBT step, space-time A*) are compiled with numba; the
LaCAM search and the neighbourhood choice stay in Python.
"""

from __future__ import annotations

import heapq
import logging
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ..errors import InfeasibleError, InputError, NoPlanFoundError
from ..workspace.grid import Cell, Grid

log = logging.getLogger(__name__)

UNREACHED = 1 << 30  # distance of a cell from which a goal cannot be reached
RESTART_SHARE = 0.15  # of the time limit, for LaCAM restarts before the neighbourhood search
MAX_RESTARTS = 16
PUSH_BUDGET = 32  # pushes per robot and configuration before PIBT gives up (see _pibt)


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


@dataclass(frozen=True, eq=False)
class _Graph:
    """The free cells of a grid as vertices 0..n-1 with padded neighbour lists (legal moves)."""

    index: np.ndarray      # int32 (height, width): vertex of a cell, -1 when blocked
    xs: np.ndarray         # int32 (n,): cell x of each vertex
    ys: np.ndarray         # int32 (n,)
    neighbours: np.ndarray  # int32 (n, moves): vertices one legal move away, -1 padded
    degree: np.ndarray     # int32 (n,)

    def vertex(self, cell: Cell) -> int:
        return int(self.index[cell[1], cell[0]])

    def cell(self, vertex: int) -> Cell:
        return int(self.xs[vertex]), int(self.ys[vertex])


def _graph(grid: Grid) -> _Graph:
    free = ~grid.blocked
    index = np.full(grid.blocked.shape, -1, np.int32)
    ys, xs = np.nonzero(free)
    index[ys, xs] = np.arange(len(xs), dtype=np.int32)
    moves = grid.moves()
    neighbours = np.full((len(xs), len(moves)), -1, np.int32)
    degree = np.zeros(len(xs), np.int32)

    def free_at(x, y):
        inside = (x >= 0) & (y >= 0) & (x < grid.width) & (y < grid.height)
        out = np.zeros(len(x), bool)
        out[inside] = free[y[inside], x[inside]]
        return out

    rows = np.arange(len(xs))
    for dx, dy in moves:
        nx, ny = xs + dx, ys + dy
        legal = free_at(nx, ny)
        if dx and dy:  # no corner cutting: both side cells of a diagonal move must be free
            legal &= free_at(xs + dx, ys) & free_at(xs, ys + dy)
        at = rows[legal]
        neighbours[at, degree[at]] = index[ny[legal], nx[legal]]
        degree[at] += 1
    return _Graph(index, xs.astype(np.int32), ys.astype(np.int32), neighbours, degree)


@njit(cache=True)
def _distance_tables(neighbours, degree, goals):
    """Steps from every vertex to each goal (breadth-first search from the goal; moves are symmetric)."""
    n = neighbours.shape[0]
    dist = np.full((goals.size, n), UNREACHED, np.int32)
    queue = np.empty(n, np.int32)
    for a in range(goals.size):
        d = dist[a]
        d[goals[a]] = 0
        queue[0] = goals[a]
        head, tail = 0, 1
        while head < tail:
            v = queue[head]
            head += 1
            for k in range(degree[v]):
                u = neighbours[v, k]
                if d[u] == UNREACHED:
                    d[u] = d[v] + 1
                    queue[tail] = u
                    tail += 1
    return dist


# ---------------------------------------------------------------------------------------------
# PIBT: one configuration step under LaCAM's constraints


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
def _enter_frame(frames, depth, i, q_from, q_to, neighbours, degree, dist, occupied_now, goals, rng):
    """Set up robot i's frame: its options best first, reversed when it should pull a robot."""
    frames[depth, 0] = i
    frames[depth, 1] = 0
    m = _sorted_candidates(i, q_from[i], frames[depth, 5:], degree, neighbours, dist, occupied_now, rng)
    frames[depth, 2] = m
    partner = _swap_partner(i, frames[depth, 5], q_from, q_to, neighbours, degree, dist, occupied_now, goals)
    frames[depth, 4] = partner
    if partner != -1:
        frames[depth, 5: 5 + m] = frames[depth, 5: 5 + m][::-1].copy()


@njit(cache=True)
def _pibt(first, neighbours, degree, xs, ys, index, dist, goals, q_from, q_to, occupied_now, occupied_next,
          rng, frames, journal, work):
    """Give robot ``first`` its next vertex, pushing (priority inheritance) robots in its way.

    PIBT is recursive; this runs it with an explicit stack (``frames``: robot, options tried,
    option count, journal mark, swap partner, options) because deep recursion in compiled
    code is fragile. Every assignment is journalled, and a push that fails is undone with
    everything it assigned downstream, so those robots choose again later instead of being
    stuck in place. Undoing makes the search exponential in the worst case, so it may push at
    most ``work[0]`` robots (shared by one configuration); past that it gives up. Returns
    whether the robot got a vertex.
    """
    depth = 0
    _enter_frame(frames, 0, first, q_from, q_to, neighbours, degree, dist, occupied_now, goals, rng)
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
                if occupied_next[u] != -1 or (k != -1 and k != i and q_to[k] == a) or \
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
                _enter_frame(frames, depth, k, q_from, q_to, neighbours, degree, dist, occupied_now, goals, rng)
                pushed = True
                break
            if pushed:
                continue
        if returned == 1:
            # Robot i has its vertex. If it retreated with its first (reversed) option, pull
            # its partner into the cell it leaves.
            partner = frames[depth, 4]
            if frames[depth, 1] == 0 and partner != -1 and q_to[partner] == -1 and occupied_next[a] == -1 \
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
def _configuration(neighbours, degree, xs, ys, index, dist, goals, q_from, q_to, order, occupied_now,
                   occupied_next, rng):
    """Fill q_to (-1 = free, else a constraint) with a conflict-free successor of q_from.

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
                                           occupied_now, occupied_next, rng, frames, journal, work):
                ok = False
                break
    for i in range(robots):
        occupied_now[q_from[i]] = -1
        if q_to[i] != -1:
            occupied_next[q_to[i]] = -1
    return ok


# ---------------------------------------------------------------------------------------------
# LaCAM: depth-first search over configurations with lazily generated successors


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


def _lacam(graph: _Graph, dist: np.ndarray, starts: np.ndarray, goals: np.ndarray,
           deadline: float, rng: np.random.Generator) -> tuple[np.ndarray | None, dict]:
    """Configurations from starts to goals (array (T+1, robots)), or None at the deadline.

    Raises InfeasibleError when every reachable configuration was explored without the goal.
    """
    robots = len(starts)
    neighbours, degree = graph.neighbours, graph.degree
    buffers = np.full(len(graph.xs), -1, np.int32), np.full(len(graph.xs), -1, np.int32)
    pibt_rng = np.array([rng.integers(1, 2**63)], np.uint64)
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
        if not _configuration(neighbours, degree, graph.xs, graph.ys, graph.index, dist, goals, node.config,
                              q_to, node.order, buffers[0], buffers[1], pibt_rng):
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


# ---------------------------------------------------------------------------------------------
# Space-time A* against fixed paths (for the neighbourhood search)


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
def _space_time_astar(robot, start, goal, occupancy, position, horizon, to_goal, neighbours, degree, xs, ys,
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
                    continue  # following j would close a rotation back into v (see _follows_back)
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
    dangerous cell, or a wait in one other than the start (a robot waiting there before it
    first moves is at a segment's boundary; the rare return to the start is counted exactly
    by ``_supervision``). A robot at its goal for good is past its route: no wait there."""
    if u != v:
        return danger[u] or danger[v]
    return danger[v] and v != start


@njit(cache=True)
def _supervision(path, danger, load, value):
    """Add ``value`` to ``load[t]`` for each step t -> t + 1 of ``path`` (held at its end after
    its arrival) that needs an operator: a move touching a dangerous cell, or a wait in one
    after the first move (``needs_operator`` of ``mapf.fixed``, in steps)."""
    moved = False
    for t in range(path.size - 1):
        v, u = path[t], path[t + 1]
        if u != v:
            moved = True
            if danger[u] or danger[v]:
                load[t] += value
        elif moved and danger[v]:
            load[t] += value


@njit(cache=True)
def _write(occupancy, where, path, robot, value):
    """Mark (value = robot) or clear (value = -1) a robot's path, held at its end, in the table
    (``occupancy[t, vertex]``: the robot there) and in ``where[t, robot]`` (its vertex)."""
    for t in range(occupancy.shape[0]):
        occupancy[t, path[min(t, path.size - 1)]] = value
        where[t, robot] = -1 if value == -1 else path[min(t, path.size - 1)]


def _arrivals(paths: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Per robot the step after which it never leaves its goal again (0 if it starts there and stays)."""
    away = paths != goals[None, :]
    last_away = np.where(away.any(axis=0), paths.shape[0] - 1 - np.argmax(away[::-1], axis=0), -1)
    return last_away + 1


def _shortest_walk(graph: _Graph, to_goal: np.ndarray, start: int, rng: np.random.Generator) -> list[int]:
    """One shortest path (vertices) by descending the distance table, ties broken at random."""
    walk = [start]
    v = start
    while to_goal[v] > 0:
        options = [int(u) for u in graph.neighbours[v, : graph.degree[v]] if to_goal[u] == to_goal[v] - 1]
        v = options[int(rng.integers(len(options)))]
        walk.append(v)
    return walk


def _neighbourhood(kind: str, graph: _Graph, dist: np.ndarray, starts: np.ndarray, occupancy: np.ndarray,
                   routes: list[np.ndarray], arrivals: np.ndarray, size: int, rng: np.random.Generator) -> list[int]:
    """Robots to re-plan together.

    ``blocking``: a robot that arrives last (or, by chance, one delayed most) and the robots
    standing on one of its shortest paths near the time it would pass there; ``area``: the
    robots crossing a window around a cell such a robot's path passes; ``random``: any robots.
    """
    robots = len(arrivals)
    makespan = int(arrivals.max())
    if kind == "random":
        return [int(r) for r in rng.choice(robots, min(size, robots), replace=False)]
    latest = np.flatnonzero(arrivals == makespan)
    if rng.random() < 0.3:
        delay = arrivals - dist[np.arange(robots), starts]
        late = np.flatnonzero(delay == delay.max()) if rng.random() < 0.5 else np.flatnonzero(delay > 0)
        if len(late):
            latest = late
    focus = int(rng.choice(latest))
    chosen = [focus]
    last_row = occupancy.shape[0] - 1
    if kind == "blocking":
        walk = _shortest_walk(graph, dist[focus], int(starts[focus]), rng)
        blockers: list[int] = []
        for t, v in enumerate(walk):
            for s in (t, t + 1, t - 1, t + 2):
                if 0 <= s:
                    j = int(occupancy[min(s, last_row), v])
                    if j != -1 and j != focus and j not in blockers:
                        blockers.append(j)
        if len(blockers) > size - 1:
            # keep the earliest blockers mostly, but not always the same ones
            weights = np.linspace(2.0, 1.0, len(blockers))
            picked = rng.choice(len(blockers), size - 1, replace=False, p=weights / weights.sum())
            blockers = [blockers[k] for k in sorted(picked)]
        chosen += blockers
    else:  # area
        t = int(rng.integers(0, max(1, arrivals[focus])))
        route = routes[focus]
        centre = int(route[min(t, route.size - 1)])
        cx, cy = int(graph.xs[centre]), int(graph.ys[centre])
        radius = 2
        window = graph.index[max(0, cy - radius): cy + radius + 1, max(0, cx - radius): cx + radius + 1]
        cells = window[window >= 0]
        rows = occupancy[max(0, t - 3): min(last_row, t + 3) + 1][:, cells]
        near = [int(j) for j in np.unique(rows) if j != -1 and j != focus]
        rng.shuffle(near)
        chosen += near[: size - 1]
    if len(chosen) < size:
        others = [r for r in rng.permutation(robots)[: 3 * size].tolist() if r not in chosen]
        chosen += others[: size - len(chosen)]
    return chosen


def _objective(arrivals: np.ndarray) -> tuple[int, int, int]:
    """What the search minimises, in order: makespan, robots arriving last, sum of costs.

    The middle term lets the search make progress on the makespan one late robot at a time.
    """
    makespan = int(arrivals.max())
    return makespan, int((arrivals == makespan).sum()), int(arrivals.sum())


def _improve(graph: _Graph, dist: np.ndarray, starts: np.ndarray, goals: np.ndarray, paths: np.ndarray,
             deadline: float, rng: np.random.Generator, patience: int,
             danger: np.ndarray | None = None, operators: int | None = None) -> tuple[np.ndarray, dict]:
    """Large-neighbourhood search on (makespan, sum of costs); returns paths (T+1, robots).

    Neighbourhood kinds and sizes are chosen adaptively (ALNS, as in MAPF-LNS): each keeps a
    weight that grows with the improvements it brings and decays when it brings none. With
    ``operators`` (and ``danger`` per vertex), re-planned paths keep at most that many robots
    needing an operator at each step (the paths given must already).
    """
    robots = len(starts)
    n = len(graph.xs)
    arrivals = _arrivals(paths, goals)
    makespan = int(arrivals.max())
    paths = paths[: makespan + 1]
    occupancy = np.full((makespan + 1, n), -1, np.int32)
    where = np.full((makespan + 1, robots), -1, np.int32)  # where[t, robot]: its vertex
    routes = [paths[: arrivals[r] + 1, r].copy() for r in range(robots)]
    for r in range(robots):
        _write(occupancy, where, routes[r], r, r)
    capacity = robots + 1 if operators is None else operators
    danger = np.zeros(n, np.bool_) if danger is None else danger
    load = np.zeros(makespan + 1, np.int32)  # robots needing an operator during each step
    if operators is not None:
        for r in range(robots):
            _supervision(routes[r], danger, load, 1)
    scratch_parent = np.empty((makespan + 1) * n, np.int32)
    scratch_seen = np.zeros((makespan + 1) * n, np.int32)
    stamp = 0
    max_expansions = max(50_000, 4 * n)
    shortest = dist[np.arange(robots), starts]
    optimum = (int(shortest.max()), int((shortest == shortest.max()).sum()), int(shortest.sum()))
    kinds = ["blocking", "area", "random"]
    kind_weights = np.ones(len(kinds))
    sizes = [s for s in (4, 8, 16, 32) if s <= robots] or [robots]
    size_weights = np.ones(len(sizes))
    iterations = accepted = since_better = 0
    current = _objective(arrivals)
    first = current
    while time.perf_counter() < deadline and since_better < patience and current > optimum:
        iterations += 1
        since_better += 1
        k = int(rng.choice(len(kinds), p=kind_weights / kind_weights.sum()))
        z = int(rng.choice(len(sizes), p=size_weights / size_weights.sum()))
        group = _neighbourhood(kinds[k], graph, dist, starts, occupancy, routes, arrivals, sizes[z], rng)
        old = [routes[r] for r in group]
        for r in group:
            _write(occupancy, where, routes[r], r, -1)
            if operators is not None:
                _supervision(routes[r], danger, load, -1)
        # The robot the neighbourhood was built around goes first, and when it arrives last
        # it must now arrive sooner (else nothing is gained and the search fails fast).
        order = group[:1] + [group[j] for j in rng.permutation(len(group) - 1) + 1]
        new: dict[int, np.ndarray] = {}
        for position, r in enumerate(order):
            if position % 4 == 3 and time.perf_counter() > deadline:
                break  # out of time: a neighbourhood left half re-planned is undone below
            horizon = makespan - 1 if position == 0 and kinds[k] != "random" and arrivals[r] == makespan else makespan
            stamp += 1
            path = _space_time_astar(r, int(starts[r]), int(goals[r]), occupancy, where, horizon, dist[r],
                                     graph.neighbours, graph.degree, graph.xs, graph.ys, graph.index,
                                     scratch_parent, scratch_seen, stamp, max_expansions, danger, load, capacity, False)
            if path.size == 0:
                break
            new[r] = path
            _write(occupancy, where, path, r, r)
            if operators is not None:
                _supervision(path, danger, load, 1)
        candidate = arrivals.copy()
        for r, path in new.items():
            candidate[r] = path.size - 1
        proposal = _objective(candidate) if len(new) == len(group) else None
        if operators is not None and proposal is not None and load.max() > capacity:
            proposal = None  # a robot back at its start waited there in danger (see _needs_operator)
        if proposal is None or proposal >= current:
            for r, path in new.items():
                _write(occupancy, where, path, r, -1)
                if operators is not None:
                    _supervision(path, danger, load, -1)
            for r, path in zip(group, old):
                _write(occupancy, where, path, r, r)
                if operators is not None:
                    _supervision(path, danger, load, 1)
            kind_weights[k] = max(0.05, 0.99 * kind_weights[k])
            size_weights[z] = max(0.05, 0.99 * size_weights[z])
            continue
        for r, path in new.items():
            routes[r] = path
        arrivals = candidate
        reward = 1.0 + 4.0 * (proposal[:2] < current[:2]) + min(max(current[2] - proposal[2], 0), 5)
        if proposal[:2] < current[:2]:
            since_better = 0
        elif proposal[0] > optimum[0]:
            # A shorter sum of costs makes room for the late robots, so it earns half the
            # patience back; once the makespan is optimal it earns none (that would run every
            # big instance to its time limit for small sum-of-costs gains).
            since_better = min(since_better, patience // 2)
        current = proposal
        makespan = current[0]
        occupancy = occupancy[: makespan + 1]  # every robot has arrived by then
        load = load[: makespan + 1]
        accepted += 1
        kind_weights[k] = 0.9 * kind_weights[k] + 0.1 * reward
        size_weights[z] = 0.9 * size_weights[z] + 0.1 * reward
    out = _padded(routes, makespan)
    stats = {"lns_iterations": iterations, "lns_accepted": accepted,
             "lns_kind_weights": {kind: round(float(w), 3) for kind, w in zip(kinds, kind_weights)},
             "lns_size_weights": {size: round(float(w), 3) for size, w in zip(sizes, size_weights)}}
    return out, stats


def _attend(graph: _Graph, dist: np.ndarray, starts: np.ndarray, goals: np.ndarray, paths: np.ndarray,
            danger: np.ndarray, operators: int, deadline: float, rng: np.random.Generator) -> tuple[np.ndarray | None, dict]:
    """Repair paths (T+1, robots) until at most ``operators`` robots need an operator at each
    step, or None at the deadline.

    In the manner of MAPF-LNS2 (Li et al., AAAI 2022) with the operators' capacity as the
    conflict: at the first step over capacity, some of the robots needing an operator there
    are re-planned one after another by space-time A* against the others' paths and the
    operators they use, so each comes back within capacity (waiting outside danger, or
    going round it); the change is kept when the excess load (summed over steps) drops, the
    makespan breaking ties. The table grows when robots must wait longer than the plan.
    """
    robots = len(starts)
    n = len(graph.xs)
    arrivals = _arrivals(paths, goals)
    routes = [paths[: arrivals[r] + 1, r].copy() for r in range(robots)]
    rows = int(arrivals.max()) + 1
    stats = {"attend_iterations": 0, "attend_accepted": 0}

    def tables(rows):
        occupancy = np.full((rows, n), -1, np.int32)
        where = np.full((rows, robots), -1, np.int32)
        load = np.zeros(rows, np.int32)
        for r in range(robots):
            _write(occupancy, where, routes[r], r, r)
            _supervision(routes[r], danger, load, 1)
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
        if time.perf_counter() > deadline:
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
            _write(occupancy, where, routes[r], r, -1)
            _supervision(routes[r], danger, load, -1)
        new: dict[int, np.ndarray] = {}
        for r in group:
            stamp += 1
            path = _space_time_astar(r, int(starts[r]), int(goals[r]), occupancy, where, rows - 1, dist[r],
                                     graph.neighbours, graph.degree, graph.xs, graph.ys, graph.index,
                                     scratch_parent, scratch_seen, stamp, max_expansions, danger, load, operators, True)
            if path.size == 0:
                break
            new[r] = path
            _write(occupancy, where, path, r, r)
            _supervision(path, danger, load, 1)
        proposal = None
        if len(new) == len(group):
            proposal = (excess(load), max(new[r].size - 1 if r in new else routes[r].size - 1 for r in range(robots)))
        if proposal is None or proposal >= current:
            for r, path in new.items():
                _write(occupancy, where, path, r, -1)
                _supervision(path, danger, load, -1)
            for r, path in zip(group, old):
                _write(occupancy, where, path, r, r)
                _supervision(path, danger, load, 1)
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
    return _padded(routes, max(route.size for route in routes) - 1), stats


def _padded(routes: list[np.ndarray], makespan: int) -> np.ndarray:
    """Paths (makespan + 1, robots): each route held at its end."""
    out = np.empty((makespan + 1, len(routes)), np.int32)
    for r, route in enumerate(routes):
        out[: route.size, r] = route
        out[route.size:, r] = route[-1]
    return out


def _needs_at(path: np.ndarray, danger: np.ndarray, step: int) -> bool:
    """Whether ``path`` needs an operator during step ``step`` -> ``step + 1``."""
    load = np.zeros(max(path.size, step + 1), np.int32)
    _supervision(path, danger, load, 1)
    return bool(load[step])


def _restart(graph: _Graph, dist: np.ndarray, starts: np.ndarray, goals: np.ndarray, configs: np.ndarray,
             until: float, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """The best of LaCAM's first solution and fresh LaCAM runs (new random choices) until ``until``.

    LaCAM's first solutions on one dense instance vary by 2-3x in makespan with the seed, and
    the neighbourhood search improves a short plan much faster than a long one (its space-time
    searches grow with the makespan). Restarts stop once the plan is within 1.2x the bound.
    """
    bound = int(dist[np.arange(len(starts)), starts].max())
    best = _objective(_arrivals(configs, goals))
    restarts = 0
    while best[0] > 1.2 * bound and restarts < MAX_RESTARTS and time.perf_counter() < until:
        other, _ = _lacam(graph, dist, starts, goals, until, rng)
        if other is None:
            break
        restarts += 1
        key = _objective(_arrivals(other, goals))
        if key < best:
            configs, best = other, key
    return configs, restarts


# ---------------------------------------------------------------------------------------------
# The entry point


def _vertices(graph: _Graph, grid: Grid, cells: Sequence[Cell], what: str) -> np.ndarray:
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
                   operators: int | None = None) -> DiscreteSolution:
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
        is improved for a tenth of the time left, repaired for the operators (``_attend``),
        then improved within that capacity.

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
    graph = _graph(grid)
    start_v = _vertices(graph, grid, starts, "start")
    goal_v = _vertices(graph, grid, goals, "goal")
    if len(start_v) == 0:
        return DiscreteSolution((), 0, 0, "lacam", {})
    dist = _distance_tables(graph.neighbours, graph.degree, goal_v)
    shortest = dist[np.arange(len(start_v)), start_v]
    if (shortest >= UNREACHED).any():
        k = int(np.argmax(shortest >= UNREACHED))
        raise InfeasibleError(f"robot {k}: goal {tuple(goals[k])} cannot be reached from start {tuple(starts[k])}")
    rng = np.random.default_rng(seed)
    configs, stats = _lacam(graph, dist, start_v, goal_v, deadline, rng)
    lacam_seconds = time.perf_counter() - started
    if configs is None:
        raise NoPlanFoundError(f"LaCAM found no plan for {len(start_v)} robots within {time_limit:g} s")
    arrivals = _arrivals(configs, goal_v)
    stats.update(lacam_seconds=lacam_seconds, lacam_makespan=int(arrivals.max()), lacam_sum_of_costs=int(arrivals.sum()),
                 bound_makespan=int(shortest.max()), bound_sum_of_costs=int(shortest.sum()))
    solver = "lacam"
    if improve:
        configs, restarts = _restart(graph, dist, start_v, goal_v, configs, started + RESTART_SHARE * time_limit, rng)
        arrivals = _arrivals(configs, goal_v)
        stats.update(lacam_restarts=restarts, restart_makespan=int(arrivals.max()),
                     restart_sum_of_costs=int(arrivals.sum()))
        attend = operators is not None and bool(grid.dangerous.any())
        until = time.perf_counter() + (deadline - time.perf_counter()) / 10 if attend else deadline
        configs, more = _improve(graph, dist, start_v, goal_v, configs, until, rng, patience)
        stats.update(more)
        solver = "lacam+lns"
    if operators is not None:
        danger = grid.dangerous[graph.ys, graph.xs].astype(np.bool_)
        load = np.zeros(configs.shape[0], np.int32)
        arrivals = _arrivals(configs, goal_v)
        for r in range(len(start_v)):
            _supervision(configs[: arrivals[r] + 1, r].copy(), danger, load, 1)
        stats["attended"] = bool(load.max(initial=0) <= operators)
        if not stats["attended"]:
            repaired, more = _attend(graph, dist, start_v, goal_v, configs, danger, operators, deadline, rng)
            stats.update(more, attend_seconds=time.perf_counter() - started)
            if repaired is not None:
                configs, stats["attended"] = repaired, True
                if improve:
                    configs, more = _improve(graph, dist, start_v, goal_v, configs, deadline, rng, patience, danger, operators)
                    stats.update({f"attended_{k}": v for k, v in more.items()})
                solver += "+attend"
    arrivals = _arrivals(configs, goal_v)
    makespan = int(arrivals.max())
    configs = configs[: makespan + 1]
    stats["seconds"] = time.perf_counter() - started
    log.debug("solve_discrete: %d robots, makespan %d (bound %d), sum of costs %d, %.2f s", len(start_v), makespan,
              stats["bound_makespan"], int(arrivals.sum()), stats["seconds"])
    xs, ys = graph.xs[configs].tolist(), graph.ys[configs].tolist()
    paths = tuple(tuple((xs[t][r], ys[t][r]) for t in range(makespan + 1)) for r in range(len(start_v)))
    return DiscreteSolution(paths, makespan, int(arrivals.sum()), solver, stats)
