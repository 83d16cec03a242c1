"""Large-neighbourhood search: improve a plan's makespan, then its sum of costs.

In the style of MAPF-LNS (Li, Chen, Harabor, Stuckey and Koenig, "Anytime Multi-Agent Path
Finding via Large Neighborhood Search", IJCAI 2021): repeatedly free a few robots (a
neighbourhood: robots blocking a late robot's shortest path, robots near a cell of its path,
or random robots), re-plan them one after another with space-time A* (``spacetime``)
against the others' fixed paths, and keep the result when the objective improves. The
neighbourhood kinds and sizes are chosen adaptively (ALNS, as in MAPF-LNS). With operators,
re-planned paths stay within the operators' capacity at every step.
"""

from __future__ import annotations

import time

import numpy as np

from .graph import Graph, arrival_steps, padded
from .spacetime import space_time_astar, supervision, write_path


def _shortest_walk(graph: Graph, to_goal: np.ndarray, start: int, rng: np.random.Generator) -> list[int]:
    """One shortest path (vertices) by descending the distance table, ties broken at random."""
    walk = [start]
    v = start
    while to_goal[v] > 0:
        options = [int(u) for u in graph.neighbours[v, : graph.degree[v]] if to_goal[u] == to_goal[v] - 1]
        v = options[int(rng.integers(len(options)))]
        walk.append(v)
    return walk


def _neighbourhood(kind: str, graph: Graph, dist: np.ndarray, starts: np.ndarray, occupancy: np.ndarray,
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


def objective(arrivals: np.ndarray) -> tuple[int, int, int]:
    """What the search minimises, in order: makespan, robots arriving last, sum of costs.

    The middle term lets the search make progress on the makespan one late robot at a time.
    """
    makespan = int(arrivals.max())
    return makespan, int((arrivals == makespan).sum()), int(arrivals.sum())


def improve_paths(graph: Graph, dist: np.ndarray, starts: np.ndarray, goals: np.ndarray, paths: np.ndarray,
                  deadline: float, rng: np.random.Generator, patience: int,
                  danger: np.ndarray | None = None, operators: int | None = None,
                  budget: int | None = None) -> tuple[np.ndarray, dict]:
    """Large-neighbourhood search on (makespan, sum of costs); returns paths (T+1, robots).
    It stops at ``deadline``, after ``patience`` neighbourhoods without progress, or after
    ``budget`` neighbourhoods in all (a stopping rule that does not depend on the machine).

    Neighbourhood kinds and sizes are chosen adaptively (ALNS, as in MAPF-LNS): each keeps a
    weight that grows with the improvements it brings and decays when it brings none. With
    ``operators`` (and ``danger`` per vertex), re-planned paths keep at most that many robots
    needing an operator at each step (the paths given must already).
    """
    robots = len(starts)
    n = len(graph.xs)
    arrivals = arrival_steps(paths, goals)
    makespan = int(arrivals.max())
    paths = paths[: makespan + 1]
    occupancy = np.full((makespan + 1, n), -1, np.int32)
    where = np.full((makespan + 1, robots), -1, np.int32)  # where[t, robot]: its vertex
    routes = [paths[: arrivals[r] + 1, r].copy() for r in range(robots)]
    for r in range(robots):
        write_path(occupancy, where, routes[r], r, r)
    capacity = robots + 1 if operators is None else operators
    danger = np.zeros(n, np.bool_) if danger is None else danger
    load = np.zeros(makespan + 1, np.int32)  # robots needing an operator during each step
    if operators is not None:
        for r in range(robots):
            supervision(routes[r], danger, load, 1)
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
    current = objective(arrivals)
    while time.perf_counter() < deadline and since_better < patience and current > optimum and (budget is None or iterations < budget):
        iterations += 1
        since_better += 1
        k = int(rng.choice(len(kinds), p=kind_weights / kind_weights.sum()))
        z = int(rng.choice(len(sizes), p=size_weights / size_weights.sum()))
        group = _neighbourhood(kinds[k], graph, dist, starts, occupancy, routes, arrivals, sizes[z], rng)
        old = [routes[r] for r in group]
        for r in group:
            write_path(occupancy, where, routes[r], r, -1)
            if operators is not None:
                supervision(routes[r], danger, load, -1)
        # The robot the neighbourhood was built around goes first, and when it arrives last
        # it must now arrive sooner (else nothing is gained and the search fails fast).
        order = group[:1] + [group[j] for j in rng.permutation(len(group) - 1) + 1]
        new: dict[int, np.ndarray] = {}
        for position, r in enumerate(order):
            if position % 4 == 3 and time.perf_counter() > deadline:
                break  # out of time: a neighbourhood left half re-planned is undone below
            horizon = makespan - 1 if position == 0 and kinds[k] != "random" and arrivals[r] == makespan else makespan
            stamp += 1
            path = space_time_astar(r, int(starts[r]), int(goals[r]), occupancy, where, horizon, dist[r],
                                    graph.neighbours, graph.degree, graph.xs, graph.ys, graph.index,
                                    scratch_parent, scratch_seen, stamp, max_expansions, danger, load, capacity, False)
            if path.size == 0:
                break
            new[r] = path
            write_path(occupancy, where, path, r, r)
            if operators is not None:
                supervision(path, danger, load, 1)
        candidate = arrivals.copy()
        for r, path in new.items():
            candidate[r] = path.size - 1
        proposal = objective(candidate) if len(new) == len(group) else None
        if operators is not None and proposal is not None and load.max() > capacity:
            proposal = None  # a robot back at its start waited there in danger (see spacetime._needs_operator)
        if proposal is None or proposal >= current:
            for r, path in new.items():
                write_path(occupancy, where, path, r, -1)
                if operators is not None:
                    supervision(path, danger, load, -1)
            for r, path in zip(group, old):
                write_path(occupancy, where, path, r, r)
                if operators is not None:
                    supervision(path, danger, load, 1)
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
    out = padded(routes, makespan)
    stats = {"lns_iterations": iterations, "lns_accepted": accepted,
             "lns_kind_weights": {kind: round(float(w), 3) for kind, w in zip(kinds, kind_weights)},
             "lns_size_weights": {size: round(float(w), 3) for size, w in zip(sizes, size_weights)}}
    return out, stats
