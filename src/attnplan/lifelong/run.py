"""A lifelong run: ticks of planning and execution, with delays, and its record and metrics.

Per tick t (1 s): tasks are revealed (the pool) and assigned, the planner plans the step
(``planner.StepPlanner``) and robots execute it. Execution is the reality the plan meets:
robots that are delayed (LoRR's ``delayConfig``) stand still, a robot about to enter a
dangerous cell without an operator is held at the boundary by the attention arbiter
(``execution.arbiter``, the controller's), and a robot whose next cell is not vacated
waits with it (so delays can neither make two robots meet nor deadlock them: a robot never
moves into a cell whose robot stays). The record (format ``attnplan.lifelong-run/1``) is
what happened; ``check`` verifies it over the whole horizon.
"""

from __future__ import annotations

import json
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..check_lifelong import check_run
from ..errors import PlanCheckError
from ..execution.arbiter import AttentionArbiter
from ..files import write_atomic
from ..mapf.graph import grid_graph
from ..model import Operator
from . import RUN_FORMAT
from .planner import StepPlanner, hold, stay_estimate
from .problem import LifelongProblem, Task, tasks_of

SHIFT_GRACE = 5.0
STUCK = 3  # ticks standing still after which a robot no longer goes around the zones  # an operator keeps watching a delayed robot up to this long past a shift's end
MODES = ("attention", "unlimited", "unaware", "pibt")
MODE_TEXT = {
    "attention": "attnplan: planned with the operators",
    "unlimited": "(a) operators unlimited",
    "unaware": "(b) operator-unaware planning, runtime arbiter",
    "pibt": "(c) plain PIBT: first-come tasks, operator-unaware, runtime arbiter",
}


@dataclass
class RunResult:
    """What a run did: its record (JSON-ready) and its metrics."""

    record: dict[str, Any]
    metrics: dict[str, Any]
    plan_times: list[float] = field(default_factory=list)


