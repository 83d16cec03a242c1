"""The compiled inner loop of Attention RRT* (numba): geometry of the coordination space
and the tree operations, on flat arrays. ``rrt.py`` drives it in batches (for the time limit)
and holds the Python-facing API; ``coordination.py`` is the reference for the same tests.

The attention test is Hall's condition over kinds of critical segments (coordination.py's
docstring): ``seg_kind`` and ``seg_weight`` per segment, ``kind_capacity`` per set of kinds
(a bit mask), and ``load``, a scratch array as long as ``kind_capacity``. Identical
operators are one kind of weight 1 and capacity p: the loops over sets of kinds then run
once, and the test is the plain count.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TIME, EUCLIDEAN = 0, 1
EXACT, BOX = 0, 1
_EPS = 1e-12
_SNAP = 1e-9


@njit(cache=True)
def distance(a, b, speeds, metric):
    if metric == TIME:
        best = 0.0
        for i in range(a.shape[0]):
            d = abs(b[i] - a[i]) / speeds[i]
            if d > best:
                best = d
        return best
    total = 0.0
    for i in range(a.shape[0]):
        total += (b[i] - a[i]) ** 2
    return math.sqrt(total)


@njit(cache=True)
def _fits_smallest(present, total, kind_capacity):
    """A quick sufficient test: the whole weight inside fits the operators able to watch the
    least watchable kind present (any set of kinds has at least that many). Exact for one kind."""
    smallest = total
    rest = present
    while rest:
        low = rest & -rest
        smallest = min(smallest, kind_capacity[low])
        rest ^= low
    return total <= smallest


@njit(cache=True)
def _admit(t, seg_kind, seg_weight, load, present):
    """Count segment t as inside: add its weight to its kind's load (``load[1 << kind]``);
    returns the kinds present (a bit mask)."""
    bit = 1 << seg_kind[t]
    if present & bit:
        load[bit] += seg_weight[t]
    else:
        load[bit] = seg_weight[t]
    return present | bit


@njit(cache=True)
def _matchable(present, load, kind_capacity):
    """Hall's condition for every set of the ``present`` kinds, their own loads in
    ``load[1 << kind]`` (by :func:`_admit`); fills ``load`` for the larger sets on the way."""
    subset = 0
    while True:
        subset = (subset - present) & present  # the next subset of present, in increasing order
        if subset == 0:
            return True
        low = subset & -subset
        if subset != low:
            load[subset] = load[subset ^ low] + load[low]  # subset ^ low < subset: already filled
        if load[subset] > kind_capacity[subset]:
            return False


@njit(cache=True)
def identical_operators(segments, operators):
    """The kind arrays of p identical operators: one kind, weight 1, capacity p."""
    return (
        np.zeros(segments, np.int64), np.ones(segments, np.int64),
        np.array([0, operators], np.int64), np.zeros(2, np.int64),
    )


# Every test below runs in two passes: the kinds present and the total weight inside (which
# decide at once for one kind, and for most points with more), then, only when that is not
# enough, the loads per kind for Hall's condition.


@njit(cache=True)
def point_free_kinds(x, seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity, load):
    """Whether the robots strictly inside critical segments at ``x`` are matchable."""
    present = total = 0
    for t in range(seg_robot.shape[0]):
        if seg_start[t] < x[seg_robot[t]] < seg_end[t]:
            present |= 1 << seg_kind[t]
            total += seg_weight[t]
    if _fits_smallest(present, total, kind_capacity):
        return True
    present = 0
    for t in range(seg_robot.shape[0]):
        if seg_start[t] < x[seg_robot[t]] < seg_end[t]:
            present = _admit(t, seg_kind, seg_weight, load, present)
    return _matchable(present, load, kind_capacity)


@njit(cache=True)
def point_free(x, seg_robot, seg_start, seg_end, operators):
    """:func:`point_free_kinds` for p identical operators: at most p robots inside."""
    kind, weight, capacity, load = identical_operators(seg_robot.shape[0], operators)
    return point_free_kinds(x, seg_robot, seg_start, seg_end, kind, weight, capacity, load)


@njit(cache=True)
def first_blocked_kinds(x, y, seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity, lo, hi, load):
    """First lambda in [0, 1] past which the robots inside are not matchable (2.0 when free).

    ``lo`` and ``hi`` are scratch arrays of the segment count.
    """
    n = seg_robot.shape[0]
    present = total = 0
    for t in range(n):
        present |= 1 << seg_kind[t]
        total += seg_weight[t]
    if _fits_smallest(present, total, kind_capacity):
        return 2.0  # the operators can watch every segment at once
    for t in range(n):
        r = seg_robot[t]
        d = y[r] - x[r]
        if d == 0.0:
            if seg_start[t] < x[r] < seg_end[t]:
                lo[t], hi[t] = 0.0, 1.0
            else:
                lo[t], hi[t] = 2.0, 2.0
            continue
        a = (seg_start[t] - x[r]) / d
        b = (seg_end[t] - x[r]) / d
        if a > b:
            a, b = b, a
        a = min(max(a, 0.0), 1.0)
        b = min(max(b, 0.0), 1.0)
        if b - a > _EPS:
            lo[t], hi[t] = a, b
        else:
            lo[t], hi[t] = 2.0, 2.0
    # The set inside only grows at interval starts: test just after each start.
    first = 2.0
    for t in range(n):
        probe = lo[t]
        if probe >= 1.0 or probe >= first:
            continue
        present = total = 0
        for u in range(n):
            if lo[u] <= probe and hi[u] > probe + _EPS:  # a hand-over is no overlap
                present |= 1 << seg_kind[u]
                total += seg_weight[u]
        if _fits_smallest(present, total, kind_capacity):
            continue
        present = 0
        for u in range(n):
            if lo[u] <= probe and hi[u] > probe + _EPS:
                present = _admit(u, seg_kind, seg_weight, load, present)
        if not _matchable(present, load, kind_capacity):
            first = probe
    return first


@njit(cache=True)
def first_blocked(x, y, seg_robot, seg_start, seg_end, operators, lo, hi):
    """:func:`first_blocked_kinds` for p identical operators: more than p robots inside."""
    kind, weight, capacity, load = identical_operators(seg_robot.shape[0], operators)
    return first_blocked_kinds(x, y, seg_robot, seg_start, seg_end, kind, weight, capacity, lo, hi, load)


@njit(cache=True)
def box_free_kinds(x, y, seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity, dimension):
    """The paper's Algorithm 3 (bounding box of the edge), counting each robot once: for
    every set of kinds, each robot's heaviest segment of a kind in it that the box meets."""
    meets = np.zeros(seg_robot.shape[0], np.bool_)
    present = 0
    for t in range(seg_robot.shape[0]):
        r = seg_robot[t]
        a, b = min(x[r], y[r]), max(x[r], y[r])
        if (max(a, seg_start[t]) < min(b, seg_end[t])) or (a == b and seg_start[t] < a < seg_end[t]):
            meets[t] = True
            present |= 1 << seg_kind[t]
    heaviest = np.zeros(dimension, np.int64)
    subset = 0
    while True:
        subset = (subset - present) & present
        if subset == 0:
            return True
        heaviest[:] = 0
        for t in range(seg_robot.shape[0]):
            if meets[t] and (subset >> seg_kind[t]) & 1 and seg_weight[t] > heaviest[seg_robot[t]]:
                heaviest[seg_robot[t]] = seg_weight[t]
        if heaviest.sum() > kind_capacity[subset]:
            return False


