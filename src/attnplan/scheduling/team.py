"""Operators who are people: skills, shifts, and segments that need several of them.

A stay (robot i, segment j) needs ``count`` operators at once, each with the segment's skills,
on shift for the whole stay. Serial schedule generation places the stays in a priority order
(greedy, and the re-timing of RRT* and lattice paths); CP-SAT places them exactly, with an
optional interval per compatible operator and the operators' time off as fixed intervals.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from ortools.sat.python import cp_model

from ..bounds import LowerBound, team_lower_bound
from ..errors import InfeasibleError
from ..model import Operator, Plan, Problem, Progress
from .greedy import greedy_schedule
from .jobs import JobChains, StayNeed, ceil_scaled, choose_scale, crew, floor_scaled, job_chains, require_operators, scale_chains, stay_needs
from .plans import plan_from_starts

logger = logging.getLogger(__name__)

_EPS = 1e-9


def is_team_problem(problem: Problem) -> bool:
    """Whether the operators are not p identical, always available slots (or a segment needs
    more than one of them): then this module schedules."""
    return bool(problem.team) or any(n.operators > 1 for r in problem.robots for n in r.needs)


def _windows(team: Sequence[Operator]) -> list[tuple[tuple[float, float], ...]]:
    return [op.available if op.available is not None else ((0.0, math.inf),) for op in team]


@dataclass
class _Timeline:
    """One operator's busy stays (start, end, robot) and shifts, for serial placement."""

    windows: tuple[tuple[float, float], ...]
    busy: list[tuple[float, float, int]]

    def fits(self, t: float, d: float, robot: int, switch: float) -> bool:
        if not any(a - _EPS <= t and t + d <= b + _EPS for a, b in self.windows):
            return False
        for a, b, other in self.busy:
            gap = 0.0 if other == robot else switch
            if t < b + gap - _EPS and a < t + d + gap - _EPS:
                return False
        return True

    def earliest(self, t: float, d: float, robot: int, switch: float) -> float:
        """The first start >= t at which this operator can take the stay (inf: never)."""
        candidates = {t}
        candidates.update(b + (0.0 if other == robot else switch) for _, b, other in self.busy)
        candidates.update(a for a, _ in self.windows)
        for c in sorted(x for x in candidates if x >= t - _EPS):
            if self.fits(max(c, t), d, robot, switch):
                return max(c, t)
        return math.inf


@dataclass(frozen=True)
class TeamSchedule:
    """Stay starts per robot, the operators of each stay (robot by robot), the makespan."""

    starts: tuple[tuple[float, ...], ...]
    operators: tuple[tuple[tuple[int, ...], ...], ...]
    makespan: float


def serial_team_schedule(
    chains: JobChains, needs: list[list[StayNeed]], team: Sequence[Operator], order: Sequence[tuple[int, int]], names: Sequence[str] = ()
) -> TeamSchedule:
    """Each stay, in ``order`` (each robot's stays in chain order), starts as early as its
    robot and ``count`` compatible operators on shift allow.

    Raises :class:`InfeasibleError` when some stay finds no such moment (the shifts end);
    ``names`` (of the robots) make its message readable."""
    timelines = [_Timeline(w, []) for w in _windows(team)]
    switch = float(chains.switch_time)
    starts = [[0.0] * len(d) for d in chains.durations]
    chosen: list[list[tuple[int, ...]]] = [[()] * len(d) for d in chains.durations]
    ends = [0.0] * chains.robot_count
    last_robot: list[int | None] = [None] * len(team)
    placed = [0] * chains.robot_count
    for i, j in order:
        if j != placed[i]:
            raise ValueError(f"serial_team_schedule: robot {i}'s stay {j} comes before its stay {placed[i]} in the order")
        placed[i] += 1
        d = chains.durations[i][j]
        need = needs[i][j]
        t = (ends[i] if j else 0.0) + chains.approach[i][j]
        while True:
            fit = sorted((timelines[o].earliest(t, d, i, switch), o) for o in need.able)
            if len(fit) < need.count or fit[need.count - 1][0] == math.inf:
                who = names[i] if i < len(names) else f"#{i}"
                able = ", ".join(team[o].name for o in need.able) or "nobody"
                raise InfeasibleError(
                    f"infeasible: robot {who}'s critical segment {j + 1} finds no {need.count} of its operators ({able}) on shift for {d:g} s after t={t:g}"
                )
            if fit[need.count - 1][0] <= t + _EPS:
                break
            t = fit[need.count - 1][0]
        ready = [o for when, o in fit if when <= t + _EPS]
        # Keep the versatile operators for later: the one who watched this robot last (no
        # switch) first, then the fewest skills.
        ready.sort(key=lambda o: (last_robot[o] != i, len(team[o].skills), o))
        picked = tuple(sorted(ready[: need.count]))
        for o in picked:
            timelines[o].busy.append((t, t + d, i))
            last_robot[o] = i
        starts[i][j], chosen[i][j], ends[i] = t, picked, t + d
    finish = [chains.finish_time(i, starts[i]) for i in range(chains.robot_count)]
    return TeamSchedule(tuple(map(tuple, starts)), tuple(map(tuple, chosen)), max(finish, default=0.0))


