"""Event-driven dispatch: robots drive at full speed; a priority rule picks who gets a free operator.

Fast enough for 100,000 robots: each pass is a heap-based simulation, O(jobs log jobs).
"""

from __future__ import annotations

import heapq
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .bounds import problem_lower_bound, resource_bound, travel_bound
from ..model import Plan, Problem, Progress
from .jobs import JobChains, job_chains, require_entered_stays, require_operators
from .plans import plan_from_starts

logger = logging.getLogger(__name__)

# key(robot, job, remaining work from the job's start, release time) -> priority (lower first)
PriorityRule = Callable[[int, int, float, float], float]


@dataclass(frozen=True)
class Dispatch:
    """One dispatch pass: stay start times and operators per robot, and the makespan."""

    starts: tuple[tuple, ...]
    operators: tuple[tuple[int, ...], ...]
    makespan: float


def _remaining_work(chains: JobChains) -> list[list[float]]:
    """Per job: time from its start to the robot's goal at full speed."""
    remaining = []
    for i in range(chains.robot_count):
        d, a = chains.durations[i], chains.approach[i]
        rest, row = chains.tail[i], [0.0] * len(d)
        for j in range(len(d) - 1, -1, -1):
            row[j] = rest + d[j]
            rest = row[j] + a[j]
        remaining.append(row)
    return remaining


def dispatch(chains: JobChains, key: PriorityRule) -> Dispatch:
    """Simulate the mission once, starting a ready stay whenever an operator may take it.

    An operator that just finished with robot r may take r again at once, anyone else only
    after the switch time. Ties in ``key`` go to the robot released first.
    """
    m, sw = chains.robot_count, chains.switch_time
    durations, approach, tail = chains.durations, chains.approach, chains.tail
    remaining = _remaining_work(chains)
    starts = [[0] * len(d) for d in durations]
    assigned = [[0] * len(d) for d in durations]
    finish = list(tail)
    following = [0] * m
    ready_flag = [False] * m
    # events: (time, kind, who, version); kind 0 = stay ends (who = operator),
    # 1 = an idle operator's switch window closes, 2 = robot `who` reaches its next segment.
    events: list[tuple] = [(approach[i][0], 2, i, 0) for i in range(m) if durations[i]]
    heapq.heapify(events)
    ready: list[tuple] = []
    serial = 0
    fully_free = list(range(chains.operators - 1, -1, -1))
    last_robot = [-1] * chains.operators
    version = [0] * chains.operators
    idle_for: dict[int, int] = {}  # robot -> idle operator still inside its switch window

    def start(robot: int, operator: int, now) -> None:
        j = following[robot]
        starts[robot][j] = now
        assigned[robot][j] = operator
        following[robot] = j + 1
        ready_flag[robot] = False
        last_robot[operator] = robot
        version[operator] += 1
        heapq.heappush(events, (now + durations[robot][j], 0, operator, 0))

    while events:
        now = events[0][0]
        while events and events[0][0] == now:
            _, kind, who, ver = heapq.heappop(events)
            if kind == 0:
                robot = last_robot[who]
                j = following[robot]
                if j < len(durations[robot]):
                    heapq.heappush(events, (now + approach[robot][j], 2, robot, 0))
                else:
                    finish[robot] = now + tail[robot]
                if sw:
                    idle_for[robot] = who
                    heapq.heappush(events, (now + sw, 1, who, version[who]))
                else:
                    fully_free.append(who)
            elif kind == 1:
                if version[who] == ver:  # still idle since that stay ended
                    if idle_for.get(last_robot[who]) == who:
                        del idle_for[last_robot[who]]
                    fully_free.append(who)
            else:
                ready_flag[who] = True
                j = following[who]
                heapq.heappush(ready, (key(who, j, remaining[who][j], now), serial, who))
                serial += 1
        if idle_for:
            for robot in [r for r in idle_for if ready_flag[r]]:
                start(robot, idle_for.pop(robot), now)
        while fully_free and ready:
            robot = heapq.heappop(ready)[2]
            if not ready_flag[robot]:
                continue  # started by an operator that had just served it
            operator = idle_for.pop(robot, None)
            start(robot, fully_free.pop() if operator is None else operator, now)
    return Dispatch(
        tuple(tuple(row) for row in starts),
        tuple(tuple(row) for row in assigned),
        max(finish, default=0),
    )