@njit(cache=True)
def box_free(x, y, seg_robot, seg_start, seg_end, operators, dimension):
    """:func:`box_free_kinds` for p identical operators: at most p robots meet the box."""
    kind, weight, capacity, _ = identical_operators(seg_robot.shape[0], operators)
    return box_free_kinds(x, y, seg_robot, seg_start, seg_end, kind, weight, capacity, dimension)


# Collision patches (coordination.CollisionPatches) packed one per row:
# a, a_lo, a_hi, a_x, a_y, a_dx, a_dy, b, b_lo, b_hi, b_x, b_y, b_dx, b_dy.
PATCH_COLUMNS = 14


@njit(cache=True)
def collides(x, patches, limit):
    """Whether two robots' discs overlap at point ``x`` (the reference: coordination.points_collide)."""
    for q in range(patches.shape[0]):
        a, b = int(patches[q, 0]), int(patches[q, 7])
        xa, xb = x[a], x[b]
        if patches[q, 1] <= xa <= patches[q, 2] and patches[q, 8] <= xb <= patches[q, 9]:
            dx = patches[q, 3] + (xa - patches[q, 1]) * patches[q, 5] - patches[q, 10] - (xb - patches[q, 8]) * patches[q, 12]
            dy = patches[q, 4] + (xa - patches[q, 1]) * patches[q, 6] - patches[q, 11] - (xb - patches[q, 8]) * patches[q, 13]
            if dx * dx + dy * dy < limit * limit:
                return True
    return False