def _orders(chains: JobChains, rule: str) -> list[tuple[int, int]]:
    """A stay order by a priority rule: release (the earliest free-travel arrival) or most
    work left. Both keep each robot's stays in chain order (its keys only grow along it)."""
    keys = []
    for i in range(chains.robot_count):
        clock, total = 0.0, chains.travel_time(i)
        for j, d in enumerate(chains.durations[i]):
            clock += chains.approach[i][j]
            rest = total - clock
            keys.append(((clock, -rest) if rule == "release" else (-rest, clock), i, j))
            clock += d
    return [(i, j) for _, i, j in sorted(keys)]


def team_schedule(
    problem: Problem, *, time_limit: float = 1.0, seed: int = 0, target: float = 0.0, steps: int | None = None,
) -> TeamSchedule:
    """The best serial schedule over priority orders (the start order of greedy dispatch
    with identical operators, release, most work left), then a local
    search of the best order (swaps of neighbouring stays of different robots, sideways
    moves allowed), until ``time_limit``, ``target`` or ``steps`` swaps (a fixed number of
    steps makes the result independent of the machine's speed)."""
    chains, needs, team = job_chains(problem), stay_needs(problem), crew(problem)
    names = [r.name for r in problem.robots]
    rng = np.random.default_rng(seed)
    deadline = time.monotonic() + time_limit
    target = target * (1 + 1e-12) + _EPS
    relaxed = greedy_schedule(chains, time_limit=min(0.05, time_limit / 4), seed=seed, passes=12).best
    dispatched = sorted(((i, j) for i, row in enumerate(relaxed.starts) for j in range(len(row))), key=lambda ij: (relaxed.starts[ij[0]][ij[1]], ij))
    candidates = [dispatched, _orders(chains, "release"), _orders(chains, "most-work")]
    best, best_order = None, None
    for order in candidates:
        schedule = serial_team_schedule(chains, needs, team, order, names)
        if best is None or schedule.makespan < best.makespan:
            best, best_order = schedule, order
    order = list(best_order)
    tried = 0
    while best.makespan > target and len(order) > 1 and time.monotonic() < deadline and (steps is None or tried < steps):
        tried += 1
        k = int(rng.integers(len(order) - 1))
        if order[k][0] == order[k + 1][0]:
            continue  # one robot's stays keep their chain order
        order[k], order[k + 1] = order[k + 1], order[k]
        schedule = serial_team_schedule(chains, needs, team, order)
        if schedule.makespan <= best.makespan + _EPS:
            best = schedule if schedule.makespan < best.makespan else best
        else:
            order[k], order[k + 1] = order[k + 1], order[k]
    return best


def team_plan(problem: Problem, schedule: TeamSchedule, bound: LowerBound, solver: str, stats: dict) -> Plan:
    """The plan of a team schedule (one attention entry per operator of a stay), its bound capped at its makespan."""
    return plan_from_starts(
        problem,
        schedule.starts,
        operator_of_stay=[ops for row in schedule.operators for ops in row],
        lower_bound=min(bound.value, schedule.makespan),
        status="feasible",
        solver=solver,
        stats={**stats, "bound": bound.name},
    )


def solve_team_greedy(
    problem: Problem, *, time_limit: float = 10.0, seed: int = 0, passes: int | None = None, progress: Callable[[Progress], None] | None = None, **_: object
) -> Plan:
    """Serial schedule generation over priority orders and a local search, for named
    operators; ``passes`` caps the search (25 swaps a pass) independently of the clock."""
    require_operators(problem)
    started = time.monotonic()
    bound = team_lower_bound(problem)
    steps = None if passes is None else 25 * passes
    schedule = team_schedule(problem, time_limit=min(time_limit, max(0.2, time_limit / 10)), seed=seed, target=bound.value, steps=steps)
    if progress:
        progress(Progress("greedy", time.monotonic() - started, schedule.makespan, bound.value))
    return team_plan(problem, schedule, bound, "greedy", {"seconds": round(time.monotonic() - started, 4)})


