"""The baseline: a straightforward pure-Python transcription of the paper's Algorithms 1-3.

Per-point Python loops, the paper's bounding-box edge test (Algorithm 3) and Euclidean
cost, with only the fixes without which it cannot work at all (docs/glossary.md): V gets x_new
(union), the cheapest parent is chosen against c_min, obstacles are ``> p`` robots inside,
and nearest/parent nodes are taken among those the new point dominates (a monotone tree).
No compiled code, no vectorisation, no cost propagation after rewiring.
"""

from __future__ import annotations

import math
import random
import time


def obstacle_free(x, segments, p):
    """Algorithm 2 (with > p): at most p robots inside a critical segment at point x."""
    count = 0
    for i, robot_segments in enumerate(segments):
        for s, f in robot_segments:
            if s < x[i] < f:
                count += 1
                if count > p:
                    return False
                break
    return True


def collision_free(start, end, segments, p):
    """Algorithm 3 (with > p): the edge's bounding box against every segment."""
    count = 0
    for i, robot_segments in enumerate(segments):
        lower, upper = min(start[i], end[i]), max(start[i], end[i])
        for s, f in robot_segments:
            if max(lower, s) < min(upper, f) or (lower == upper and s < lower < f):
                count += 1
                if count > p:
                    return False
                break
    return True


def _dist(a, b):
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b)))


def _below(a, b):
    return all(x <= y for x, y in zip(a, b))


def attention_rrt_star(lengths, segments, p, *, samples, steer, seed, time_limit):
    """Returns (path or None, iterations done, seconds, tree size)."""
    rng = random.Random(seed)
    started = time.perf_counter()
    m = len(lengths)
    goal = list(lengths)
    nodes, parent, cost = [[0.0] * m], [-1], [0.0]
    best, best_node = math.inf, -1
    done = 0
    for done in range(1, samples + 1):
        if time.perf_counter() - started > time_limit:
            break
        x_rand = goal if rng.random() < 0.05 else [rng.uniform(0, l) for l in lengths]
        if not obstacle_free(x_rand, segments, p):
            continue
        nearest = min((k for k in range(len(nodes)) if _below(nodes[k], x_rand)), key=lambda k: _dist(nodes[k], x_rand))
        d = _dist(nodes[nearest], x_rand)
        x_new = x_rand if d <= steer else [a + (b - a) * steer / d for a, b in zip(nodes[nearest], x_rand)]
        if not collision_free(nodes[nearest], x_new, segments, p):
            continue
        radius = min(steer, 2 * max(lengths) * (math.log(len(nodes) + 1) / (len(nodes) + 1)) ** (1 / m))
        near = [k for k in range(len(nodes)) if _dist(nodes[k], x_new) <= radius]
        x_min, c_min = nearest, cost[nearest] + _dist(nodes[nearest], x_new)
        for k in near:
            c = cost[k] + _dist(nodes[k], x_new)
            if _below(nodes[k], x_new) and c < c_min and collision_free(nodes[k], x_new, segments, p):
                x_min, c_min = k, c
        nodes.append(x_new)
        parent.append(x_min)
        cost.append(c_min)
        new = len(nodes) - 1
        for k in near:
            c = c_min + _dist(x_new, nodes[k])
            if _below(x_new, nodes[k]) and c < cost[k] and collision_free(x_new, nodes[k], segments, p):
                parent[k], cost[k] = new, c
        if collision_free(x_new, goal, segments, p):
            total = c_min + _dist(x_new, goal)
            if total < best:
                best, best_node = total, new
    seconds = time.perf_counter() - started
    if best_node < 0:
        return None, done, seconds, len(nodes)
    path, k = [goal], best_node
    while k >= 0:
        path.append(nodes[k])
        k = parent[k]
    return path[::-1], done, seconds, len(nodes)
