"""Exact schedules with OR-Tools CP-SAT (the scheduling view, docs/glossary.md).

With no switch time the operators are identical: one cumulative resource of capacity p, and
operators are named afterwards by interval colouring. With a switch time the operators are
at most p routes through the stays (a multiple-circuit constraint), the switch time on the
arcs between different robots' stays.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from ortools.sat.python import cp_model

from .bounds import best_lower_bound, ceil_bound, rounded_lower_bound
from ..errors import NoPlanFoundError
from ..model import Plan, Problem, Progress
from .greedy import Dispatch, greedy_schedule, serial_schedule
from .lns import improve
from .jobs import JobChains, ScaledChains, choose_scale, job_chains, require_entered_stays, require_operators, scale_chains
from .plans import assign_operators, plan_from_starts

logger = logging.getLogger(__name__)

# Above this many arcs the routing model of switch times is not built; LNS improves greedy.
MAX_ROUTE_ARCS = 30_000
# Up to this many stays a dilated solution is re-timed by serial schedule generation (cubic
# time); above, by a left shift that keeps the operators' order (linear).
SERIAL_TIGHTENING_JOBS = 600


@dataclass
class ScheduleModel:
    """A CP-SAT model of the scheduling view and the variables needed to read a plan back."""

    model: cp_model.CpModel
    starts: list[list[cp_model.IntVar]]
    routes: OperatorRoutes | None  # with a switch time
    makespan: cp_model.IntVar


@dataclass
class OperatorRoutes:
    """Stays in chain order (node a + 1 is stay a; node 0 the depot) and the arc literals."""

    stays: list[tuple[int, int]]
    arcs: dict[tuple[int, int], cp_model.IntVar]


def _heads_and_rests(chains: JobChains[int]) -> tuple[list[list[int]], list[list[int]]]:
    """Per stay: earliest start, and least time from its start to the robot's goal."""
    heads, rests = [], []
    for i in range(chains.robot_count):
        d, a = chains.durations[i], chains.approach[i]
        clock, row = 0, []
        for j in range(len(d)):
            clock += a[j]
            row.append(clock)
            clock += d[j]
        total = clock + chains.tail[i]
        heads.append(row)
        rests.append([total - h for h in row])
    return heads, rests


def build_model(
    chains: JobChains[int],
    *,
    horizon: int,
    lower_bound: int = 0,
    hint: Dispatch | None = None,
) -> ScheduleModel:
    """Build the CP-SAT model; ``lower_bound`` > 0 adds the bound as a redundant constraint."""
    # Data.
    p, sw = chains.operators, chains.switch_time
    heads, rests = _heads_and_rests(chains)
    travel = max((chains.travel_time(i) for i in range(chains.robot_count)), default=0)
    model = cp_model.CpModel()

    # Variables: a start per stay, inside its window [head, horizon - rest].
    makespan = model.new_int_var(max(travel, lower_bound), max(horizon, travel, lower_bound), "makespan")
    starts, intervals = [], []
    for i, durations in enumerate(chains.durations):
        row_starts, row_intervals = [], []
        for j, d in enumerate(durations):
            start = model.new_int_var(heads[i][j], max(heads[i][j], horizon - rests[i][j]), f"start_r{i}_s{j}")
            row_starts.append(start)
            row_intervals.append(model.new_fixed_size_interval_var(start, d, f"stay_r{i}_s{j}"))
        starts.append(row_starts)
        intervals.append(row_intervals)

    # Constraints: each robot's chain, its finish, and the operators' capacity.
    for i, durations in enumerate(chains.durations):
        for j in range(1, len(durations)):
            model.add(starts[i][j] >= starts[i][j - 1] + durations[j - 1] + chains.approach[i][j])
        if durations:
            model.add(makespan >= starts[i][-1] + durations[-1] + chains.tail[i])
    every = [iv for row in intervals for iv in row]
    model.add_cumulative(every, [1] * len(every), p)
    routes = _add_operator_routes(model, chains, starts, heads, rests, horizon) if sw > 0 else None

    # Objective.
    model.minimize(makespan)

    if hint is not None:
        model.add_hint(makespan, int(hint.makespan))
        for i, row in enumerate(starts):
            for j, var in enumerate(row):
                model.add_hint(var, int(hint.starts[i][j]))
        if routes is not None:
            for arc, value in route_hint(routes, hint).items():
                model.add_hint(routes.arcs[arc], value)
    return ScheduleModel(model, starts, routes, makespan)