@njit(cache=True)
def _on_range(x, y, lo, hi):
    d = y - x
    if d == 0.0:
        return (0.0, 1.0) if lo <= x <= hi else (2.0, -1.0)
    a, b = (lo - x) / d, (hi - x) / d
    if a > b:
        a, b = b, a
    return max(a, 0.0), min(b, 1.0)


@njit(cache=True)
def first_collision(x, y, patches, limit):
    """First lambda in [0, 1] past which two discs overlap for a positive stretch, and the
    patch (2.0, -1 when free; the reference: coordination.first_collision)."""
    first, which = 2.0, -1
    for q in range(patches.shape[0]):
        a, b = int(patches[q, 0]), int(patches[q, 7])
        lo_a, hi_a = _on_range(x[a], y[a], patches[q, 1], patches[q, 2])
        lo_b, hi_b = _on_range(x[b], y[b], patches[q, 8], patches[q, 9])
        lo, hi = max(lo_a, lo_b), min(hi_a, hi_b)
        if hi - lo <= _EPS or lo >= first:
            continue
        d0x = patches[q, 3] + (x[a] - patches[q, 1]) * patches[q, 5] - patches[q, 10] - (x[b] - patches[q, 8]) * patches[q, 12]
        d0y = patches[q, 4] + (x[a] - patches[q, 1]) * patches[q, 6] - patches[q, 11] - (x[b] - patches[q, 8]) * patches[q, 13]
        d1x = (y[a] - x[a]) * patches[q, 5] - (y[b] - x[b]) * patches[q, 12]
        d1y = (y[a] - x[a]) * patches[q, 6] - (y[b] - x[b]) * patches[q, 13]
        qa = d1x * d1x + d1y * d1y
        qb = 2.0 * (d0x * d1x + d0y * d1y)
        qc = d0x * d0x + d0y * d0y - limit * limit
        if qa > 0.0:
            disc = qb * qb - 4.0 * qa * qc
            if disc <= 0.0:
                continue
            root = math.sqrt(disc)
            r0, r1 = (-qb - root) / (2.0 * qa), (-qb + root) / (2.0 * qa)
        elif qc < 0.0:
            r0, r1 = -np.inf, np.inf
        else:
            continue
        start, stop = max(lo, r0), min(hi, r1)
        if stop - start > _EPS and start < first:
            first, which = start, q
    return first, which


@njit(cache=True)
def edge_free(x, y, seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity, edge_test, lo, hi, load, patches, limit):
    if patches.shape[0] and first_collision(x, y, patches, limit)[0] <= 1.0:
        return False
    if edge_test == BOX:
        return box_free_kinds(x, y, seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity, x.shape[0])
    return first_blocked_kinds(x, y, seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity, lo, hi, load) > 1.0


@njit(cache=True)
def snap(point, seg_robot, seg_start, seg_end):
    for t in range(seg_robot.shape[0]):
        r = seg_robot[t]
        for bound in (seg_start[t], seg_end[t]):
            if abs(point[r] - bound) <= _SNAP * max(1.0, abs(bound)):
                point[r] = bound


