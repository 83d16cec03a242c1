"""Lower bounds on the makespan, from the scheduling view (``jobs.py``).

docs/bounds.md states and proves each one. The switch, window and machine bounds count the
switch time (and hold with none); the rest ignore it, so they hold with any. All work on
real or scaled integer chains alike, except the preemptive bound (integer chains only).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_flow

from ..errors import InfeasibleError
from ..model import Problem
from .jobs import JobChains, ScaledChains, choose_scale, crew, floor_chains, job_chains, scale_chains, stay_needs

# Above this many jobs the window bounds try quantiles of the heads instead of every head.
_EXHAUSTIVE_JOBS = 3000
_QUANTILES = 256
# The preemptive bound (a max flow per makespan tried): skipped above this many jobs, without
# the robot layer above the second count, and its search stopped after so many seconds.
_PREEMPTIVE_JOBS = 6000
_ROBOT_LAYER_JOBS = 1500
_PREEMPTIVE_SECONDS = 3.0
# ... and stopped when one flow would have more stay-interval arcs than this (memory).
_PREEMPTIVE_ARCS = 2_000_000


@dataclass(frozen=True)
class LowerBound:
    """A lower bound on the makespan and the name of the argument that proves it."""

    value: float
    name: str


def _heads_tails_durations(chains: JobChains) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per job: earliest start (head), least time after its end (tail), duration."""
    heads, tails, durations = [], [], []
    for i in range(chains.robot_count):
        d, a = chains.durations[i], chains.approach[i]
        clock = 0.0
        for j in range(len(d)):
            clock += a[j]
            heads.append(clock)
            durations.append(d[j])
            clock += d[j]
        total = clock + chains.tail[i]
        clock = 0.0
        for j in range(len(d)):
            clock += a[j] + d[j]
            tails.append(total - clock)
    return np.asarray(heads, float), np.asarray(tails, float), np.asarray(durations, float)


def travel_bound(chains: JobChains) -> LowerBound:
    """No robot finishes before it has driven its trajectory at full speed."""
    value = max((chains.travel_time(i) for i in range(chains.robot_count)), default=0.0)
    return LowerBound(float(value), "travel")


def resource_bound(chains: JobChains) -> LowerBound:
    """Earliest critical start + total critical time / p + shortest tail."""
    heads, tails, durations = _heads_tails_durations(chains)
    if not len(durations) or chains.operators <= 0:
        return LowerBound(0.0, "resource")
    return LowerBound(float(heads.min() + durations.sum() / chains.operators + tails.min()), "resource")


def switch_bound(chains: JobChains) -> LowerBound:
    """The resource bound with what operators must spend between stays.

    In each operator's sequence every stay but the last has a successor. A successor of
    another robot costs the switch time w first; one of the same robot comes after that
    robot has driven at least the approach to its next stay, a gap g, during which the
    operator waits. So a stay followed in its operator's sequence costs at least
    c = min(w, g) after it (w for a robot's last stay), and at least n - p of the n stays
    are followed: the operators' time between the earliest critical start and the makespan
    minus the shortest tail holds the stays and the n - p smallest c.
    """
    w = chains.switch_time
    n = chains.job_count
    p = chains.operators
    if not w or p <= 0 or n <= p:
        return LowerBound(0.0, "switch")
    heads, tails, durations = _heads_tails_durations(chains)
    between = float(np.sort(_after(chains))[: n - p].sum())
    return LowerBound(float(heads.min() + (durations.sum() + between) / p + tails.min()), "switch")


