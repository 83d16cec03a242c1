"""Exact schedules with OR-Tools CP-SAT (the scheduling view, PRIMER.md).

With no switch time the operators are identical: one cumulative resource of capacity p, and
operators are named afterwards by interval colouring. With a switch time they are told
apart: an optional interval per stay and operator, no overlap per operator, and the switch
time between stays of different robots on the same operator.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from ortools.sat.python import cp_model

from ..bounds import best_lower_bound, ceil_bound, rounded_lower_bound
from ..errors import InputError, NoPlanFoundError
from ..model import Plan, Problem, Progress
from .greedy import Dispatch, greedy_schedule, serial_schedule
from .jobs import JobChains, ScaledChains, choose_scale, job_chains, require_operators, scale_chains
from .plans import plan_from_starts

logger = logging.getLogger(__name__)

# With a switch time the model has a Boolean per pair of stays; beyond this it is too big.
MAX_SWITCH_PAIRS = 400_000


@dataclass
class ScheduleModel:
    """A CP-SAT model of the scheduling view and the variables needed to read a plan back."""

    model: cp_model.CpModel
    starts: list[list[cp_model.IntVar]]
    presence: list[list[list[cp_model.IntVar]]] | None  # [robot][stay][operator]
    makespan: cp_model.IntVar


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
    presence = _add_named_operators(model, chains, starts, heads, rests, horizon) if sw > 0 else None

    # Objective.
    model.minimize(makespan)

    if hint is not None:
        model.add_hint(makespan, int(hint.makespan))
        for i, row in enumerate(starts):
            for j, var in enumerate(row):
                model.add_hint(var, int(hint.starts[i][j]))
                if presence is not None:
                    for o, lit in enumerate(presence[i][j]):
                        model.add_hint(lit, int(hint.operators[i][j] == o))
    return ScheduleModel(model, starts, presence, makespan)


def _add_named_operators(model, chains, starts, heads, rests, horizon):
    """Assign every stay to one operator; the switch time separates different robots' stays."""
    p, sw = chains.operators, chains.switch_time
    stays = [(i, j) for i, row in enumerate(chains.durations) for j in range(len(row))]
    presence = [[[model.new_bool_var(f"op{o}_r{i}_s{j}") for o in range(p)] for j in range(len(row))] for i, row in enumerate(chains.durations)]
    per_operator = [[] for _ in range(p)]
    for i, j in stays:
        model.add_exactly_one(presence[i][j])
        for o in range(p):
            per_operator[o].append(
                model.new_optional_fixed_size_interval_var(starts[i][j], chains.durations[i][j], presence[i][j][o], f"watch_op{o}_r{i}_s{j}")
            )
    for o in range(p):
        model.add_no_overlap(per_operator[o])
    # The first stay to become possible may as well go to operator 0 (operators are alike).
    if stays:
        first = min(stays, key=lambda s: heads[s[0]][s[1]])
        model.add(presence[first[0]][first[1]][0] == 1)
    pairs = 0
    for a in range(len(stays)):
        i, j = stays[a]
        lo_a, hi_a, d_a = heads[i][j], horizon - rests[i][j], chains.durations[i][j]
        for b in range(a + 1, len(stays)):
            k, l = stays[b]
            if k == i:
                continue  # a robot's own stays never overlap and need no switch
            lo_b, hi_b, d_b = heads[k][l], horizon - rests[k][l], chains.durations[k][l]
            if hi_a + d_a + sw <= lo_b or hi_b + d_b + sw <= lo_a:
                continue  # the windows are too far apart to ever conflict
            pairs += 1
            if pairs * p > MAX_SWITCH_PAIRS:
                raise InputError(
                    f"too large for the exact solver with a switch time (over {MAX_SWITCH_PAIRS} operator-pair terms); use --solver greedy"
                )
            a_first = model.new_bool_var(f"order_r{i}_s{j}_r{k}_s{l}")
            for o in range(p):
                both = [presence[i][j][o], presence[k][l][o]]
                model.add(starts[k][l] >= starts[i][j] + d_a + sw).only_enforce_if([*both, a_first])
                model.add(starts[i][j] >= starts[k][l] + d_b + sw).only_enforce_if([*both, ~a_first])
    return presence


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
    started = time.monotonic()

    # Data: the scheduling view, in whole units of 1/scale seconds.
    real = job_chains(problem)
    scaled = scale_chains(real, choose_scale(real))
    chains = scaled.chains
    int_bound = best_lower_bound(chains)
    real_bound = rounded_lower_bound(real, scaled, int_bound)
    int_bound_value = ceil_bound(int_bound.value) if redundant_bound else 0
    hint = None
    if warm_start:
        # Greedy on the integer data, so that the hint is a feasible solution of this model.
        hint = greedy_schedule(chains, time_limit=min(2.0, time_limit / 5), seed=seed, target=int_bound_value).best
    horizon = int(hint.makespan) if hint else int(sum(chains.travel_time(i) for i in range(chains.robot_count)) + chains.switch_time * chains.job_count)

    # Model, solve; unless the warm start already meets the bound (then it is optimal on
    # the integer data, and CP-SAT 9.15 crashes on the model whose makespan is fixed).
    solved = hint is not None and redundant_bound and hint.makespan <= int_bound_value
    if solved:
        status, status_name = cp_model.UNKNOWN, "not run: the warm start meets the bound"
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
        if built.presence is not None:
            operators = [next(o for o, lit in enumerate(ops) if solver.boolean_value(lit)) for row in built.presence for ops in row]
        proven = solver.best_objective_bound
    elif hint is not None:
        int_starts = [list(row) for row in hint.starts]
        operators = [o for row in hint.operators for o in row] if chains.switch_time > 0 else None
        proven = int_bound_value
    else:
        raise NoPlanFoundError(f"CP-SAT found no schedule within {time_limit:g} s ({status_name}); try a longer --time-limit")
    # The plain model (no redundant bound) reports CP-SAT's own proof only, as a baseline should.
    bound = max(real_bound.value, scaled.real_bound(proven)) if redundant_bound else scaled.real_bound(proven)
    starts = [[s / scaled.scale for s in row] for row in int_starts]
    if scaled.dilation > 0 and operators is None:
        # Rounding durations up left slack in real time: start every stay as early as the
        # solution's order of stays allows, in real seconds (never later than before).
        order = sorted(((i, j) for i, row in enumerate(starts) for j in range(len(row))), key=lambda ij: (starts[ij[0]][ij[1]], ij))
        tightened = serial_schedule(real, order)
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
            "bound": "cp-sat" if not solved and scaled.real_bound(proven) >= real_bound.value else real_bound.name,
            "warm_start": warm_start,
            "redundant_bound": redundant_bound,
        },
    )