def solve_team_exact(
    problem: Problem,
    *,
    time_limit: float = 10.0,
    seed: int = 0,
    workers: int = 8,
    warm_start: bool = True,
    progress: Callable[[Progress], None] | None = None,
    **_: object,
) -> Plan:
    """CP-SAT with an optional interval per stay and compatible operator (``count`` of them
    present), each operator's intervals and time off in one no-overlap (a circuit through its
    stays when operators switch), the serial schedule as hint and the bounds as a constraint
    (``warm_start=False``: the plain model, for the benchmark: no hint, no bound, the serial
    schedule's makespan only as the horizon).

    The optimum is proven on the integer clock; it is the real optimum when every duration
    and shift boundary is a whole number of units there (``stats.exact_clock``)."""
    require_operators(problem)
    started = time.monotonic()
    team, needs = crew(problem), stay_needs(problem)
    real = job_chains(problem)
    scaled = scale_chains(real, choose_scale(real))
    chains, scale = scaled.chains, scaled.scale
    bound = team_lower_bound(problem, seconds=min(2.0, 0.2 * time_limit))
    hint = team_schedule(problem, time_limit=min(1.0, time_limit / 10), seed=seed, target=bound.value)
    stats: dict = {"cp_sat_status": "not run: the warm start meets the bound"}
    if warm_start and hint.makespan <= bound.value * (1 + 1e-12) + _EPS:
        return team_plan(problem, hint, bound, "exact", {**stats, "seconds": round(time.monotonic() - started, 4)})

    # Shifts on the integer clock, shrunk to whole units so that a stay inside one on the
    # integer clock is inside it in real time.
    windows = [[(ceil_scaled(a, scale), floor_scaled(b, scale) if math.isfinite(b) else None) for a, b in w] for w in _windows(team)]
    exact_clock = scaled.dilation == 0 and all(
        math.isinf(b) or (abs(a * scale - round(a * scale)) < 1e-6 and abs(b * scale - round(b * scale)) < 1e-6) for w in _windows(team) for a, b in w
    )
    # The hint on the integer clock: its order, re-placed (rounding up may push it later).
    order = sorted(((i, j) for i, row in enumerate(hint.starts) for j in range(len(row))), key=lambda ij: (hint.starts[ij[0]][ij[1]], ij))
    try:
        int_hint = serial_team_schedule(chains, needs, [_integer_operator(op, w) for op, w in zip(team, windows)], order)
    except InfeasibleError:  # shifts shrunk to whole units no longer hold a stay: keep the real schedule
        return team_plan(problem, hint, bound, "exact", {"cp_sat_status": "not run: the shifts do not fit the integer clock", "seconds": round(time.monotonic() - started, 4)})
    horizon = int(math.ceil(int_hint.makespan))

    model = cp_model.CpModel()
    makespan = model.new_int_var(0, horizon, "makespan")
    if warm_start:
        model.add(makespan >= math.ceil(bound.value * scale * (1 - 1e-12) / (1 + scaled.dilation) - 1e-9))
    starts, presence = [], {}
    by_operator: list[list] = [[] for _ in team]
    demands, every = [], []
    for i in range(chains.robot_count):
        row, clock = [], 0
        total = chains.travel_time(i)
        for j, d in enumerate(chains.durations[i]):
            clock += chains.approach[i][j]
            start = model.new_int_var(clock, max(clock, horizon - (total - clock)), f"s{i}_{j}")
            row.append(start)
            every.append(model.new_fixed_size_interval_var(start, d, f"stay{i}_{j}"))
            demands.append(needs[i][j].count)
            lits = []
            for o in needs[i][j].able:
                lit = model.new_bool_var(f"x{i}_{j}_{o}")
                presence[i, j, o] = lit
                lits.append(lit)
                by_operator[o].append((i, j, model.new_optional_fixed_size_interval_var(start, d, lit, f"iv{i}_{j}_{o}")))
            model.add(sum(lits) == needs[i][j].count)
            clock += d
        for j in range(1, len(row)):
            model.add(row[j] >= row[j - 1] + chains.durations[i][j - 1] + chains.approach[i][j])
        if row:
            model.add(makespan >= row[-1] + chains.durations[i][-1] + chains.tail[i])
        else:
            model.add(makespan >= total)
        starts.append(row)
    model.add_cumulative(every, demands, len(team))  # redundant: helps propagation
    for o, items in enumerate(by_operator):
        off = _time_off(windows[o], horizon)
        fixed = [model.new_fixed_size_interval_var(a, b - a, f"off{o}_{a}") for a, b in off]
        model.add_no_overlap([iv for _, _, iv in items] + fixed)
        if chains.switch_time > 0 and items:
            _add_switch_circuit(model, chains, starts, presence, o, items)
    model.minimize(makespan)
    if warm_start:
        model.add_hint(makespan, int(int_hint.makespan))
        for i, row in enumerate(starts):
            for j, var in enumerate(row):
                model.add_hint(var, int(round(int_hint.starts[i][j])))
                for o in needs[i][j].able:
                    model.add_hint(presence[i, j, o], int(o in int_hint.operators[i][j]))

    solver = cp_model.CpSolver()
    solver.parameters.max_time_in_seconds = max(0.05, time_limit - (time.monotonic() - started))
    solver.parameters.num_workers = workers
    solver.parameters.random_seed = seed
    status = solver.solve(model)
    stats = {"cp_sat_status": solver.status_name(status), "scale": scale, "exact_clock": exact_clock}
    if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        if status == cp_model.INFEASIBLE and exact_clock:
            raise InfeasibleError("infeasible: the operators' skills and shifts leave no schedule (CP-SAT proved it)")
        return team_plan(problem, hint, bound, "exact", {**stats, "seconds": round(time.monotonic() - started, 4)})
    found = TeamSchedule(
        tuple(tuple(solver.value(v) / scale for v in row) for row in starts),
        tuple(tuple(tuple(o for o in needs[i][j].able if solver.boolean_value(presence[i, j, o])) for j in range(len(row))) for i, row in enumerate(starts)),
        0.0,
    )
    makespan_real = max((real.finish_time(i, found.starts[i]) for i in range(real.robot_count)), default=0.0)
    if warm_start and hint.makespan < makespan_real:  # rounding up can cost more than the hint saves
        found, makespan_real = hint, hint.makespan
    proven = solver.best_objective_bound / scale / (1 + scaled.dilation) if exact_clock else 0.0
    best = LowerBound(proven, "cp-sat") if proven > bound.value or not warm_start else bound
    stats["seconds"] = round(time.monotonic() - started, 4)
    if progress:
        progress(Progress("exact", stats["seconds"], makespan_real, best.value))
    return team_plan(problem, TeamSchedule(found.starts, found.operators, makespan_real), best, "exact", stats)