def _window_and_machine(
    heads: np.ndarray, tails: np.ndarray, durations: np.ndarray, p: int, after: np.ndarray, w: float
) -> tuple[float, float]:
    """Best window bound and best parallel-machine bound over the suffixes of jobs by head.

    Window: for thresholds r0 <= head and q0 <= tail, the jobs above both need
    sum(d) / p of operator time between r0 and Cmax - q0.
    Parallel machine: if k operators serve a set J, their first jobs start no earlier than
    the k smallest heads and their last jobs leave at least the k smallest tails, so
    Cmax >= min over k <= p of (A_k + sum(d) + B_k) / k.
    With a switch time w both also count ``after`` (what must pass after a stay before its
    operator starts the next one, at most w, see :func:`switch_bound`): within the window,
    or between an operator's first and last job of J, every stay of J but the operator's
    last one in J is followed by that much, so the load grows by sum(after) - k w.
    """
    order = np.argsort(heads, kind="stable")
    heads, tails, durations, after = heads[order], tails[order], durations[order], after[order]
    n = len(heads)
    starts = np.unique(np.searchsorted(heads, np.unique(heads), side="left"))
    if n > _EXHAUSTIVE_JOBS:
        starts = np.unique(np.quantile(starts, np.linspace(0, 1, _QUANTILES)).astype(int))
    best_window, best_machine = 0.0, 0.0
    for first in starts:
        r0 = heads[first]
        suffix_tails, suffix_durations = tails[first:], durations[first:]
        by_tail = np.argsort(-suffix_tails, kind="stable")
        q_sorted = suffix_tails[by_tail]
        load = np.cumsum(suffix_durations[by_tail])
        gaps = np.cumsum(after[first:][by_tail])
        # Among equal tails only the last prefix counts (every job with tail >= q0).
        last_of_tie = np.r_[q_sorted[1:] != q_sorted[:-1], True]
        operators = np.minimum(p, np.arange(1, len(load) + 1))
        stretched = load + np.maximum(0.0, gaps - operators * w)
        window = r0 + q_sorted[last_of_tie] + stretched[last_of_tie] / p
        best_window = max(best_window, float(window.max()))
        k = np.arange(1, min(p, len(suffix_tails)) + 1)
        a_k = np.cumsum(heads[first : first + len(k)])
        b_k = np.cumsum(q_sorted[::-1][: len(k)])
        machine = (a_k + load[-1] + np.maximum(0.0, gaps[-1] - k * w) + b_k) / k
        best_machine = max(best_machine, float(machine.min()))
    return best_window, best_machine


def _after(chains: JobChains) -> np.ndarray:
    """Per job (in :func:`_heads_tails_durations` order): min(w, the robot's gap to its next stay)."""
    w = chains.switch_time
    costs = []
    for approach in chains.approach:
        costs += [min(w, approach[j + 1]) for j in range(len(approach) - 1)] + ([w] if approach else [])
    return np.asarray(costs, float)


def window_bounds(chains: JobChains) -> tuple[LowerBound, LowerBound]:
    """The resource bound over every time window, and the parallel-machine bound."""
    heads, tails, durations = _heads_tails_durations(chains)
    if not len(durations) or chains.operators <= 0:
        return LowerBound(0.0, "window"), LowerBound(0.0, "machines")
    p, w, after = chains.operators, float(chains.switch_time), _after(chains)
    window_a, machine_a = _window_and_machine(heads, tails, durations, p, after, w)
    # The same argument with time reversed (tails as heads) finds other sets.
    window_b, machine_b = _window_and_machine(tails, heads, durations, p, after, w)
    suffix = " with switches" if w else ""
    return LowerBound(max(window_a, window_b), "window" + suffix), LowerBound(max(machine_a, machine_b), "machines" + suffix)