def _static_rules(chains: JobChains) -> dict[str, PriorityRule]:
    d = chains.durations
    return {
        "most-work-remaining": lambda i, j, rem, t: -rem,
        "longest-tail": lambda i, j, rem, t: d[i][j] - rem,
        "most-critical-remaining": lambda i, j, rem, t: -sum(d[i][j:]),
        "longest-stay": lambda i, j, rem, t: -d[i][j],
        "shortest-stay": lambda i, j, rem, t: d[i][j],
        "first-come": lambda i, j, rem, t: t,
    }


def reversed_chains(chains: JobChains) -> JobChains:
    """The same mission with time running backwards: each robot drives from goal to start.

    A schedule of the reversed chains, mirrored (t -> C - t), is a schedule of the original
    one with the same makespan; switch times are symmetric, so they carry over too.
    """
    durations, approach, tail = [], [], []
    for d, a, t in zip(chains.durations, chains.approach, chains.tail, strict=True):
        durations.append(tuple(reversed(d)))
        approach.append((t, *reversed(a[1:])) if d else ())
        tail.append(a[0] if d else t)
    return JobChains(tuple(durations), tuple(approach), tuple(tail), chains.operators, chains.switch_time)


def _mirror(chains: JobChains, backward: Dispatch) -> Dispatch:
    """Map a schedule of the reversed chains back to forward time."""
    c = backward.makespan
    starts, operators = [], []
    for i, d in enumerate(chains.durations):
        k = len(d)
        starts.append(tuple(c - (backward.starts[i][k - 1 - j] + d[j]) for j in range(k)))
        operators.append(tuple(backward.operators[i][k - 1 - j] for j in range(k)))
    return Dispatch(tuple(starts), tuple(operators), c)


def justify(chains: JobChains, schedule: Dispatch, *, backward_chains: JobChains | None = None, rounds: int = 20) -> Dispatch:
    """Forward-backward improvement (justification, Valls et al. 2005) of a dispatch.

    Dispatch the reversed mission with the stays that end last going first, mirror it, then
    dispatch forward again with the stays that start first going first; repeat while the
    makespan shrinks. It packs the stays towards the mission's end and back, which closes
    the idle gaps a single non-delay pass leaves behind.
    """
    backward_chains = backward_chains or reversed_chains(chains)
    best = schedule
    for _ in range(rounds):
        ends = [[s + d for s, d in zip(row, dur)] for row, dur in zip(best.starts, chains.durations)]
        sizes = [len(d) for d in chains.durations]
        mirrored = _mirror(chains, dispatch(backward_chains, lambda i, j, rem, t: -ends[i][sizes[i] - 1 - j]))
        forward = dispatch(chains, lambda i, j, rem, t, s=mirrored.starts: s[i][j])
        candidate = min(forward, mirrored, key=lambda d: d.makespan)
        if candidate.makespan >= best.makespan:
            break
        best = candidate
    return best


@dataclass(frozen=True)
class GreedyResult:
    """The best dispatch found, the rule that found it, and how many passes were run."""

    best: Dispatch
    rule: str
    passes: int


def greedy_schedule(
    chains: JobChains,
    *,
    time_limit: float = 10.0,
    seed: int = 0,
    passes: int = 200,
    target: float = 0.0,
    progress: Callable[[float], None] | None = None,
    resume: GreedyResult | None = None,
) -> GreedyResult:
    """Run every priority rule, then seeded random perturbations of the best rule, each
    followed by :func:`justify`.

    Stops after ``passes`` passes (counting ``resume``'s), at ``time_limit`` seconds, or once
    the makespan reaches ``target`` (a lower bound). ``progress(makespan)`` is called on every
    improvement. ``resume`` is an earlier result of these chains that ran the priority rules:
    the search goes on from it with the perturbations.
    """
    deadline = time.monotonic() + time_limit
    # Real-valued makespans carry rounding noise: 1089.7000000000003 meets a bound of 1089.7.
    target = target * (1 + 1e-12) + 1e-9 if target > 0 else target
    rng = np.random.default_rng(seed)
    backward_chains = reversed_chains(chains)
    best: Dispatch | None = resume.best if resume else None
    best_rule, count = (resume.rule, resume.passes) if resume else ("", 0)

    def consider(result: Dispatch, rule: str) -> None:
        nonlocal best, best_rule
        if result.makespan > target:
            result = justify(chains, result, backward_chains=backward_chains)
        if best is None or result.makespan < best.makespan:
            best, best_rule = result, rule
            logger.debug("greedy %s: makespan %s", rule, result.makespan)
            if progress:
                progress(result.makespan)

    for name, rule in _static_rules(chains).items() if resume is None else ():
        consider(dispatch(chains, rule), name)
        count += 1
        if best.makespan <= target or count >= passes or time.monotonic() >= deadline:
            return GreedyResult(best, best_rule, count)
    while count < passes and time.monotonic() < deadline and best.makespan > target:
        # Perturb each robot's urgency a little: keeps the good rule's shape, breaks its ties.
        noise = (1.0 + 0.2 * rng.standard_normal(chains.robot_count)).tolist()
        consider(dispatch(chains, lambda i, j, rem, t, n=noise: -rem * n[i]), "most-work-remaining+random")
        count += 1
    return GreedyResult(best, best_rule, count)


