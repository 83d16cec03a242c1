"""Plans that survive reality: supervision margins, and plans robust to speed noise.

Both hand a solver a transformed problem and map its plan back to the real one, so that
every solver (exact, greedy, RRT*, lattice, and the workspace modes that call them) plans
them, and the checker judges the result on the real problem:

- a :class:`~attnplan.model.Margin` expands every critical segment by the margin's padding
  driven at full speed, the paper's "uniformly expand all obstacles"; the plan declares the
  margin and the checker verifies that supervision covers every stay padded by it;
- a robust plan (:func:`solve_robust`) warps each trajectory so that driving it at unit
  speed takes the q-quantile of the time each stretch takes under sampled speed noise, and
  maps the warped plan back: every robot then drives slower than it can, and the slack
  absorbs the noise. See :func:`solve_robust` for what that guarantees.
"""

from __future__ import annotations

import math

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..errors import InputError
from ..model import Margin, Need, Plan, Policy, Problem, Robot, Robustness
from ..scheduling.jobs import StayNeed
from ..scheduling.lanes import composed_bound, solve_lanes_greedy
from ..scheduling.mission import Chain, Mission, earliest_schedule, lane_chain, policies_of
from ..waypoints import route_for  # the executor's waypoints: the steps simulated

# The quantile search stops when the piece quantile level is known to within this.
_LEVEL_TOLERANCE = 1e-4


def expand_segments(robot: Robot, margin: Margin) -> tuple[tuple[float, float], ...]:
    """The robot's critical segments, each widened by its padding at full speed (merged)."""
    return _expanded(robot, margin).critical


def _expanded(robot: Robot, margin: Margin) -> Robot:
    """The robot with every segment widened by its padding at full speed (a robot with
    limits covers that stretch no faster, so the padding in time holds for it too); segments
    that then overlap merge, and a merged one asks for what each of its parts asked (the
    most operators; a skill, which two different skills cannot share)."""
    v = robot.speed
    wide = []
    for k, (s, f) in enumerate(robot.critical):
        reach = margin.pad((s, f), v) * v
        wide.append((max(0.0, s - reach), min(robot.length, f + reach), robot.need(k)))
    merged: list[list] = []
    for s, f, need in wide:
        if merged and s <= merged[-1][1]:
            last = merged[-1]
            if need.skill is not None and last[2].skill is not None and need.skill != last[2].skill:
                raise InputError(
                    f"robot {robot.name}: the margin {margin} joins critical segments that need the skills "
                    f"{last[2].skill!r} and {need.skill!r}; one stay cannot ask for both: use a smaller margin"
                )
            last[1] = max(last[1], f)
            last[2] = Need(last[2].skill or need.skill, max(last[2].operators, need.operators))
        else:
            merged.append([s, f, need])
    needs = tuple(n for *_, n in merged) if robot.needs else ()
    return replace(robot, critical=tuple((s, f) for s, f, _ in merged), needs=needs)


def with_margin(problem: Problem, margin: Margin) -> Problem:
    """The problem whose plans, back on ``problem``, keep every stay supervised with ``margin``."""
    return replace(problem, robots=tuple(_expanded(r, margin) for r in problem.robots))


def solve_with_margin(problem: Problem, margin: Margin, solve: Callable[[Problem], Plan]) -> Plan:
    """Plan ``problem`` with ``margin`` through ``solve`` (which plans a plain problem).

    The solver's bound and status hold for the expanded problem (the model it states); the
    plan carries the margin, and the checker verifies it on the real segments.
    """
    plan = solve(with_margin(problem, margin))
    stats = {**plan.stats, "margin": {"seconds": margin.seconds, "fraction": margin.fraction, "model": "segments expanded by the margin"}}
    return replace(plan, robots=problem.robots, margin=margin, stats=stats)