def _preemptive_feasible(robots: np.ndarray, heads: np.ndarray, tails: np.ndarray, durations: np.ndarray, p: int, makespan: int) -> bool:
    """Whether the stays fit by ``makespan`` if they could be cut into pieces: a max flow.

    Source -> stay (its duration) -> (robot, interval) (the interval's length: a robot is in
    one stay at a time) -> interval (p times its length: p operators) -> sink, over the
    intervals between consecutive heads and deadlines (makespan - tail).
    """
    deadlines = makespan - tails
    if np.any(heads + durations > deadlines):
        return False
    points = np.unique(np.concatenate([heads, deadlines]))
    lengths = np.diff(points)
    k = len(lengths)
    n = len(heads)
    first = np.searchsorted(points, heads)  # intervals first .. last - 1 lie in the window
    last = np.searchsorted(points, deadlines)
    counts = last - first
    if counts.sum() > _PREEMPTIVE_ARCS:
        raise OverflowError("too many stay-interval arcs")  # wide windows: days of slack
    stay_of = np.repeat(np.arange(n), counts)
    interval_of = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts) + np.repeat(first, counts)
    # Nodes: 0 source, 1..n stays, then the used (robot, interval) pairs, the intervals, the sink.
    pair_key = robots[stay_of].astype(np.int64) * k + interval_of
    pairs, pair_of = np.unique(pair_key, return_inverse=True)
    base_pair = 1 + n
    base_interval = base_pair + len(pairs)
    sink = base_interval + k
    tail_nodes = np.concatenate([
        np.zeros(n, np.int64),
        1 + stay_of,
        base_pair + np.arange(len(pairs)),
        base_interval + np.arange(k),
    ])
    head_nodes = np.concatenate([
        1 + np.arange(n),
        base_pair + pair_of,
        base_interval + pairs % k,
        np.full(k, sink),
    ])
    capacity = np.concatenate([durations, lengths[interval_of], lengths[pairs % k], p * lengths]).astype(np.int64)
    if capacity.max(initial=0) >= 2**31:
        raise OverflowError("capacities beyond int32")  # then no flow is tried at all
    graph = csr_matrix((capacity.astype(np.int32), (tail_nodes, head_nodes)), shape=(sink + 1, sink + 1))
    return int(maximum_flow(graph, 0, int(sink)).flow_value) == int(durations.sum())


def preemptive_bound(chains: JobChains[int], start: int, *, time_limit: float = _PREEMPTIVE_SECONDS) -> LowerBound:
    """The least makespan >= ``start`` (a lower bound of ``chains``) at which the preemptive
    relaxation is feasible.

    Relaxing only that a stay runs in one piece on one operator (a robot still watched in one
    stay at a time, every stay inside [head, makespan - tail], at most p at once) gives a
    feasibility test by maximum flow (after Horn 1974; docs/bounds.md). It
    counts the idle operators that the window bounds cannot see: times when fewer than p
    stays can be watched. Integer chains only (scaled data); the search gallops from
    ``start`` and then bisects, and after ``time_limit`` seconds returns one more than the
    largest makespan it has refuted. Above a few thousand stays it drops the robot layer.
    """
    n = chains.job_count
    if not n or chains.operators <= 0 or n > _PREEMPTIVE_JOBS or not _integers(chains):
        return LowerBound(0.0, "preemptive")
    deadline = time.monotonic() + time_limit
    heads, tails, durations = (x.astype(np.int64) for x in _heads_tails_durations(chains))
    if n > _ROBOT_LAYER_JOBS:
        robots = np.arange(n)  # each stay its own "robot": a weaker, smaller network
    else:
        robots = np.repeat(np.arange(chains.robot_count), [len(d) for d in chains.durations])
    p = chains.operators

    def feasible(makespan: int) -> bool:
        return _preemptive_feasible(robots, heads, tails, durations, p, makespan)

    low = start - 1  # the largest makespan proven infeasible: low + 1 is a bound
    try:
        if feasible(start):
            return LowerBound(float(start), "preemptive")
        low, step = start, 1
        while time.monotonic() < deadline and not feasible(low + step):
            low, step = low + step, 2 * step
        high = low + step
        while high - low > 1 and time.monotonic() < deadline:
            middle = (low + high) // 2
            low, high = (low, middle) if feasible(middle) else (middle, high)
    except OverflowError:  # a network too big for memory or int32: what was refuted stands
        pass
    return LowerBound(float(max(0, low + 1)), "preemptive")


def _integers(chains: JobChains) -> bool:
    values = [chains.switch_time, *chains.tail, *(x for row in chains.durations for x in row), *(x for row in chains.approach for x in row)]
    return all(isinstance(x, (int, np.integer)) for x in values)