def solve_greedy(
    problem: Problem,
    *,
    time_limit: float = 10.0,
    seed: int = 0,
    passes: int = 200,
    progress: Callable[[Progress], None] | None = None,
) -> Plan:
    """Plan by event-driven dispatch with several priority rules; keep the best.

    Parameters
    ----------
    problem : Problem
    time_limit : float, keyword-only
        Seconds for all passes together.
    seed : int, keyword-only
        Seed of the random tie-breaks.
    passes : int, keyword-only
        At most this many dispatch passes.
    progress : callable, optional
        Called with a :class:`Progress` on every improvement.
    """
    require_operators(problem)
    require_entered_stays(problem, "greedy")
    started = time.monotonic()
    chains = job_chains(problem)

    def report(makespan: float) -> None:
        if progress:
            progress(Progress("greedy", time.monotonic() - started, makespan, bound.value))

    # The priority rules against the trivial bounds first (a re-plan at run time is often
    # uncontended: the first rule meets its travel time); the other cheap bounds when those
    # passes do not meet them, the costly ones (a max flow per makespan tried) only when
    # those do not either, then the rest of the passes.
    bound = max(travel_bound(chains), resource_bound(chains), key=lambda b: b.value)
    rules = len(_static_rules(chains))
    result = greedy_schedule(chains, time_limit=0.2 * time_limit, seed=seed, passes=min(rules, passes), target=bound.value, progress=report)
    if result.best.makespan > bound.value * (1 + 1e-12) + 1e-9:
        bound = max(bound, problem_lower_bound(problem, seconds=0.0), key=lambda b: b.value)
    if result.best.makespan > bound.value * (1 + 1e-12) + 1e-9:
        full = problem_lower_bound(problem, upper=result.best.makespan, seconds=min(3.0, 0.3 * time_limit))
        bound = max(bound, full, key=lambda b: b.value)
        if result.passes < passes and result.best.makespan > bound.value * (1 + 1e-12) + 1e-9:
            result = greedy_schedule(
                chains,
                time_limit=max(0.05, time_limit - (time.monotonic() - started)),
                seed=seed,
                passes=passes,
                target=bound.value,
                progress=report,
                resume=result,
            )
    operator_of_stay = [op for row in result.best.operators for op in row]
    return plan_from_starts(
        problem,
        result.best.starts,
        operator_of_stay=operator_of_stay,
        lower_bound=bound.value,
        status="feasible",
        solver="greedy",
        stats={
            "seconds": round(time.monotonic() - started, 4),
            "passes": result.passes,
            "rule": result.rule,
            "bound": bound.name,
        },
    )


def serial_schedule(chains: JobChains, order: list[tuple[int, int]]) -> Dispatch:
    """Serial schedule generation: each stay, in ``order``, starts as early as its robot and
    the operators' capacity allow given the stays placed before it (no switch time).

    With ``order`` the start order of a feasible schedule no stay starts later than it did
    there: the stays placed earlier only moved left, so they occupy less of any later time.
    """
    p = chains.operators
    placed: list[tuple[float, float]] = []
    starts = [[0.0] * len(d) for d in chains.durations]
    ends = [0.0] * chains.robot_count
    for i, j in order:
        d = chains.durations[i][j]
        release = (ends[i] if j else 0.0) + chains.approach[i][j]
        for t in sorted({release, *(e for _, e in placed if e > release)}):
            # Capacity only drops at placed starts: test t and every start inside [t, t + d).
            points = [t, *(s for s, _ in placed if t < s < t + d)]
            if all(sum(1 for s, e in placed if s <= x < e) < p for x in points):
                break
        starts[i][j] = t
        ends[i] = t + d
        placed.append((t, t + d))
    finish = [chains.finish_time(i, starts[i]) for i in range(chains.robot_count)]
    operators = tuple(tuple(0 for _ in row) for row in starts)  # named later by colouring
    return Dispatch(tuple(tuple(row) for row in starts), operators, max(finish, default=0.0))