def run_lifelong(
    problem: LifelongProblem, duration: int, *, seed: int = 0, mode: str = "attention", plan_time_limit: float = 1.0,
    progress: Callable[[int, int], None] | None = None,
) -> RunResult:
    """Run ``problem`` for ``duration`` ticks. ``mode``: ``attention`` (attnplan), or a
    baseline: ``unlimited`` (as many operators as can ever be needed), ``unaware``
    (operator-unaware planning, the runtime arbiter only), ``pibt`` (plain PIBT with
    first-come task assignment, the runtime arbiter only). ``progress(tick, finished)``
    is told every 50 ticks. A planning call past ``plan_time_limit`` seconds is counted
    (``plan_overruns``); its step is still taken (the planner's work is bounded)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, not {mode!r}")
    grid = problem.grid
    graph = grid_graph(grid)
    n = problem.robots
    vertex = graph.index
    here = np.array([vertex[y, x] for x, y in problem.starts], np.int64)
    danger = grid.dangerous[graph.ys, graph.xs].copy()
    # Per vertex, a dangerous neighbour (-1: none): where a hemmed-in robot would make way.
    neighbour_danger = np.where(graph.neighbours >= 0, danger[np.maximum(graph.neighbours, 0)], False)
    entry_of = np.where(neighbour_danger.any(axis=1), graph.neighbours[np.arange(len(danger)), np.argmax(neighbour_danger, axis=1)], -1)
    zone_need = np.array([_need_at(grid, (int(x), int(y))) for x, y in zip(graph.xs, graph.ys)], object) if danger.any() else None
    crew, arbiter = _arbiter(problem, mode)
    able_cache: dict[tuple, tuple[int, ...] | None] = {}

    def able(i: int, v: int) -> tuple[tuple[int, ...] | None, int]:
        skill, count = zone_need[v]
        skills = frozenset(x for x in (problem.types[i], skill) if x is not None)
        if mode == "unlimited" or not problem.team:
            return None, count
        key = skills
        if key not in able_cache:
            able_cache[key] = tuple(k for k, o in enumerate(crew) if o.can_watch(skills))
        return able_cache[key], count

    planner = StepPlanner(graph, danger, n, seed)
    rng = np.random.default_rng([seed, 29])
    tasks = tasks_of(problem, duration)
    pool_size = problem.reveal
    revealed: list[dict[str, Any]] = []  # the record's tasks
    pending: deque[int] = deque()  # ids of revealed, unassigned tasks (oldest first)
    active_count = 0  # revealed and not finished
    next_task = 0
    task_of = [-1] * n
    errand_of = [0] * n
    goal = here.copy()
    elapsed = np.zeros(n, np.int64)  # ticks since the robot last reached an errand: PIBT's priority
    still = np.zeros(n, np.int64)  # ticks since the robot last moved
    segment_no = [0] * n  # the arbiter's segment numbers: one per zone visit
    granted = np.zeros(n, bool)
    granted_at = np.zeros(n, np.int64)
    moves: list[list[list[int]]] = [[[0, int(x), int(y)]] for x, y in problem.starts]
    delays = _DelayDrawer(problem, n, seed)
    waiting_for_operator = 0
    mean_stay = 5.0  # ticks a stay takes (moving average): what a place in the queue costs
    plan_times: list[float] = []
    overruns = 0
    finished = 0
    latencies: list[int] = []
    names = problem.names

    def reveal(t: int) -> None:
        nonlocal next_task
        if pool_size is not None:
            cycle = len(tasks)
            while active_count < pool_size:
                _add(next_task, tasks[next_task % cycle], t)
                next_task += 1
        else:
            while next_task < len(tasks) and (tasks[next_task].release or 0.0) <= t:
                _add(next_task, tasks[next_task], t)
                next_task += 1

    def _add(k: int, task: Task, t: int) -> None:
        nonlocal active_count
        revealed.append({"id": k, "errands": [list(c) for c in task.errands], "revealed": t, "robot": None, "done": []})
        pending.append(k)
        active_count += 1

    def errand_vertex(k: int, j: int) -> int:
        x, y = revealed[k]["errands"][j]
        return int(vertex[y, x])

    def assign(t: int) -> None:
        free = [i for i in range(n) if task_of[i] < 0]
        if not free or not pending:
            return
        if mode == "pibt":
            for i in free:
                if not pending:
                    return
                _take(i, pending.popleft())
            return
        # Nearest first errand: robots in order of how long they have waited, each taking the
        # closest pending task (distances from the errands' rows: one BFS per errand cell).
        ids = list(pending)
        firsts = [errand_vertex(k, 0) for k in ids]
        planner.distances.ensure(firsts)
        free.sort(key=lambda i: -elapsed[i])
        # (tasks, free robots): steps from each free robot to each task's first errand.
        steps = np.stack([planner.distances.row(g)[here[free]] for g in firsts]).astype(np.int64)
        steps = steps * len(ids) + np.arange(len(ids))[:, None]  # ties: the older task
        taken = np.zeros(len(ids), bool)
        for column, i in enumerate(free[: len(ids)]):
            best = int(np.argmin(np.where(taken, np.iinfo(np.int64).max, steps[:, column])))
            taken[best] = True
            _take(i, ids[best])
        for k in (ids[j] for j in np.nonzero(taken)[0]):
            pending.remove(k)

    def _take(i: int, k: int) -> None:
        task_of[i], errand_of[i] = k, 0
        revealed[k]["robot"] = names[i]
        goal[i] = errand_vertex(k, 0)

    def arrive(t: int) -> None:
        """Errands reached at tick t (robots standing on their next errand)."""
        nonlocal finished, active_count
        for i in np.nonzero(here == goal)[0].tolist():
            k = task_of[i]
            if k < 0:
                continue
            entry = revealed[k]
            while errand_of[i] < len(entry["errands"]) and errand_vertex(k, errand_of[i]) == here[i]:
                entry["done"].append(t)
                errand_of[i] += 1
                elapsed[i] = 0
            if errand_of[i] == len(entry["errands"]):
                finished += 1
                active_count -= 1
                latencies.append(t - entry["revealed"])
                task_of[i] = -1
                goal[i] = here[i]
            else:
                goal[i] = errand_vertex(k, errand_of[i])

    def request(i: int, v: int, t: int, *, making_way: bool = False) -> None:
        """Robot i asks for the operators of dangerous vertex v: robots on their way first,
        longest waiting first; robots that only make way after them."""
        if names[i] in arbiter.waiting:
            return
        who, count = able(i, v)
        stay = stay_estimate(planner, v, int(goal[i]))
        segment_no[i] += 1
        arbiter.request(names[i], segment_no[i], priority=(making_way, -int(elapsed[i]), i), now=float(t), able=who, count=count,
                        duration=float(stay + 1))

    index_of = {name: i for i, name in enumerate(names)}

    def grant(t: int) -> None:
        for g in arbiter.grant_ready(float(t)):
            granted[index_of[g.robot]] = True
            granted_at[index_of[g.robot]] = t

    # Robots that start in danger are watched from the first instant (validated: enough operators).
    if zone_need is not None:
        for i in np.nonzero(danger[here])[0].tolist():
            request(i, int(here[i]), 0)
        grant(0)
    reveal(0)
    arrive(0)
    # Preprocessing, before the clock runs (LoRR's too): compile the kernels, and the
    # distances to the first pool's errands.
    planner.distances.ensure([errand_vertex(k, 0) for k in pending])
    planner.set_goals(goal)
    planner.step(here, np.arange(n), np.zeros(n, bool))
    for t in range(duration):
        started = time.perf_counter()
        reveal(t)
        assign(t)
        fenced = np.zeros(n, bool)
        if zone_need is not None and mode in ("attention", "unlimited"):
            # Outside the zones, without an operator: around them when that is not much longer.
            # A robot that has stood still a while (hemmed in, say, in a corridor whose
            # other end is a zone) asks to go through instead.
            outside = ~danger[here] & ~granted & (still < STUCK)
            # The longer the queue for the operators, the longer a detour that still pays.
            queue = len(arbiter.waiting) * mean_stay / max(1, len(crew))
            around = outside & planner.detour_pays(here, goal, extra=queue)
            planner.set_goals(goal, around)
        else:
            planner.set_goals(goal)
        if zone_need is not None:
            wish = planner.next_cells(here)
            enters = (~danger[here]) & danger[wish]
            # A robot hemmed in at a zone's boundary asks too: with an operator it may be
            # pushed into the zone to make way (a corridor whose end is a zone).
            hemmed = (~danger[here]) & (still >= STUCK) & (entry_of[here] >= 0) & ~enters
            wish = np.where(hemmed, entry_of[here], wish)
            enters |= hemmed
            # Grants and requests of robots whose way no longer enters a zone are given back.
            # So are those of robots granted a while ago that are still outside (held up at
            # the boundary): the operator goes to another, and they ask again.
            for i in np.nonzero(granted & ~danger[here] & (~enters | (t - granted_at > STUCK)))[0].tolist():
                arbiter.release(names[i], float(t))
                granted[i] = False
            for name in [name for name in arbiter.waiting if not enters[index_of[name]]]:
                arbiter.withdraw(name)
            if mode in ("attention", "unlimited"):
                for i in np.nonzero(enters & ~granted)[0].tolist():
                    request(i, int(wish[i]), t, making_way=bool(hemmed[i]))
                grant(t)
                fenced = (~danger[here]) & ~granted
                waiting_for_operator += int((enters & ~granted).sum())
        inside = danger[here] if zone_need is not None else np.zeros(n, bool)
        key = elapsed + (1 << 40) * inside + (1 << 39) * granted + rng.random(n)
        order = np.argsort(-key, kind="stable")
        q_to = planner.step(here, order, fenced)
        took = time.perf_counter() - started
        plan_times.append(took)
        overruns += took > plan_time_limit
        # -- execution ------------------------------------------------------------------------
        stay = delays.delayed(t)
        if zone_need is not None:
            entering = (q_to != here) & ~danger[here] & danger[q_to] & ~granted & ~stay
            if entering.any():  # the runtime arbiter: no entry without an operator
                for i in np.nonzero(entering)[0].tolist():
                    request(i, int(q_to[i]), t)
                grant(t)
                held = entering & ~granted
                waiting_for_operator += int(held.sum())
                stay |= held
        q_to = hold(here, q_to, stay, len(graph.xs))
        left = (q_to != here)
        for i in np.nonzero(left)[0].tolist():
            v = int(q_to[i])
            moves[i].append([t + 1, int(graph.xs[v]), int(graph.ys[v])])
        if zone_need is not None:
            for i in np.nonzero(left & danger[here] & ~danger[q_to])[0].tolist():
                arbiter.release(names[i], float(t + 1))  # out of the zone: its operators are free
                granted[i] = False
                mean_stay += 0.05 * (t + 1 - granted_at[i] - mean_stay)  # how long a stay takes, lately
        still = np.where(left, 0, still + 1)
        here = q_to.astype(np.int64)
        elapsed += 1
        arrive(t + 1)
        if progress is not None and (t + 1) % 50 == 0:
            progress(t + 1, finished)
    arbiter.close(float(duration))
    attention = [
        {"operator": crew[a.operator].name, "robot": a.robot, "start": float(a.start), "end": float(a.end)}
        for a in sorted(arbiter.attention, key=lambda a: (a.start, a.operator)) if a.end > a.start
    ]
    times = np.asarray(plan_times) if plan_times else np.zeros(1)
    on_shift = sum(_on_shift(o, duration) for o in crew) if zone_need is not None else 0.0
    metrics = {
        "mode": mode,
        "ticks": duration,
        "tasks_finished": finished,
        "throughput_per_hour": round(finished * 3600.0 / duration, 3) if duration else 0.0,
        "latency_p50": _quantile(latencies, 0.5),
        "latency_p95": _quantile(latencies, 0.95),
        "operator_utilisation": round(sum(a["end"] - a["start"] for a in attention) / on_shift, 4) if on_shift else 0.0,
        "waiting_for_operator": waiting_for_operator,
        "plan_time_p50": round(float(np.quantile(times, 0.5)), 6),
        "plan_time_p99": round(float(np.quantile(times, 0.99)), 6),
        "plan_time_max": round(float(times.max()), 6),
        "plan_overruns": overruns,
    }
    record = {
        "format": RUN_FORMAT,
        "problem": problem.source,
        "duration": duration,
        "seed": seed,
        "shift_grace": SHIFT_GRACE,
        "robots": [{"name": name, "moves": m} for name, m in zip(names, moves)],
        "attention": attention,
        "tasks": revealed,
        "metrics": metrics,
    }
    return RunResult(record, metrics, plan_times)


def checked_run(problem: LifelongProblem, duration: int, **options) -> RunResult:
    """:func:`run_lifelong`, its record verified by the independent checker
    (``check_lifelong``): the metrics' ``collisions`` (robots in one cell, swaps) and
    ``violations`` (everything else: supervision, skills, shifts, tasks) are its counts.

    Raises
    ------
    PlanCheckError
        When the checker finds anything: a record that breaks the rules is a bug of the
        planner or the executor, never a result (the message names the first finding).
    """
    result = run_lifelong(problem, duration, **options)
    findings = check_run(unlimited(problem) if options.get("mode") == "unlimited" else problem, result.record)
    collisions = _count(findings, ("collision", "swap"))
    result.metrics.update(collisions=collisions, violations=_count(findings, None) - collisions)
    if findings:
        raise PlanCheckError(f"the run's record breaks the rules ({len(findings)} finding(s), first: {findings[0]}); please report this bug")
    return result


def _count(findings: list[str], kinds: tuple[str, ...] | None) -> int:
    """How many findings of ``kinds`` (None: all) the checker reports; its lists are cut
    short with a line "... and N more (M in all)"."""
    total = 0
    for kind in {line.split(":", 1)[0] for line in findings}:
        if kinds is not None and kind not in kinds:
            continue
        mine = [line for line in findings if line.startswith(f"{kind}:")]
        cut = next((line for line in mine if " more (" in line and line.endswith(" in all)")), None)
        total += int(cut.rsplit("(", 1)[1].split()[0].replace(",", "")) if cut else len(mine)
    return total


def write_run(record: dict[str, Any], path) -> None:
    """Write a run record atomically, as compact JSON (5,000 ticks of 400 robots)."""
    write_atomic(path, lambda handle: (json.dump(record, handle, separators=(",", ":"), allow_nan=False), handle.write("\n")))


def _need_at(grid, cell) -> tuple[str | None, int] | None:
    zone = grid.zone_at(cell)
    return None if zone is None else (zone.skill, zone.operators)


def unlimited(problem: LifelongProblem) -> LifelongProblem:
    """Baseline (a): ``problem`` with one always-on operator for every robot and operator a
    zone can ask for, each with every skill a zone or a robot's type can ask for."""
    most = max((z.operators for z in problem.grid.zones), default=1)
    skills = frozenset(z.skill for z in problem.grid.zones if z.skill) | frozenset(t for t in problem.types if t)
    team = tuple(Operator(f"operator {k + 1}", skills) for k in range(problem.robots * most))
    return replace(problem, operators=len(team), team=team)