def _integer_operator(op: Operator, windows: list[tuple[int, int | None]]) -> Operator:
    """The operator with its shifts on the integer clock (for the serial hint)."""
    if op.available is None:
        return op
    return Operator(op.name, op.skills, tuple((a, math.inf if b is None else b) for a, b in windows if b is None or b > a))


def _time_off(windows: list[tuple[int, int | None]], horizon: int) -> list[tuple[int, int]]:
    """The gaps between an operator's shifts up to ``horizon`` (fixed busy intervals)."""
    off, clock = [], 0
    for a, b in windows:
        if a > clock:
            off.append((clock, min(a, horizon + 1)))
        clock = max(clock, horizon + 1 if b is None else b)
        if clock > horizon:
            break
    if clock <= horizon:
        off.append((clock, horizon + 1))
    return [(a, b) for a, b in off if b > a]


def _add_switch_circuit(model, chains, starts, presence, o: int, items) -> None:
    """Operator o's route through the stays it takes: a stay after another robot's starts a
    switch time after its end (self-loops skip the stays it does not take)."""
    nodes = [(i, j) for i, j, _ in items]
    arcs = []
    for a, (i, j) in enumerate(nodes, start=1):
        lit = presence[i, j, o]
        arcs.append((a, a, ~lit))
        arcs.append((0, a, model.new_bool_var("")))
        arcs.append((a, 0, model.new_bool_var("")))
        for b, (k, m) in enumerate(nodes, start=1):
            if a == b or (i == k and m < j):
                continue
            arc = model.new_bool_var("")
            gap = 0 if i == k else chains.switch_time
            model.add(starts[k][m] >= starts[i][j] + chains.durations[i][j] + gap).only_enforce_if(arc)
            arcs.append((a, b, arc))
    arcs.append((0, 0, model.new_bool_var("")))  # an operator who watches nobody
    model.add_circuit(arcs)