def _add_operator_routes(model, chains, starts, heads, rests, horizon) -> OperatorRoutes:
    """The operators as at most p routes through the stays (one multiple-circuit constraint).

    Operators are alike, so a route is an operator and no operator is named: no symmetry
    between them, and one literal per arc instead of per pair of stays and operator. An arc
    a -> b says one operator watches b next after a: b starts after a's end plus the switch
    time (another robot) or a's end (the same robot's later stay). Arcs that the windows
    [head, horizon - rest] rule out are never made. Redundant: the operators' capacity over
    stays stretched by what must follow them (see ``bounds.switch_bound``).
    """
    p, sw = chains.operators, chains.switch_time
    stays = [(i, j) for i, row in enumerate(chains.durations) for j in range(len(row))]
    lo = [heads[i][j] for i, j in stays]
    hi = [max(heads[i][j], horizon - rests[i][j]) for i, j in stays]
    dur = [chains.durations[i][j] for i, j in stays]
    arcs: dict[tuple[int, int], cp_model.IntVar] = {}
    for a in range(len(stays)):
        arcs[0, a + 1] = model.new_bool_var(f"first_s{a}")
        arcs[a + 1, 0] = model.new_bool_var(f"last_s{a}")
    for a, (i, j) in enumerate(stays):
        for b, (k, l) in enumerate(stays):
            if k == i:
                if l <= j:
                    continue
                gap = 0  # the robot's own chain keeps b after a
            else:
                gap = sw
            if lo[a] + dur[a] + gap > hi[b]:
                continue  # b would have to start too late
            lit = arcs[a + 1, b + 1] = model.new_bool_var(f"next_s{a}_s{b}")
            if k != i or l != j + 1:
                model.add(starts[k][l] >= starts[i][j] + dur[a] + gap).only_enforce_if(lit)
    model.add_multiple_circuit([(u, v, lit) for (u, v), lit in arcs.items()])
    model.add(sum(arcs[0, a + 1] for a in range(len(stays))) <= p)
    # An operator's next stay starts no earlier than w after a stay ends, or the robot's
    # approach to its own next stay: min(w, gap) (w after a robot's last stay).
    stretched = []
    for i, row in enumerate(chains.durations):
        for j, d in enumerate(row):
            after = min(sw, chains.approach[i][j + 1]) if j + 1 < len(row) else sw
            stretched.append(model.new_fixed_size_interval_var(starts[i][j], d + after, f"stretched_r{i}_s{j}"))
    model.add_cumulative(stretched, [1] * len(stretched), p)
    return OperatorRoutes(stays, arcs)


def operators_from_routes(routes: OperatorRoutes, chosen) -> list[int]:
    """An operator per stay (in chain order) from the arcs ``chosen(lit)`` says are used."""
    successor = {u: v for (u, v), lit in routes.arcs.items() if u and chosen(lit)}
    operator = [0] * len(routes.stays)
    firsts = [v for (u, v), lit in routes.arcs.items() if u == 0 and chosen(lit)]
    for o, node in enumerate(firsts):
        while node:
            operator[node - 1] = o
            node = successor[node]
    return operator


def route_hint(routes: OperatorRoutes, hint: Dispatch) -> dict[tuple[int, int], int]:
    """The arcs of a dispatch's operator sequences (1), every other arc 0."""
    index = {stay: a + 1 for a, stay in enumerate(routes.stays)}
    by_operator: dict[int, list[tuple[float, int]]] = {}
    for (i, j), node in index.items():
        by_operator.setdefault(hint.operators[i][j], []).append((hint.starts[i][j], node))
    used = set()
    for sequence in by_operator.values():
        nodes = [0] + [node for _, node in sorted(sequence)] + [0]
        used.update(zip(nodes, nodes[1:]))
    return {arc: int(arc in used) for arc in routes.arcs}