def lower_bounds(chains: JobChains, *, upper: float | None = None, seconds: float = _PREEMPTIVE_SECONDS) -> list[LowerBound]:
    """Every bound this module knows, weakest argument first: the preemptive one on integer
    chains, searched from the best of the others, unless they already reach ``upper`` (the
    makespan of a known schedule: nothing left to prove), for at most ``seconds`` (0: the
    cheap bounds only)."""
    bounds = [travel_bound(chains), resource_bound(chains), *window_bounds(chains), switch_bound(chains)]
    best = max(b.value for b in bounds)
    if seconds > 0 and _integers(chains) and (upper is None or best < upper * (1 - 1e-12)):
        bounds.append(preemptive_bound(chains, math.ceil(best - 1e-9), time_limit=seconds))
    return bounds


def best_lower_bound(chains: JobChains, *, upper: float | None = None, seconds: float = _PREEMPTIVE_SECONDS) -> LowerBound:
    """The strongest of :func:`lower_bounds` (the first one on ties)."""
    best = LowerBound(0.0, "none")
    for bound in lower_bounds(chains, upper=upper, seconds=seconds):
        if bound.value > best.value * (1 + 1e-12):
            best = bound
    return best


def ceil_bound(value: float) -> int:
    """A bound on an integer model's makespan, rounded up (past float noise) to a whole unit."""
    return math.ceil(value - 1e-9 * max(1.0, value))


def rounded_lower_bound(
    real: JobChains,
    scaled: ScaledChains,
    integer: LowerBound | None = None,
    *,
    upper: float | None = None,
    seconds: float = _PREEMPTIVE_SECONDS,
) -> LowerBound:
    """The best bound of ``real``, or that of ``scaled`` rounded up to a whole unit when larger.

    When every time in the data is a multiple of a quantum q (0.1 s, say), so is the optimal
    makespan, so a bound of 179.05 proves 179.1. ``integer`` is ``best_lower_bound(scaled.chains)``
    when the caller has it already; ``upper`` a known makespan in seconds and ``seconds`` the
    preemptive search's time (see :func:`lower_bounds`).
    """
    bound = best_lower_bound(real)
    # Rounded up, the data prove bounds on a stretched clock only; with a dilation the
    # preemptive bound is searched on the data rounded down instead (below).
    exact_data = scaled.dilation == 0
    integer = integer or best_lower_bound(
        scaled.chains, upper=None if upper is None else upper * scaled.scale, seconds=seconds if exact_data else 0.0
    )
    rounded = scaled.real_bound(ceil_bound(integer.value))
    if rounded > bound.value:
        bound = LowerBound(rounded, f"{integer.name}, rounded to the data's quantum")
    if not exact_data and seconds > 0 and (upper is None or bound.value < upper * (1 - 1e-12)):
        # Rounded down, the data are a relaxation whose optimum (a whole number of units:
        # integer data) is at most the real optimum times the scale: its bound holds undivided.
        floored = floor_chains(real, scaled.scale)
        # The search starts from the rounded-down data's own bound: the real bound times the
        # scale may exceed their optimum.
        start = ceil_bound(best_lower_bound(floored, seconds=0.0).value)
        below = preemptive_bound(floored, start, time_limit=seconds).value / scaled.scale
        if below > bound.value:
            bound = LowerBound(below, "preemptive, on the data rounded down")
    return bound


def problem_lower_bound(problem: Problem, *, upper: float | None = None, seconds: float = _PREEMPTIVE_SECONDS) -> LowerBound:
    """:func:`rounded_lower_bound` of ``problem`` at the exact solver's scale."""
    real = job_chains(problem)
    return rounded_lower_bound(real, scale_chains(real, choose_scale(real)), upper=upper, seconds=seconds)


# The per-skill load bound tries every union of this many kinds of stays (by who may watch
# them); with more kinds, each kind alone and all together.
_TEAM_KINDS = 10


