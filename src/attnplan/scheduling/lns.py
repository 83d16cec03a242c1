"""Large-neighbourhood search over operator routes, for switch-time missions too big for one model.

A schedule is p routes (each operator's stays in order) and a start per stay. Each step
frees the stays that a few operators start inside a time window, keeps every other route's
order, and lets CP-SAT re-insert the freed stays into those operators' routes (one circuit)
while every start may move: the chains, the kept routes and the new arcs are precedences.
A step is kept when it lowers (makespan, sum of the robots' finish times); the second term
lets the search cross plateaus of equal makespan. Works on integer chains (``jobs.scale_chains``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from ortools.sat.python import cp_model

from .greedy import Dispatch
from .jobs import JobChains


@dataclass
class LnsResult:
    """The best schedule found, and how many neighbourhoods were tried and kept."""

    best: Dispatch
    steps: int
    improved: int


def _routes(chains: JobChains[int], schedule: Dispatch) -> list[list[tuple[int, int]]]:
    by_operator: dict[int, list[tuple[int, int, int]]] = {}
    for i, row in enumerate(schedule.operators):
        for j, o in enumerate(row):
            by_operator.setdefault(o, []).append((schedule.starts[i][j], i, j))
    return [[(i, j) for _, i, j in sorted(seq)] for _, seq in sorted(by_operator.items())]


def _finishes(chains: JobChains[int], starts) -> list[int]:
    return [chains.finish_time(i, starts[i]) for i in range(chains.robot_count)]


def improve(
    chains: JobChains[int],
    schedule: Dispatch,
    *,
    time_limit: float,
    target: int = 0,
    seed: int = 0,
    routes_per_step: int = 4,
    stays_per_step: int = 24,
    step_limit: float = 0.3,
    on_improve: Callable[[int], None] | None = None,
) -> LnsResult:
    """Improve ``schedule`` (operators named, switch time respected) for ``time_limit`` seconds.

    Stops early once the makespan reaches ``target`` (a lower bound); ``on_improve(makespan)``
    is called whenever the makespan drops.
    """
    deadline = time.monotonic() + time_limit
    rng = np.random.default_rng(seed)
    sw = chains.switch_time
    routes = _routes(chains, schedule)
    starts = [list(row) for row in schedule.starts]
    finishes = _finishes(chains, starts)
    best_key = (max(finishes, default=0), sum(finishes))
    steps = improved = 0
    while time.monotonic() < deadline - 0.05 and best_key[0] > target and len(routes) > 1:
        steps += 1
        chosen, free, moment = _neighbourhood(routes, starts, best_key[0], rng, routes_per_step, stays_per_step)
        if not free:
            continue
        limit = min(step_limit, deadline - time.monotonic())
        result = _solve_step(chains, routes, starts, chosen, free, moment, best_key, sw, limit, seed + steps)
        if result is None:
            continue
        new_starts, new_routes = result
        new_finishes = _finishes(chains, new_starts)
        key = (max(new_finishes), sum(new_finishes))
        if key < best_key:
            if on_improve is not None and key[0] < best_key[0]:
                on_improve(key[0])
            best_key, starts, improved = key, new_starts, improved + 1
            for r, route in zip(chosen, new_routes, strict=True):
                routes[r] = route
    operators = [[0] * len(row) for row in chains.durations]
    for o, route in enumerate(routes):
        for i, j in route:
            operators[i][j] = o
    best = Dispatch(tuple(tuple(row) for row in starts), tuple(tuple(row) for row in operators), best_key[0])
    return LnsResult(best, steps, improved)


def _neighbourhood(routes, starts, makespan, rng, routes_per_step, stays_per_step):
    """A few operators with stays around a random time, and their stays inside a window there."""
    t = int(rng.integers(0, max(1, makespan)))
    active = [r for r, route in enumerate(routes) if route and starts[route[0][0]][route[0][1]] <= t <= starts[route[-1][0]][route[-1][1]]]
    if len(active) < 2:
        active = [r for r, route in enumerate(routes) if route]
    chosen = sorted(rng.choice(active, size=min(routes_per_step, len(active)), replace=False).tolist())
    # Widen the window around t until about stays_per_step stays of the chosen routes are in it.
    moments = sorted(abs(starts[i][j] - t) for r in chosen for i, j in routes[r])
    reach = moments[min(len(moments), stays_per_step) - 1] if moments else 0
    free = {(i, j) for r in chosen for i, j in routes[r] if abs(starts[i][j] - t) <= reach}
    return chosen, free, t


def _solve_step(chains, routes, starts, chosen, free, moment, best_key, sw, limit, seed):
    """Re-insert ``free`` into the ``chosen`` routes; None unless CP-SAT finds a schedule."""
    durations, approach = chains.durations, chains.approach
    makespan_now = best_key[0]
    model = cp_model.CpModel()
    var = {}
    for i, row in enumerate(durations):
        clock = 0
        for j, d in enumerate(row):
            clock += approach[i][j]
            var[i, j] = model.new_int_var(clock, max(clock, makespan_now), f"s{i}_{j}")
            if j:
                model.add(var[i, j] >= var[i, j - 1] + durations[i][j - 1] + approach[i][j])
            clock += d
    finish = []
    for i, row in enumerate(durations):
        if row:
            end = model.new_int_var(0, makespan_now, f"f{i}")
            model.add(end == var[i, len(row) - 1] + row[-1] + chains.tail[i])
            finish.append(end)
    makespan = model.new_int_var(0, makespan_now, "makespan")
    model.add_max_equality(makespan, finish)

    def after(a, b):
        """Least time from a's start to b's start when one operator watches b right after a."""
        return durations[a[0]][a[1]] + (0 if a[0] == b[0] else sw)

    def follow(a, b, lit=None):
        if a[0] == b[0] and b[1] == a[1] + 1:
            return  # the chain already says so
        constraint = model.add(var[b] >= var[a] + after(a, b))
        if lit is not None:
            constraint.only_enforce_if(lit)

    # Kept order: the other routes whole; a chosen route's stays before and after its freed ones.
    sides = {}
    for r, route in enumerate(routes):
        if r in chosen:
            inside = [k for k, stay in enumerate(route) if stay in free]
            lo, hi = (inside[0], inside[-1] + 1) if inside else [sum(starts[i][j] < moment for i, j in route)] * 2
            prefix, suffix = route[:lo], route[hi:]
            sides[r] = (prefix, suffix)
            pairs = [*zip(prefix, prefix[1:]), *zip(suffix, suffix[1:])]
        else:
            pairs = list(zip(route, route[1:]))
        for a, b in pairs:
            follow(a, b)
    # The chosen routes as one circuit: entry_r -> freed stays -> exit_r -> entry_(r+1).
    free_list = sorted(free)
    node = {stay: k for k, stay in enumerate(free_list)}
    incumbent_next = {a: b for r in chosen for a, b in zip(routes[r], routes[r][1:])}
    count = len(free_list)
    arcs, hint = [], []
    # A path that leaves entry_r must come back at exit_r: every freed stay gets a route index.
    route_of = [model.new_int_var(0, len(chosen) - 1, f"route{k}") for k in range(count)]
    for k, r in enumerate(chosen):
        entry, exit_ = count + 2 * k, count + 2 * k + 1
        prefix, suffix = sides[r]
        first, last = (prefix[-1] if prefix else None), (suffix[0] if suffix else None)
        arcs.append((exit_, count + 2 * ((k + 1) % len(chosen)), model.new_constant(1)))
        direct = model.new_bool_var(f"empty{r}")
        arcs.append((entry, exit_, direct))
        if first is not None and last is not None:
            follow(first, last, direct)
        route_free = [stay for stay in routes[r] if stay in free]
        hint.append((direct, int(not route_free)))
        for stay in free_list:
            into = model.new_bool_var(f"in{r}_{node[stay]}")
            arcs.append((entry, node[stay], into))
            model.add(route_of[node[stay]] == k).only_enforce_if(into)
            if first is not None:
                follow(first, stay, into)
            hint.append((into, int(bool(route_free) and route_free[0] == stay)))
            out = model.new_bool_var(f"out{r}_{node[stay]}")
            arcs.append((node[stay], exit_, out))
            model.add(route_of[node[stay]] == k).only_enforce_if(out)
            if last is not None:
                follow(stay, last, out)
            hint.append((out, int(bool(route_free) and route_free[-1] == stay)))
    for a in free_list:
        for b in free_list:
            if a == b or (a[0] == b[0] and b[1] < a[1]):
                continue
            lit = model.new_bool_var(f"n{node[a]}_{node[b]}")
            arcs.append((node[a], node[b], lit))
            follow(a, b, lit)
            model.add(route_of[node[a]] == route_of[node[b]]).only_enforce_if(lit)
            hint.append((lit, int(incumbent_next.get(a) == b)))
    model.add_circuit(arcs)
    for (i, j), v in var.items():
        model.add_hint(v, starts[i][j])
    for lit, value in hint:
        model.add_hint(lit, value)
    for k, r in enumerate(chosen):
        for stay in routes[r]:
            if stay in free:
                model.add_hint(route_of[node[stay]], k)
    weight = len(finish) * max(1, makespan_now) + 1  # the makespan first, then the sum
    model.minimize(makespan * weight + sum(finish))
    solver = cp_model.CpSolver()
    solver.parameters.max_time_in_seconds = max(0.01, limit)
    solver.parameters.num_workers = 1
    solver.parameters.random_seed = seed % (2**31)
    status = solver.solve(model)
    if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        return None
    new_starts = [[solver.value(var[i, j]) for j in range(len(row))] for i, row in enumerate(durations)]
    successor = {}
    for u, v, lit in arcs:
        if solver.boolean_value(lit):
            successor[u] = v
    new_routes = []
    for k, r in enumerate(chosen):
        entry, exit_ = count + 2 * k, count + 2 * k + 1
        inserted, at = [], successor[entry]
        while at != exit_:
            inserted.append(free_list[at])
            at = successor[at]
        prefix, suffix = sides[r]
        new_routes.append(prefix + inserted + suffix)
    return new_starts, new_routes