def _left_shift(real: JobChains[float], chains: JobChains[int], int_starts, order) -> Dispatch:
    """Real starts keeping an integer schedule's operators (named by colouring) and order.

    Each stay starts once its robot has arrived and its operator is free, in real seconds;
    real durations are no longer than the rounded ones, so no stay starts later than before.
    Linear time, for missions where serial schedule generation would be too slow.
    """
    stays = [(i, s, s + chains.durations[i][j]) for i, row in enumerate(int_starts) for j, s in enumerate(row)]
    operator = iter(assign_operators(stays, chains.operators))
    operator_of = {(i, j): next(operator) for i, row in enumerate(int_starts) for j in range(len(row))}
    starts = [[0.0] * len(row) for row in real.durations]
    robot_free = [0.0] * real.robot_count
    operator_free = [0.0] * max(1, chains.operators)
    for i, j in order:
        start = max(robot_free[i] + real.approach[i][j], operator_free[operator_of[i, j]])
        starts[i][j] = start
        robot_free[i] = operator_free[operator_of[i, j]] = start + real.durations[i][j]
    makespan = max((real.finish_time(i, row) for i, row in enumerate(starts)), default=0.0)
    return Dispatch(tuple(map(tuple, starts)), tuple(tuple(0 for _ in row) for row in starts), makespan)


def _scaled_dispatch(chains: JobChains[int], schedule: Dispatch, scale: float) -> Dispatch | None:
    """A real-time schedule in whole units of 1/``scale`` s, or None if it does not fit ``chains``
    (every chain gap, at most p stays at once, an operator's stays apart by the switch time)."""
    starts = [[round(x * scale) for x in row] for row in schedule.starts]
    events, sequences = [], {}
    for i, row in enumerate(starts):
        for j, start in enumerate(row):
            end = start + chains.durations[i][j]
            if start < (starts[i][j - 1] + chains.durations[i][j - 1] if j else 0) + chains.approach[i][j]:
                return None
            events += [(start, 1), (end, -1)]
            sequences.setdefault(schedule.operators[i][j], []).append((start, end, i))
    load = 0
    for _, change in sorted(events, key=lambda e: (e[0], e[1])):  # ends before starts at a tie
        load += change
        if load > chains.operators:
            return None
    for sequence in sequences.values():
        sequence.sort()
        for (_, end, i), (start, _, k) in zip(sequence, sequence[1:]):
            if start < end + (chains.switch_time if i != k else 0):
                return None
    makespan = max((chains.finish_time(i, row) for i, row in enumerate(starts)), default=0)
    return Dispatch(tuple(map(tuple, starts)), schedule.operators, makespan)


def destructive_bound(chains: JobChains[int], bound: int, upper: int, *, time_limit: float, seed: int = 0) -> tuple[int, int]:
    """Raise ``bound`` by proving "makespan <= bound" infeasible, one unit at a time.

    Each test is the model with that horizon; it stops at the first test CP-SAT cannot
    refute within its share of ``time_limit``, or at ``upper`` (a known makespan). Returns
    the raised bound and how many units it rose.
    """
    deadline = time.monotonic() + time_limit
    travel = max((chains.travel_time(i) for i in range(chains.robot_count)), default=0)
    start = bound
    while bound < upper and time.monotonic() < deadline - 0.01 and max(travel, bound - 1) < bound:
        # The domain [bound - 1, bound]: CP-SAT 9.15 crashes on a model whose makespan is fixed.
        built = build_model(chains, horizon=bound, lower_bound=bound - 1)
        solver = cp_model.CpSolver()
        solver.parameters.max_time_in_seconds = max(0.01, min(0.3, deadline - time.monotonic()))  # refutations that work are quick
        solver.parameters.num_workers = 2
        solver.parameters.random_seed = seed
        if solver.solve(built.model) != cp_model.INFEASIBLE:
            break
        bound += 1
    return bound, bound - start


def route_arc_count(chains: JobChains[int], horizon: int) -> int:
    """How many arcs between stays :func:`_add_operator_routes` would make (without making them)."""
    heads, rests = _heads_and_rests(chains)
    ends, latest = [], []
    for i, row in enumerate(chains.durations):
        for j, d in enumerate(row):
            ends.append(heads[i][j] + d + chains.switch_time)
            latest.append(max(heads[i][j], horizon - rests[i][j]))
    latest = np.sort(np.asarray(latest))
    # Arcs to stays that may start after a's earliest end plus w (a robot's own arcs are few).
    return int((len(latest) - np.searchsorted(latest, np.asarray(ends), side="left")).sum())