def team_lower_bound(problem: Problem, *, seconds: float = 0.0) -> LowerBound:
    """A bound for named operators (docs/bounds.md, "Operators who are people"): the bound of
    the same mission with identical, always available operators; per set S of kinds of stays,
    the operator time they need (count x duration) against the time the operators able to
    watch them are on shift, from S's earliest start, plus S's shortest way home; and per
    stay, its earliest end with enough able operators on shift, plus its way home. ``seconds``
    bounds the preemptive bound's search (0: the cheap bounds only).

    Raises :class:`InfeasibleError` when the shifts cannot hold the stays that need them."""
    team, needs = crew(problem), stay_needs(problem)
    relaxed = Problem(problem.operators, tuple(_one_operator_each(r) for r in problem.robots), problem.switch_time)
    best = problem_lower_bound(relaxed, seconds=seconds)  # seconds: for the preemptive bound
    chains = job_chains(problem)
    windows = [op.available if op.available is not None else ((0.0, math.inf),) for op in team]
    kinds: dict[tuple[int, ...], list[tuple[float, float, float, int]]] = {}  # able -> (head, duration, rest, count)
    for i in range(chains.robot_count):
        clock, total = 0.0, chains.travel_time(i)
        for j, d in enumerate(chains.durations[i]):
            clock += chains.approach[i][j]
            need = needs[i][j]
            rest = total - clock - d
            kinds.setdefault(need.able, []).append((clock, d, rest, need.count))
            end = _earliest_end([windows[o] for o in need.able], need.count, clock, d)
            if end == math.inf:
                names = ", ".join(team[o].name for o in need.able)
                raise InfeasibleError(f"infeasible: robot {problem.robots[i].name}'s critical segment {j} needs {need.count} of {names} on shift together for {d:g} s after t={clock:g}; their shifts never allow it")
            if end + rest > best.value:
                best = LowerBound(end + rest, "shifts (earliest end of a stay)")
            clock += d
    keys = list(kinds)
    subsets = [[k] for k in keys] + [keys]
    if len(keys) <= _TEAM_KINDS:
        subsets = [[keys[b] for b in range(len(keys)) if mask >> b & 1] for mask in range(1, 1 << len(keys))]
    for subset in subsets:
        stays = [s for k in subset for s in kinds[k]]
        able = sorted(set().union(*subset))
        head, rest = min(s[0] for s in stays), min(s[2] for s in stays)
        load = sum(s[1] * s[3] for s in stays)
        end = _time_to_work(load, [windows[o] for o in able], head)
        if end == math.inf:
            names = ", ".join(team[o].name for o in able)
            raise InfeasibleError(f"infeasible: {len(stays)} stays need {load:g} s of the time of {names}, more than their shifts hold after t={head:g}")
        if end + rest > best.value * (1 + 1e-12):
            best = LowerBound(end + rest, "load of the operators able to watch them (skills, shifts)")
    return best


def _one_operator_each(robot):
    """The robot with every segment needing one operator of any skill (a relaxation)."""
    return replace(robot, type=None, needs=())


def _earliest_end(windows: list[tuple[tuple[float, float], ...]], count: int, head: float, duration: float) -> float:
    """The earliest end of a stay of ``duration`` starting at or after ``head`` while
    ``count`` of these operators are on shift (inf: never); some best start is ``head`` or a
    shift's start."""
    best = math.inf
    for t in sorted({head, *(a for w in windows for a, _ in w if a >= head)}):
        if sum(any(a <= t + 1e-9 and t + duration <= b + 1e-9 for a, b in w) for w in windows) >= count:
            return t + duration
    return best


def _time_to_work(load: float, windows: list[tuple[tuple[float, float], ...]], head: float) -> float:
    """The least T with the operators' shift time in [head, T] summing to ``load``."""
    pieces = sorted((max(a, head), b) for w in windows for a, b in w if b > head)
    if load <= 0:
        return head
    # The shift time up to T is piecewise linear in T; walk its breakpoints.
    points = sorted({p for a, b in pieces for p in (a, b) if math.isfinite(p)} | {head})
    done, previous = 0.0, head
    for point in points + [math.inf]:
        active = sum(1 for a, b in pieces if a <= previous and b > previous)
        if active and done + active * (point - previous) >= load:
            return previous + (load - done) / active
        done += active * (point - previous) if math.isfinite(point) else 0.0
        previous = point
    return math.inf