@njit(cache=True)
def steer(
    origin, aim, lengths, speeds, seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity,
    edge_test, lo, hi, load, out, patches, limit,
):
    """Write into ``out`` how far from ``origin`` towards ``aim`` the robots get; False if nowhere."""
    m = origin.shape[0]
    direction = aim - origin
    if edge_test == BOX:
        if box_free_kinds(origin, aim, seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity, m) and not (
            patches.shape[0] and first_collision(origin, aim, patches, limit)[0] <= 1.0
        ):
            out[:] = aim
            return True
        return False
    for _ in range(2 * m):
        target = origin + direction
        reach = first_blocked_kinds(origin, target, seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity, lo, hi, load)
        if patches.shape[0]:
            meet, patch = first_collision(origin, target, patches, limit)
            if meet <= _SNAP and patch >= 0:
                # Two robots would overlap at once: hold the one with more time to spare
                # (less of its trajectory left), and try again.
                a, b = int(patches[patch, 0]), int(patches[patch, 7])
                if direction[a] == 0.0 and direction[b] == 0.0:
                    return False
                left_a = (lengths[a] - origin[a]) / speeds[a]
                left_b = (lengths[b] - origin[b]) / speeds[b]
                hold = a if (direction[b] == 0.0 or (direction[a] != 0.0 and left_a < left_b)) else b
                direction[hold] = 0.0
                continue
            reach = min(reach, meet)
        if reach > 1.0:
            out[:] = target
            snap(out, seg_robot, seg_start, seg_end)
            return True
        if reach > _SNAP:
            out[:] = origin + reach * direction
            snap(out, seg_robot, seg_start, seg_end)
            return True
        # Blocked at once: hold the robots about to enter a segment whose entry the free
        # operators could not take (most time left first, like the greedy scheduler): each
        # enters while the robots inside and those let in before it stay matchable.
        count = 0
        entering = np.empty(m, np.int64)
        left = np.empty(m)
        for t in range(seg_robot.shape[0]):
            r = seg_robot[t]
            if direction[r] > 0 and origin[r] == seg_start[t] and count < m:
                entering[count] = t
                left[count] = -(lengths[r] - origin[r]) / speeds[r]
                count += 1
        if count == 0:
            return False
        order = np.argsort(left[:count])
        admitted = np.zeros(count, np.bool_)
        held = 0
        for k in range(count):
            present = 0
            for t in range(seg_robot.shape[0]):
                if seg_start[t] < origin[seg_robot[t]] < seg_end[t]:
                    present = _admit(t, seg_kind, seg_weight, load, present)
            for j in range(k):
                if admitted[j]:
                    present = _admit(entering[order[j]], seg_kind, seg_weight, load, present)
            present = _admit(entering[order[k]], seg_kind, seg_weight, load, present)
            if _matchable(present, load, kind_capacity):
                admitted[k] = True
                continue
            r = seg_robot[entering[order[k]]]
            if direction[r] != 0.0:
                direction[r] = 0.0
                held += 1
        if held == 0:
            return False
    return False


@njit(cache=True)
def _is_ancestor(parents, node, of):
    while of >= 0:
        if of == node:
            return True
        of = parents[of]
    return False


@njit(cache=True)
def _reparent(parents, costs, first_child, next_sibling, node, parent, cost, stack):
    old = parents[node]
    # Unlink node from its old parent's child list.
    if first_child[old] == node:
        first_child[old] = next_sibling[node]
    else:
        c = first_child[old]
        while next_sibling[c] != node:
            c = next_sibling[c]
        next_sibling[c] = next_sibling[node]
    parents[node] = parent
    next_sibling[node] = first_child[parent]
    first_child[parent] = node
    delta = cost - costs[node]
    top = 0
    stack[top] = node
    top += 1
    while top > 0:
        top -= 1
        k = stack[top]
        costs[k] += delta
        c = first_child[k]
        while c >= 0:
            stack[top] = c
            top += 1
            c = next_sibling[c]


@njit(cache=True)
def kd_insert(nodes, kd_left, kd_right, kd_dim, node):
    """Hang ``node`` into the k-d tree rooted at node 0 (no rebalancing: insertion order is random)."""
    m = nodes.shape[1]
    kd_left[node] = -1
    kd_right[node] = -1
    if node == 0:
        kd_dim[0] = 0
        return
    cur = 0
    while True:
        d = kd_dim[cur]
        if nodes[node, d] < nodes[cur, d]:
            if kd_left[cur] < 0:
                kd_left[cur] = node
                break
            cur = kd_left[cur]
        else:
            if kd_right[cur] < 0:
                kd_right[cur] = node
                break
            cur = kd_right[cur]
    kd_dim[node] = (kd_dim[cur] + 1) % m