def _steps(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """The robot's steps as the executor drives them (lengths) and the piece of each.

    Pieces alternate: approach to segment 0, segment 0, approach to segment 1, ..., tail.
    """

    positions = np.asarray(route_for(robot).positions, dtype=float)
    lengths = np.diff(positions)
    middles = (positions[:-1] + positions[1:]) / 2
    bounds = [x for segment in robot.critical for x in segment]
    return lengths, np.searchsorted(np.asarray(bounds), middles, side="right")


def sample_step_times(robust: Robustness, planned: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` sampled times of steps planned to take ``planned`` seconds (n of them), an
    array (count, n): as the simulated drive takes them (:class:`~attnplan.noise.DriveNoise`:
    the planned time over the speed factor, after any stall), each plus the controller's
    round trip ``robust.step_overhead``."""
    noise, n = robust.noise, planned.size
    times = planned * np.exp(-noise.speed_noise * rng.standard_normal((count, n))) / noise.speed_factor + robust.step_overhead
    if noise.stall_prob > 0:
        stalls = rng.random((count, n)) < noise.stall_prob
        times += stalls * rng.uniform(noise.stall_min, noise.stall_max, (count, n))
    return times


def sample_piece_times(robot: Robot, robust: Robustness, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` sampled times of each piece of the robot's trajectory, (count, pieces)."""
    pieces = 2 * len(robot.critical) + 1
    lengths, piece = _steps(robot)
    if lengths.size == 0:
        return np.zeros((count, pieces))
    base = lengths / robot.speed
    if robot.acceleration is not None:  # each step as much longer as its piece is with the limits
        constant = _constant_pieces(robot)
        base = base * np.where(constant > 0, _nominal_pieces(robot) / np.where(constant > 0, constant, 1.0), 1.0)[piece]
    times = sample_step_times(robust, base, count, rng)
    out = np.zeros((count, pieces))
    for k in range(pieces):
        chosen = piece == k
        if chosen.any():
            out[:, k] = times[:, chosen].sum(axis=1)
    return out


@dataclass(frozen=True)
class _Reservations:
    """Per robot the warped duration of each piece: approach a_j, stay r_j, ..., tail."""

    pieces: list[np.ndarray]


def _reservations(robots: Sequence[Robot], samples: list[np.ndarray], level: float) -> _Reservations:
    """Piece durations at quantile ``level``: stays r_j = q(D_j); approaches such that the
    previous stay and the approach fit together, a_j = q(D_{j-1} + G_j) - r_{j-1}; the tail
    (after the last stay, which holds nobody up) its median; none shorter than at full speed."""
    out = []
    for robot, times in zip(robots, samples, strict=True):
        nominal = _nominal_pieces(robot)
        warped = np.maximum(np.quantile(times, level, axis=0), nominal)
        warped[-1] = max(nominal[-1], float(np.median(times[:, -1])))
        for j in range(1, len(robot.critical)):
            stay, approach = 2 * j - 1, 2 * j
            joint = float(np.quantile(times[:, stay] + times[:, approach], level))
            warped[approach] = max(nominal[approach], joint - warped[stay])
        out.append(warped)
    return _Reservations(out)


def _constant_pieces(robot: Robot) -> np.ndarray:
    """The pieces' times at full speed (approach, stay, ..., tail), checks not counted."""
    bounds = [0.0] + [x for segment in robot.critical for x in segment] + [robot.length]
    return np.diff(np.asarray(bounds)) / robot.speed


def _held_chain(robot: Robot) -> Chain:
    """A robot with limits as a robust plan drives it: stopping at the run-up point of every
    stay, where it holds until its planned entry."""
    return lane_chain(robot, 0, [StayNeed((), 1)] * len(robot.critical), ["run-up"] * len(robot.critical))


def _nominal_pieces(robot: Robot) -> np.ndarray:
    """The pieces' times never waiting: at full speed, or, with limits, on the held chain
    (braking to each run-up point and speeding up again), checks not counted."""
    if robot.acceleration is None:
        return _constant_pieces(robot)
    chain = _held_chain(robot)
    departures = np.concatenate(([0.0], np.cumsum([leg.duration for leg in chain.legs])))
    marks = [0.0]
    for j, stay in enumerate(chain.stays):
        marks += [departures[stay.entry[0]] + stay.entry[1], departures[stay.exit[0]] + stay.exit[1] - robot.check_time(robot.critical[j])]
    marks.append(float(departures[-1]))
    pieces = np.diff(np.asarray(marks))
    for j in range(1, len(chain.stays) + 1):  # the checks' standing belongs to no piece (the tail is 2n)
        pieces[2 * j] -= robot.check_time(robot.critical[j - 1])
    return np.maximum(pieces, 0.0)


def _covered(robots: Sequence[Robot], samples: list[np.ndarray], reserved: _Reservations) -> np.ndarray:
    """Per scenario: does every robot, holding at each segment until its reserved entry,
    leave every segment by the end of its reservation? (The induction behind the plan.)"""
    ok = np.ones(samples[0].shape[0] if samples else 0, dtype=bool)
    for robot, times, warped in zip(robots, samples, reserved.pieces, strict=True):
        for j in range(len(robot.critical)):
            stay, approach = 2 * j + 1, 2 * j
            ok &= times[:, stay] <= warped[stay] * (1 + 1e-12)
            if j == 0:
                ok &= times[:, approach] <= warped[approach] * (1 + 1e-12)
            else:
                ok &= times[:, stay - 2] + times[:, approach] <= (warped[stay - 2] + warped[approach]) * (1 + 1e-12)
    return ok


def warp_problem(problem: Problem, reserved: _Reservations) -> Problem:
    """Each robot's trajectory re-parametrised so that arc length is reserved time (speed 1)."""
    robots = []
    for robot, warped in zip(problem.robots, reserved.pieces, strict=True):
        ends = np.cumsum(warped)
        critical = tuple((float(ends[2 * j]), float(ends[2 * j + 1])) for j in range(len(robot.critical)))
        real = [0.0] + [x for segment in robot.critical for x in segment] + [robot.length]
        knots = np.concatenate(([0.0], ends))
        checks = tuple(replace(c, position=float(np.interp(c.position, real, knots))) for c in robot.checks)
        robots.append(replace(robot, length=float(ends[-1]), speed=1.0, critical=critical, checks=checks, acceleration=None, deceleration=None, path=None))
    return replace(problem, robots=tuple(robots), robot_radius=None)


def unwarp_policy(robot: Robot, warped: np.ndarray, policy: Policy) -> Policy:
    """A warped robot's policy as motion along its real trajectory (knots kept as breakpoints)."""
    real = np.asarray([0.0] + [x for segment in robot.critical for x in segment] + [robot.length])
    knots = np.concatenate(([0.0], np.cumsum(warped)))
    points: list[tuple[float, float]] = []
    for (ta, wa), (tb, wb) in zip(policy.breakpoints, policy.breakpoints[1:]):
        points.append((ta, wa))
        if wb > wa:  # a straight piece crossing knots bends at each
            for w in knots[(knots > wa) & (knots < wb)]:
                points.append((ta + (tb - ta) * (w - wa) / (wb - wa), float(w)))
    points.append(policy.breakpoints[-1])
    mapped = [(t, float(np.interp(w, knots, real))) for t, w in points]
    mapped[-1] = (mapped[-1][0], robot.length if abs(points[-1][1] - knots[-1]) <= 1e-9 * max(1.0, knots[-1]) else mapped[-1][1])
    return Policy(tuple(mapped))


def solve_robust(problem: Problem, robust: Robustness, solve: Callable[[Problem], Plan]) -> Plan:
    """A plan whose operator capacity holds, executed without re-planning, under sampled
    drive noise, with probability ``robust.quantile``.

    Method (docs/robust.md): sample ``robust.scenarios`` speed scenarios of every robot's
    steps. Reserve each stretch its q-quantile time (warp the problem to the reservations,
    plan it, map the plan back); robots hold before each segment until its planned entry.
    The level q is the lowest at which the capacity holds in a ``robust.quantile`` share of
    the scenarios; it is searched between the median and the level at which every stay fits
    its reservation in that share (a sufficient condition that needs no plan), with greedy
    plans of the warped problem, then planned with ``solve`` and verified (raised towards the
    sufficient level if ``solve``'s plan holds less often).

    What it guarantees: the plan is valid (checked on the real problem); in the sampled
    scenarios capacity holds in at least the wanted share; the plan states ``robust`` with
    the level chosen (``Plan.robust``), and its stats report the share measured on as many
    fresh scenarios (``coverage``), the share in which every stay also ends within its
    reservation (``windows``), the makespan at full speed holding to the plan, and the
    makespan's quantile.
    """
    from ..scheduling.greedy import solve_greedy

    if problem.robot_radius is not None:
        raise InputError("robust plans of robots with bodies come from their map: plan the workspace, whose plan graph keeps bodies apart under any timing (a warped coordination space would keep them apart only in warped time)")
    rng = np.random.default_rng(robust.seed)
    # Three sets of scenarios: to choose the level, to verify the plan, to report on it.
    train, check, test = ([sample_piece_times(r, robust, robust.scenarios, rng) for r in problem.robots] for _ in range(3))
    robots = problem.robots
    # The level is chosen on the sampled scenarios, so the share it holds in on others is a
    # little lower: aim above the wanted share by one-sided 95% binomial error.
    wanted = min(1.0, robust.quantile + 1.645 * math.sqrt(robust.quantile * (1 - robust.quantile) / robust.scenarios))

    def holds(level: float) -> bool:
        return bool(_covered(robots, train, _reservations(robots, train, level)).mean() >= wanted)

    def plan_at(level: float, solver: Callable[[Problem], Plan], scenarios: list[np.ndarray]) -> tuple[_Reservations, Plan, float]:
        reserved = _reservations(robots, train, level)
        warped = solver(warp_problem(problem, reserved))
        return reserved, warped, float(_capacity_ok(robots, scenarios, _planned_stays(warped), problem.operators).mean())

    if robust.level is not None:  # a given level (the controller's re-plans keep the plan's)
        level = robust.level
        reserved, warped, share = plan_at(level, solve, check)
    else:
        sufficient = _bisect(0.5, 1.0, holds)
        # A robot parked in its first segment is watched from t = 0: only the core times that.
        quick_solver = solve_lanes_greedy if any(r.starts_inside for r in problem.robots) else solve_greedy
        quick = lambda candidate: quick_solver(candidate, time_limit=0.5)  # noqa: E731
        level = _bisect(0.5, sufficient, lambda level: plan_at(level, quick, train)[2] >= wanted, tolerance=1e-3)
        # The solver's own plan, verified on other scenarios (it may hold less often than greedy's).
        reserved, warped, share = plan_at(level, solve, check)
        for _ in range(4):
            if share >= robust.quantile or level >= sufficient:
                break
            level = (level + sufficient) / 2 if sufficient - level > 1e-3 else sufficient
            reserved, warped, share = plan_at(level, solve, check)
    stays = _planned_stays(warped)
    policies = tuple(
        unwarp_policy(r, w, p) if r.acceleration is None else held_policy(r, [entry for entry, _ in row])
        for r, w, p, row in zip(robots, reserved.pieces, warped.policies, stays, strict=True)
    )
    # The warped problem's bound and status are not the real problem's (its reservations are
    # longer than the stretches): the plan states a bound on the problem it names.
    # Robots with limits hold on their own chains: they may finish before the warped plan.
    makespan = max((p.finish_time for p in policies), default=0.0)
    bound = min(composed_bound(problem).value, makespan)
    finish = _realised_finish(robots, test, stays)
    stated, measured = robust_outcome(
        robust, level,
        coverage=float(_capacity_ok(robots, test, stays, problem.operators).mean()),
        windows=float(_realised_ok(robots, test, stays).mean()),
        nominal_makespan=_nominal_makespan(robots, stays),
        makespan_quantile=float(np.quantile(finish, robust.quantile)),
        model="stretches reserved at their quantile times (docs/robust.md)",
        warped_lower_bound=warped.lower_bound, warped_status=warped.status,
    )
    status = "optimal" if makespan <= bound * (1 + 1e-9) else "feasible"
    return replace(warped, robots=robots, policies=policies, stats={**warped.stats, "robust": measured}, lower_bound=bound, status=status,
                   makespan=makespan, robust=stated)


def robust_outcome(robust: Robustness, level: float, *, coverage: float, windows: float, nominal_makespan: float, makespan_quantile: float,
                   model: str, **more) -> tuple[Robustness, dict]:
    """What a robust plan states, whichever planner made it: what it was made for, with the
    level it chose (``Plan.robust``, which the controller's robust re-plans keep), and what
    was measured (``stats["robust"]``, which the CLI summary shows)."""
    measured = {"coverage": coverage, "windows": windows, "nominal_makespan": nominal_makespan, "makespan_quantile": makespan_quantile, "model": model, **more}
    return replace(robust, level=round(level, 6)), measured


def held_policy(robot: Robot, entries: Sequence[float]) -> Policy:
    """A robot with limits on its held chain, entering stay j no earlier than ``entries[j]``."""
    chain = _held_chain(robot)
    released = replace(chain, stays=tuple(replace(s, release=e) for s, e in zip(chain.stays, entries, strict=True)))
    return policies_of(earliest_schedule(Mission((released,), ())))[0]


def _bisect(lo: float, hi: float, good: Callable[[float], bool], *, tolerance: float = _LEVEL_TOLERANCE) -> float:
    """The lowest level in [lo, hi] that is ``good`` (``good`` is monotone; hi is taken as good)."""
    if good(lo):
        return lo
    while hi - lo > tolerance:
        mid = (lo + hi) / 2
        if good(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _capacity_ok(robots: Sequence[Robot], samples: list[np.ndarray], stays: list[list[tuple[float, float]]], operators: int) -> np.ndarray:
    """Per scenario: robots holding to the planned entries, are never more than ``operators``
    of them inside critical segments at once? (No arbiter: each enters when it arrives.)"""
    spans = []
    for _, entries, exits, _ in _realised(robots, samples, stays):
        spans += list(zip(entries, exits, strict=True))
    ok = np.ones(samples[0].shape[0] if samples else 0, dtype=bool)
    for a, (enter_a, _) in enumerate(spans):
        inside = np.zeros(ok.shape, dtype=int)
        for b, (enter_b, exit_b) in enumerate(spans):
            if b != a:
                inside += (enter_b <= enter_a) & (enter_a < exit_b)
        ok &= inside < operators
    return ok


def _planned_stays(plan: Plan) -> list[list[tuple[float, float]]]:
    """Per robot, (entry, reservation end) of each stay, from the warped plan's policies."""
    out = []
    for robot, policy in zip(plan.robots, plan.policies, strict=True):
        row = []
        for s, f in robot.critical:
            row.append((policy.departure(s), policy.arrival(f) + robot.check_time((s, f))))
        out.append(row)
    return out


def _realised(robots: Sequence[Robot], samples: list[np.ndarray], stays: list[list[tuple[float, float]]]):
    """Per robot, per scenario: entries and exits of every stay and the finish, holding to
    the planned entries."""
    for robot, times, row in zip(robots, samples, stays, strict=True):
        clock = np.zeros(times.shape[0])
        entries, exits = [], []
        for j, (entry, _) in enumerate(row):
            check = robot.check_time(robot.critical[j])  # checks take their reserved time
            entries.append(np.maximum(clock + times[:, 2 * j], entry))
            clock = entries[-1] + times[:, 2 * j + 1] + check
            exits.append(clock)
        yield row, entries, exits, clock + times[:, -1]


def _realised_ok(robots, samples, stays) -> np.ndarray:
    ok = np.ones(samples[0].shape[0] if samples else 0, dtype=bool)
    for row, _, exits, _ in _realised(robots, samples, stays):
        for (_, end), exit_ in zip(row, exits, strict=True):
            ok &= exit_ <= end + 1e-9 * max(1.0, end)
    return ok


def _realised_finish(robots, samples, stays) -> np.ndarray:
    finish = np.zeros(samples[0].shape[0] if samples else 1)
    for *_, end in _realised(robots, samples, stays):
        finish = np.maximum(finish, end)
    return finish


def _nominal_makespan(robots: Sequence[Robot], stays: list[list[tuple[float, float]]]) -> float:
    """Every robot at full speed, holding before each segment until its planned entry."""
    finish = 0.0
    for robot, row in zip(robots, stays, strict=True):
        pieces, clock = _nominal_pieces(robot), 0.0
        for j, (entry, _) in enumerate(row):
            clock = max(clock + pieces[2 * j], entry) + pieces[2 * j + 1] + robot.check_time(robot.critical[j])
        finish = max(finish, clock + pieces[-1])
    return finish