def _arbiter(problem: LifelongProblem, mode: str) -> tuple[tuple[Operator, ...], AttentionArbiter]:
    """The operators of a run (baseline (a): :func:`unlimited`'s) and the arbiter that grants them."""
    if mode == "unlimited":
        problem = unlimited(problem)
    crew = problem.crew
    return crew, AttentionArbiter(len(crew), problem.switch_time, team=problem.team, shift_grace=SHIFT_GRACE)


def _on_shift(operator: Operator, duration: int) -> float:
    if operator.available is None:
        return float(duration)
    return sum(max(0.0, min(b, duration) - max(a, 0.0)) for a, b in operator.available)


def _quantile(values: list[int], q: float) -> float | None:
    return None if not values else round(float(np.quantile(values, q)), 3)


class _DelayDrawer:
    """LoRR's delays: who stands still at each tick (robots already delayed stay so)."""

    def __init__(self, problem: LifelongProblem, robots: int, seed: int) -> None:
        self.config = problem.delays
        self.until = np.zeros(robots, np.int64)
        self.rng = np.random.default_rng([self.config.seed if self.config else 0, seed])

    def delayed(self, t: int) -> np.ndarray:
        config, until = self.config, self.until
        busy = until > t
        if config is None or config.p_delay <= 0:
            return busy
        free = np.nonzero(~busy)[0]
        if config.event_model == "bernoulli":
            hit = free[self.rng.random(free.size) < config.p_delay]
        else:
            count = min(free.size, int(self.rng.poisson(until.size * config.p_delay)))
            hit = self.rng.choice(free, size=count, replace=False) if count else free[:0]
        if hit.size:
            low, high = config.min_delay, config.max_delay
            if config.duration_model == "uniform":
                lengths = self.rng.integers(low, high + 1, size=hit.size)
            else:
                span = high - low
                lengths = np.clip(np.rint(self.rng.normal(low + config.mean_ratio * span, max(1e-9, config.std_ratio * span), size=hit.size)), low, high).astype(np.int64)
            until[hit] = t + lengths
        return until > t