@njit(cache=True)
def kd_nearest_below(nodes, kd_left, kd_right, kd_dim, target, inverse_speeds, metric, stack):
    """The node nearest to ``target`` among those it dominates (branch and bound)."""
    m = target.shape[0]
    best, nearest = np.inf, 0
    top = 0
    stack[top] = 0
    top += 1
    while top > 0:
        top -= 1
        k = stack[top]
        d = 0.0
        ok = True
        for i in range(m):
            delta = target[i] - nodes[k, i]
            if delta < 0.0:
                ok = False
                break
            delta = delta * inverse_speeds[i] if metric == TIME else delta
            if metric == TIME:
                if delta > d:
                    d = delta
            else:
                d += delta * delta
            if d >= best:
                ok = False
                break
        if ok:
            best, nearest = d, k
        dim = kd_dim[k]
        split = nodes[k, dim]
        gap = (target[dim] - split) * (inverse_speeds[dim] if metric == TIME else 1.0)
        gap_bound = gap if metric == TIME else gap * gap
        left, right = kd_left[k], kd_right[k]
        # Right holds x_dim >= split: none is dominated when split > target (gap < 0).
        if gap >= 0.0:
            if left >= 0 and gap_bound < best:
                stack[top] = left
                top += 1
            if right >= 0:
                stack[top] = right  # pushed last: explored first, it holds the target's side
                top += 1
        elif left >= 0:
            stack[top] = left
            top += 1
    return nearest, (best if metric == TIME else math.sqrt(best))


@njit(cache=True)
def kd_within(nodes, kd_left, kd_right, kd_dim, centre, radius, inverse_speeds, metric, stack, out):
    """Write into ``out`` the nodes within ``radius`` of ``centre``; return how many."""
    m = centre.shape[0]
    count = 0
    limit = radius if metric == TIME else radius * radius
    top = 0
    stack[top] = 0
    top += 1
    while top > 0:
        top -= 1
        k = stack[top]
        d = 0.0
        for i in range(m):
            delta = abs(centre[i] - nodes[k, i])
            if metric == TIME:
                delta *= inverse_speeds[i]
                if delta > d:
                    d = delta
            else:
                d += delta * delta
            if d > limit:
                break
        if d <= limit:
            out[count] = k
            count += 1
        dim = kd_dim[k]
        reach = radius / inverse_speeds[dim] if metric == TIME else radius
        split = nodes[k, dim]
        if kd_left[k] >= 0 and centre[dim] - reach < split:
            stack[top] = kd_left[k]
            top += 1
        if kd_right[k] >= 0 and centre[dim] + reach >= split:
            stack[top] = kd_right[k]
            top += 1
    return count


@njit(cache=True)
def _extend(
    tree, target, origin_node, work,
    lengths, speeds, inverse_speeds, seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity,
    steer_length, gamma, metric, edge_test, patches, limit,
):
    """One RRT* step towards ``target`` (from ``origin_node``, or from the nearest node if -1).

    Chooses the cheapest collision-free parent near x_new, adds it, rewires the nodes near it
    that it makes cheaper, and links it to the goal when the edge is free. Returns the new
    node, or -1 when the tree could not move towards the target.
    """
    nodes, parents, costs, first_child, next_sibling, goal_cost, linked, state, kd_left, kd_right, kd_dim = tree
    lo, hi, new, aim, cand, through, above, above_d, stack, near, load = work
    m = lengths.shape[0]
    size = state[0]
    if origin_node < 0:
        nearest, near_d = kd_nearest_below(nodes, kd_left, kd_right, kd_dim, target, inverse_speeds, metric, stack)
    else:
        nearest, near_d = origin_node, distance(nodes[origin_node], target, speeds, metric)
    origin = nodes[nearest]
    if near_d <= steer_length:
        aim[:] = target
    else:
        aim[:] = origin + (target - origin) * (steer_length / near_d)
    if not steer(
        origin, aim, lengths, speeds, seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity,
        edge_test, lo, hi, load, new, patches, limit,
    ):
        return -1
    moved = False
    for i in range(m):
        if abs(new[i] - origin[i]) > 1e-12:
            moved = True
            break
    if not moved:
        return -1
    radius = min(steer_length, gamma * (math.log(size + 1) / (size + 1)) ** (1.0 / m))
    # Nodes within the radius: candidate parents (dominated by x_new; the nearest always)
    # and nodes to rewire (dominating x_new).
    found = kd_within(nodes, kd_left, kd_right, kd_dim, new, radius * (1 + 1e-12), inverse_speeds, metric, stack, near)
    cand[0] = nearest
    through[0] = costs[nearest] + distance(nodes[nearest], new, speeds, metric)
    count = 1
    ups = 0
    for j in range(found):
        k = near[j]
        if k == nearest:
            continue
        below = True
        over = True
        for i in range(m):
            delta = new[i] - nodes[k, i]
            if delta < -1e-12:
                below = False
            if delta > 1e-12:
                over = False
        if below:
            cand[count] = k
            through[count] = costs[k] + distance(nodes[k], new, speeds, metric)
            count += 1
        elif over:
            above[ups] = k
            above_d[ups] = distance(new, nodes[k], speeds, metric)
            ups += 1
    order = np.argsort(through[:count])
    parent, cost = -1, np.inf
    for j in range(count):
        k = cand[order[j]]
        if k == nearest or edge_free(nodes[k], new, seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity, edge_test, lo, hi, load, patches, limit):
            parent, cost = k, through[order[j]]
            break
    node = size
    nodes[node] = new
    parents[node] = parent
    costs[node] = cost
    first_child[node] = -1
    next_sibling[node] = first_child[parent]
    first_child[parent] = node
    kd_insert(nodes, kd_left, kd_right, kd_dim, node)
    state[0] = size + 1
    for j in range(ups):
        k = above[j]
        d = above_d[j]
        if cost + d < costs[k] - 1e-12:
            if edge_free(new, nodes[k], seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity, edge_test, lo, hi, load, patches, limit) and not _is_ancestor(parents, k, node):
                _reparent(parents, costs, first_child, next_sibling, k, node, cost + d, stack)
    if edge_free(new, lengths, seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity, edge_test, lo, hi, load, patches, limit):
        goal_cost[node] = distance(new, lengths, speeds, metric)
        linked[state[3]] = node
        state[3] += 1
    return node