class _Reporter(cp_model.CpSolverSolutionCallback):
    """Forwards every improving solution to the progress callback, in real seconds."""

    def __init__(self, scaled: ScaledChains, started: float, report: Callable[[Progress], None], real_bound: float):
        super().__init__()
        self.scaled, self.started, self.report, self.real_bound = scaled, started, report, real_bound

        self.makespan: float | None = None

    def on_solution_callback(self) -> None:
        self.makespan = self.objective_value / self.scaled.scale
        self.on_bound(self.best_objective_bound)

    def on_bound(self, integer_bound: float) -> None:
        """Also CP-SAT's best-bound callback: the proof can improve without a new solution."""
        self.real_bound = max(self.real_bound, self.scaled.real_bound(integer_bound))
        self.report(Progress("exact", time.monotonic() - self.started, self.makespan, self.real_bound))


def solve_exact(
    problem: Problem,
    *,
    time_limit: float = 10.0,
    seed: int = 0,
    workers: int = 8,
    warm_start: bool = True,
    redundant_bound: bool = True,
    progress: Callable[[Progress], None] | None = None,
) -> Plan:
    """Plan with CP-SAT; the status is ``optimal`` only when optimality is proven.

    Parameters
    ----------
    problem : Problem
    time_limit : float, keyword-only
        Wall-clock seconds for CP-SAT.
    seed : int, keyword-only
        CP-SAT's random seed; with a fixed ``workers`` a run that ends before the time
        limit is reproducible.
    workers : int, keyword-only
        CP-SAT search workers.
    warm_start, redundant_bound : bool, keyword-only
        Hint the greedy schedule (and use its makespan as horizon); add the best lower bound
        as a constraint. Both off gives the plain model, kept for the benchmark.
    progress : callable, optional
        Called with a :class:`Progress` on every improving solution.
    """
    require_operators(problem)
    require_entered_stays(problem, "exact")
    started = time.monotonic()

    # Data: the scheduling view, in whole units of 1/scale seconds.
    real = job_chains(problem)
    scaled = scale_chains(real, choose_scale(real))
    chains = scaled.chains
    # The cheap bounds first; the costly ones only if the warm start does not meet them.
    int_bound = best_lower_bound(chains, seconds=0.0)
    hint = None
    if warm_start:
        # Greedy on the integer data, so that the hint is a feasible solution of this model;
        # on exact data also greedy in real seconds (its ties fall differently), scaled.
        share = min(2.0, time_limit / 5)
        hint = greedy_schedule(chains, time_limit=share / 2, seed=seed, target=ceil_bound(int_bound.value)).best
        if scaled.dilation == 0 and hint.makespan > ceil_bound(int_bound.value):
            other = _scaled_dispatch(chains, greedy_schedule(real, time_limit=share / 2, seed=seed).best, scaled.scale)
            if other is not None and other.makespan < hint.makespan:
                hint = other
    seconds = min(3.0, 0.3 * time_limit)  # for the preemptive bound's search
    upper = hint.makespan if hint else None
    int_bound = best_lower_bound(chains, upper=upper, seconds=seconds if scaled.dilation == 0 else 0.0)
    real_bound = rounded_lower_bound(real, scaled, int_bound, upper=None if upper is None else upper / scaled.scale, seconds=seconds)
    # A real bound also bounds the rounded-up model (its optimum is at least the real one).
    int_bound_value = max(ceil_bound(int_bound.value), ceil_bound(real_bound.value * scaled.scale * (1 - 1e-12))) if redundant_bound else 0
    horizon = int(hint.makespan) if hint else int(sum(chains.travel_time(i) for i in range(chains.robot_count)) + chains.switch_time * chains.job_count)

    arcs = route_arc_count(chains, horizon) if chains.switch_time > 0 else 0
    too_big = arcs > MAX_ROUTE_ARCS
    raised = 0
    if hint is not None and redundant_bound and not too_big:
        int_bound_value, raised = destructive_bound(
            chains, int_bound_value, int(hint.makespan), time_limit=0.2 * (time_limit - (time.monotonic() - started)), seed=seed
        )

    # Model, solve; unless the warm start already meets the bound (then it is optimal on
    # the integer data, and CP-SAT 9.15 crashes on the model whose makespan is fixed).
    solved = hint is not None and redundant_bound and hint.makespan <= int_bound_value
    if solved:
        status, status_name = cp_model.UNKNOWN, "not run: the warm start meets the bound"
    elif too_big:
        # One routing model would not even be built in time: improve the warm start by
        # large-neighbourhood search instead (its proof is the lower bound alone).
        if hint is None:
            hint = greedy_schedule(chains, time_limit=min(2.0, time_limit / 5), seed=seed).best
        remaining = time_limit - (time.monotonic() - started)
        def report(makespan: int) -> None:
            if progress:
                progress(Progress("exact", time.monotonic() - started, makespan / scaled.scale, real_bound.value))

        searched = improve(chains, hint, time_limit=remaining, target=int_bound_value, seed=seed, on_improve=report)
        hint = searched.best
        status, status_name = cp_model.UNKNOWN, f"not run: {arcs} arcs; LNS kept {searched.improved} of {searched.steps} steps"
    else:
        built = build_model(chains, horizon=horizon, lower_bound=int_bound_value, hint=hint)
        solver = cp_model.CpSolver()
        solver.parameters.max_time_in_seconds = max(0.01, time_limit - (time.monotonic() - started))
        solver.parameters.num_workers = workers
        solver.parameters.random_seed = seed
        reporter = _Reporter(scaled, started, progress, real_bound.value) if progress else None
        if reporter is not None:
            solver.best_bound_callback = reporter.on_bound
        status = solver.solve(built.model, reporter)
        status_name = solver.status_name(status)
        logger.debug("CP-SAT %s in %.3f s", status_name, solver.wall_time)

    # Read the plan back.
    found = status in (cp_model.OPTIMAL, cp_model.FEASIBLE)
    if found:
        int_starts = [[solver.value(v) for v in row] for row in built.starts]
        operators = None
        if built.routes is not None:
            operators = operators_from_routes(built.routes, solver.boolean_value)
        proven = solver.best_objective_bound
    elif hint is not None:
        int_starts = [list(row) for row in hint.starts]
        operators = [o for row in hint.operators for o in row] if chains.switch_time > 0 else None
        proven = int_bound_value
    else:
        raise NoPlanFoundError(f"CP-SAT found no schedule within {time_limit:g} s ({status_name}); give it more time (a longer time limit)")
    # The plain model (no redundant bound) reports CP-SAT's own proof only, as a baseline should.
    bound = max(real_bound.value, scaled.real_bound(proven)) if redundant_bound else scaled.real_bound(proven)
    starts = [[s / scaled.scale for s in row] for row in int_starts]
    if scaled.dilation > 0 and operators is None:
        # Rounding durations up left slack in real time: start every stay as early as the
        # solution's order of stays allows, in real seconds (never later than before).
        order = sorted(((i, j) for i, row in enumerate(starts) for j in range(len(row))), key=lambda ij: (starts[ij[0]][ij[1]], ij))
        if real.job_count <= SERIAL_TIGHTENING_JOBS:
            tightened = serial_schedule(real, order)
        else:
            tightened = _left_shift(real, chains, int_starts, order)
        if tightened.makespan < max(real.finish_time(i, starts[i]) for i in range(real.robot_count)):
            starts = [list(row) for row in tightened.starts]
    return plan_from_starts(
        problem,
        starts,
        operator_of_stay=operators,
        lower_bound=bound,
        status="feasible",
        solver="exact",
        stats={
            "seconds": round(time.monotonic() - started, 4),
            "cp_sat_status": status_name,
            "scale": scaled.scale,
            "rounding_dilation": scaled.dilation,
            "bound": "cp-sat" if found and scaled.real_bound(proven) > real_bound.value else real_bound.name,
            "destructive_steps": raised,
            "warm_start": warm_start,
            "redundant_bound": redundant_bound,
        },
    )