@njit(cache=True)
def grow(
    nodes, parents, costs, first_child, next_sibling, goal_cost, linked, state, kd_left, kd_right, kd_dim,
    targets, lengths, speeds, seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity,
    steer_length, gamma, metric, edge_test, connect, history, history_count, patches, limit,
):
    """Run RRT* over the rows of ``targets`` (already sampled, goal rows included).

    ``state`` holds [size, best node, samples done, goal links]; ``linked`` lists the nodes
    with a free edge to the goal; ``kd_*`` is a k-d tree over the nodes for the nearest and
    radius queries. A goal sample extends up to ``connect`` times in a row
    (RRT-Connect's greedy extension); each extension is a full RRT* step. Arrays are
    preallocated (see ``rrt.py``). Returns the updated history length.
    """
    m = lengths.shape[0]
    inverse_speeds = 1.0 / speeds
    n = nodes.shape[0]
    work = (
        np.empty(seg_robot.shape[0]), np.empty(seg_robot.shape[0]), np.empty(m), np.empty(m),
        np.empty(n, np.int64), np.empty(n), np.empty(n, np.int64), np.empty(n), np.empty(n, np.int64),
        np.empty(n, np.int64), np.zeros(kind_capacity.shape[0], np.int64),
    )
    load = work[10]
    tree = (nodes, parents, costs, first_child, next_sibling, goal_cost, linked, state, kd_left, kd_right, kd_dim)
    best = state[1]
    best_cost = costs[best] + goal_cost[best] if best >= 0 else np.inf
    for row in range(targets.shape[0]):
        state[2] += 1
        target = targets[row]
        if not point_free_kinds(target, seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity, load):
            continue
        if patches.shape[0] and collides(target, patches, limit):
            continue
        is_goal = True
        for i in range(m):
            if target[i] != lengths[i]:
                is_goal = False
                break
        node = -1
        for step in range(connect if is_goal else 1):
            if state[0] >= n:
                break
            node = _extend(
                tree, target, node if step > 0 else -1, work, lengths, speeds, inverse_speeds,
                seg_robot, seg_start, seg_end, seg_kind, seg_weight, kind_capacity, steer_length, gamma, metric,
                edge_test, patches, limit,
            )
            if node < 0 or goal_cost[node] < np.inf:
                break
        # Rewiring can make an older goal link cheaper, so look at all of them.
        improved = False
        for j in range(state[3]):
            k = linked[j]
            if costs[k] + goal_cost[k] < best_cost - 1e-12:
                best, best_cost = k, costs[k] + goal_cost[k]
                improved = True
        if improved and history_count < history.shape[0]:
            history[history_count, 0] = state[2]
            history[history_count, 1] = best_cost
            history_count += 1
    state[1] = best
    return history_count
