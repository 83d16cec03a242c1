"""The independent plan checker: validates a plan against its problem using no solver code.

It recomputes everything from the policies themselves: where each robot is, when it is
strictly inside a critical segment (a stay), how many robots need an operator at once,
whether the attention list covers every stay (padded by the plan's margin, and including
the time a robot stands for a check) with operators that are free and have had their switch
time, for robots with acceleration limits whether the speed profile is continuous and within
the limits, and, for robots that share a map, whether two discs ever overlap. On a workspace
it checks the routes on the grid and reads the map's zones itself: each routed robot must
ask, for every dangerous cell it crosses, that cell's skill and count of operators, and have
a check with the zone's supervision where it leaves a checked zone.
It imports nothing of attnplan but the model (numpy only for the collision test); the grid
is read as data (its arrays and zone table), never through the workspace's code.
"""

from __future__ import annotations

import bisect
import math
from collections import defaultdict
from dataclasses import dataclass, replace

from .model import SQRT2, Margin, Plan, Policy, Problem, Robot, RouteRequest, Scenario

# The one tolerance rule, for every comparison the checker makes (times, positions, speeds,
# and the plan's copies of the problem's data): a discrepancy is ignored when it is at most
# RELATIVE_TOLERANCE times the magnitudes involved plus ABSOLUTE_TOLERANCE (seconds or
# arc-length units). Positions within it of a critical segment's end are at that end (not
# inside). Every test is cumulative (running extremes, whole stays), so a violation split
# into many small pieces is judged by its total.
RELATIVE_TOLERANCE = 1e-9
ABSOLUTE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Violation:
    """One thing wrong with a plan, in words a user can act on."""

    kind: str
    message: str

    def __str__(self) -> str:
        return f"{self.kind}: {self.message}"


def _tol(*magnitudes: float) -> float:
    """The slack allowed for a comparison of numbers of these magnitudes."""
    return RELATIVE_TOLERANCE * (max(map(abs, magnitudes)) if magnitudes else 0.0) + ABSOLUTE_TOLERANCE


def _close(a: float, b: float) -> bool:
    """Whether two numbers agree under the tolerance rule."""
    return abs(a - b) <= _tol(a, b)


def _same(x, y) -> bool:
    """Whether two pieces of problem data agree: numbers under the tolerance rule, tuples and
    frozen dataclasses item by item, the rest (names, skills) exactly."""
    if isinstance(x, bool) or isinstance(y, bool) or x is None or y is None or isinstance(x, str):
        return x == y
    if isinstance(x, (int, float)) and isinstance(y, (int, float)):
        return math.isfinite(x) and math.isfinite(y) and _close(x, y) or x == y
    if isinstance(x, (tuple, list)) and isinstance(y, (tuple, list)):
        return len(x) == len(y) and all(_same(a, b) for a, b in zip(x, y))
    if hasattr(x, "__dataclass_fields__") and type(x) is type(y):
        return all(_same(getattr(x, f), getattr(y, f)) for f in x.__dataclass_fields__)
    return x == y


def _distinct(*values: float, digits: int = 6) -> list[str]:
    """The values printed with ``digits`` significant digits, or more where that would make
    different numbers look equal (a message must show the violation it reports)."""
    for shown in range(digits, 18):
        texts = [f"{v:.{shown}g}" for v in values]
        if len(set(texts)) == len(set(values)):
            return texts
    return [repr(v) for v in values]


def _some(names: list[str], shown: int = 10) -> str:
    """The first few names, and how many more."""
    more = f" and {len(names) - shown} more" if len(names) > shown else ""
    return ", ".join(names[:shown]) + more


def _cells(path) -> tuple[tuple[int, int], ...] | None:
    """A path as a tuple of (x, y) cells (plans read from files may hold lists)."""
    return None if path is None else tuple((int(c[0]), int(c[1])) for c in path)


def _check_policy(robot: Robot, policy: Policy) -> list[Violation]:
    """Start, cumulative monotonicity and speed, end; one violation of each kind at most."""
    points = policy.breakpoints
    name, speed = robot.name, robot.speed
    if not points:
        return [Violation("policy", f"robot {name}: no breakpoints")]
    if not all(math.isfinite(t) and math.isfinite(x) for t, x in points):
        return [Violation("policy", f"robot {name}: a breakpoint is not a finite number")]
    out: list[Violation] = []
    t0, x0 = points[0]
    if abs(t0) > _tol() or abs(x0) > _tol():
        out.append(Violation("policy", f"robot {name}: starts at (t={t0:g}, s={x0:g}), not (0, 0)"))
    # Running extremes make every test cumulative: "x_k - x_j <= v (t_k - t_j) for all j < k"
    # is "x_k - v t_k <= min_{j<k} (x_j - v t_j)", and monotone is "never below the running max".
    latest, farthest, slack, slack_at = t0, x0, x0 - speed * t0, 0
    back = reverse = fast = None
    for k in range(1, len(points)):
        t, x = points[k]
        # Each test first without its (positive) tolerance: the tolerance is costly, and the
        # test can only fail past the plain comparison.
        if back is None and t < latest and t < latest - _tol(latest, t):
            back = k, latest, t
        if reverse is None and x < farthest and x < farthest - _tol(farthest, x):
            reverse = k, farthest, x
        here = x - speed * t
        excess = here - slack
        if excess > 0 and excess > _tol(x, speed * t, slack) and (fast is None or excess > fast[2]):
            fast = slack_at, k, excess  # report the worst stretch
        if here < slack:
            slack, slack_at = here, k
        latest, farthest = max(latest, t), max(farthest, x)
    if back is not None:
        k, was, now = back
        now, was = _distinct(now, was)
        out.append(Violation("policy", f"robot {name}: time goes back at breakpoint {k} (to {now} after {was})"))
    if reverse is not None:
        k, was, now = reverse
        now, was = _distinct(now, was)
        out.append(Violation("policy", f"robot {name}: reverses at breakpoint {k} (to s={now} after s={was})"))
    if fast is not None:
        (ta, xa), (tb, xb) = points[fast[0]], points[fast[1]]
        average = math.inf if tb <= ta else (xb - xa) / (tb - ta)
        out.append(
            Violation(
                "policy",
                f"robot {name}: speed {average:.9g} > {speed:g} between t={ta:g} and t={tb:g}"
                f" (breakpoints {fast[0]}..{fast[1]}: {xb - xa:g} along in {tb - ta:g} s)",
            )
        )
    end = points[-1][1]
    if abs(end - robot.length) > _tol(end, robot.length):
        shown, length = _distinct(end, robot.length)
        out.append(Violation("policy", f"robot {name}: ends at s={shown}, not at its length {length}"))
    if farthest > robot.length + _tol(robot.length):
        out.append(Violation("policy", f"robot {name}: goes beyond its length {robot.length:g}"))
    return out


def _check_profile(robot: Robot, policy: Policy) -> list[Violation]:
    """Velocity-continuous motion: one speed per breakpoint, pieces of constant acceleration
    whose positions agree with their speeds, within the speed and acceleration limits; a
    robot with limits starts and ends at rest. One violation of each kind at most."""
    name, points, speeds = robot.name, policy.breakpoints, policy.velocities
    limited = robot.acceleration is not None
    if speeds is None:
        return [Violation("dynamics", f"robot {name}: has acceleration limits, so its policy must give the speed at every breakpoint (plan format 2)")] if limited else []
    if len(speeds) != len(points) or not all(math.isfinite(v) for v in speeds):
        return [Violation("dynamics", f"robot {name}: {len(speeds)} speeds for {len(points)} breakpoints, or one is not finite")]
    found: dict[str, str] = {}
    up = robot.acceleration if limited else math.inf
    down = (robot.deceleration if robot.deceleration is not None else up) if limited else math.inf
    if limited and (abs(speeds[0]) > _tol(robot.speed) or abs(speeds[-1]) > _tol(robot.speed)):
        found["rest"] = f"robot {name}: starts at speed {speeds[0]:g} and ends at {speeds[-1]:g}; a robot with acceleration limits starts and ends at rest"
    for k, v in enumerate(speeds):
        if v < -_tol(robot.speed) or v > robot.speed + _tol(robot.speed):
            found.setdefault("speed", f"robot {name}: speed {v:.9g} at breakpoint {k} is outside 0..{robot.speed:g}")
    # Where the speeds alone take the robot: cumulative, so that positions off by a little
    # in each of many tiny pieces are judged by how far off they end up.
    implied = points[0][1]
    for k in range(len(points) - 1):
        (ta, xa), (tb, xb), va, vb = points[k], points[k + 1], speeds[k], speeds[k + 1]
        span = tb - ta
        # Constant acceleration from va to vb covers exactly (va + vb) / 2 * span.
        implied += (va + vb) / 2 * max(span, 0.0)
        if abs(xb - implied) > _tol(xb, implied, robot.speed * tb):
            found.setdefault("shape", f"robot {name}: up to t={tb:g} (breakpoint {k + 1}) it covers s={xb:g}, but its speeds cover s={implied:g}")
        if span <= _tol(ta, tb):
            # Only a robot with acceleration limits cannot change its speed at once.
            if limited and abs(vb - va) > _tol(robot.speed):
                found.setdefault("jump", f"robot {name}: its speed jumps at t={ta:g} (breakpoints {k}..{k + 1}: {va:g} -> {vb:g})")
            continue
        a = (vb - va) / span
        if a > up + _tol(up) or -a > down + _tol(down):
            limit = f"acceleration {up:g}" if a > 0 else f"deceleration {down:g}"
            found.setdefault("limit", f"robot {name}: accelerates at {a:.9g} between t={ta:g} and t={tb:g}, beyond its {limit}")
    return [Violation("dynamics", message) for message in found.values()]


def _reach(piece: tuple[float, float, float, float, float, float], x: float) -> float:
    """When a piece of constant acceleration (ta, xa, va, tb, xb, vb) reaches ``x`` (xa <= x <= xb)."""
    ta, xa, va, tb, xb, vb = piece
    d, a = x - xa, (vb - va) / (tb - ta)
    root = math.sqrt(max(0.0, va * va + 2 * a * d))
    return min(tb, ta + (2 * d / (va + root) if va + root > 0 else 0.0))


def _stays(robot: Robot, policy: Policy) -> list[tuple[int, float, float]]:
    """Per critical segment k entered, (k, first, last): the hull of the times at which the
    robot is strictly inside it.

    Computed piece by piece, so it holds for any policy the checks above accept (monotone up
    to the tolerance) without assuming more; a segment never entered has an empty stay.
    A robot that starts inside its first segment (``starts_inside``: parked in a dangerous
    start cell) is in it from the policy's first instant, waiting before departure included;
    its boundary at 0 is where the half-edge rule puts the start cell's centre, not an entry.
    The goal has no such rule: at the end of its last segment a robot has arrived and is
    finished, so a stay ends on arrival (docs/glossary.md).
    """
    points = policy.breakpoints
    stays = []
    for k, (s, f) in enumerate(robot.critical):
        # Within the tolerance of an end is at that end, not inside (the one rule).
        s, f = s + _tol(s), f - _tol(f)
        first, last = math.inf, -math.inf
        for piece, ((ta, xa), (tb, xb)) in enumerate(zip(points, points[1:])):
            lo, hi = min(xa, xb), max(xa, xb)
            if hi <= s or lo >= f:
                continue
            if xa == xb:
                first, last = min(first, ta, tb), max(last, ta, tb)
                continue
            # Where the piece is inside (s, f), as a time interval.
            if policy.velocities is not None and xb > xa and tb > ta:  # constant acceleration, monotone
                shape = (ta, xa, policy.velocities[piece], tb, xb, policy.velocities[piece + 1])
                ua, ub = _reach(shape, min(max(s, lo), hi)), _reach(shape, min(max(f, lo), hi))
            else:
                ua = ta + (tb - ta) * (min(max(s, lo), hi) - xa) / (xb - xa)
                ub = ta + (tb - ta) * (min(max(f, lo), hi) - xa) / (xb - xa)
            first, last = min(first, ua, ub), max(last, ua, ub)
        if k == 0 and robot.starts_inside and robot.critical[0][0] <= _tol(0.0):
            first, last = min(first, points[0][0]), max(last, points[0][0])
        if first <= last:
            stays.append((k, first, last))
    return stays


def _check_stands(robot: Robot, policy: Policy) -> tuple[list[Violation], list[tuple[float, float]]]:
    """Per check, (position, when the robot leaves it); a violation where the robot stands
    there less than the check's reserved time."""
    out, stands = [], []
    for check in robot.checks:
        x, need = check.position, check.supervision.reserve
        # At the check is within the tolerance of it, on the way in and on the way out alike.
        arrival, leave = _time_at(policy, x - _tol(x)), _time_at(policy, x + _tol(x))
        if leave - arrival < need - _tol(leave, need):
            stood, reserved = _distinct(leave - arrival, need)
            out.append(Violation("check", f"robot {robot.name}: stands {stood} s at its check at {x:g}, which reserves {reserved} s"))
        stands.append((x, leave))
    return out, stands


def _time_at(policy: Policy, x: float) -> float:
    """The first time a (monotone) policy reaches arc length ``x``; its last breakpoint's
    time when it never gets beyond ``x``."""
    points = policy.breakpoints
    if x <= points[0][1]:
        return points[0][0]
    if x >= max(p[1] for p in points):
        return points[-1][0]
    for k, ((ta, xa), (tb, xb)) in enumerate(zip(points, points[1:])):
        if xa < x <= xb:
            if policy.velocities is not None and tb > ta:
                return _reach((ta, xa, policy.velocities[k], tb, xb, policy.velocities[k + 1]), x)
            return ta + (tb - ta) * (x - xa) / (xb - xa)
    return points[-1][0]


def _check_capacity(stays: list[tuple[str, float, float, int]], operators: int) -> list[Violation]:
    """Sweep the stays; report every stretch of positive length in which the robots inside
    need more than p operators (a stay needs its segment's count of them)."""
    events = []
    for name, start, end, count in stays:
        # Shrink by the tolerance: stays that merely touch (a hand-over) are no conflict.
        a, b = start + _tol(start), end - _tol(end)
        if b > a:
            events.append((a, count, name))
            events.append((b, -count, name))
    events.sort(key=lambda e: (e[0], e[1]))  # ends (-) before starts at the same instant
    inside: dict[str, int] = {}
    out: list[Violation] = []
    for k, (t, delta, name) in enumerate(events):
        if delta > 0:
            inside[name] = delta
        else:
            inside.pop(name, None)
        needed = sum(inside.values())
        if needed > operators and k + 1 < len(events) and events[k + 1][0] > t:
            who, when = _some(sorted(inside)), "t={}..{}".format(*_distinct(t, events[k + 1][0]))
            if needed == len(inside):
                text = f"{needed} robots ({who}) need an operator at {when} but there are only {operators}"
            else:
                text = f"{len(inside)} robots ({who}) need {needed} operators at {when} but there are only {operators}"
            out.append(Violation("capacity", text))
    return out


def own_lower_bound(problem: Problem) -> float:
    """The checker's own lower bound on any plan's makespan: the longest travel time, and the
    critical time (times the operators each stay needs) shared by p operators."""
    travel = max((r.length / r.speed for r in problem.robots), default=0.0)
    critical = sum(r.need(k).operators * (f - s) / r.speed for r in problem.robots for k, (s, f) in enumerate(r.critical))
    if critical == 0:
        return travel
    return max(travel, critical / problem.operators) if problem.operators > 0 else math.inf


def check_plan(problem: Problem | Scenario, plan: Plan, *, margin: Margin | None = None) -> list[Violation]:
    """Every way in which ``plan`` is not a valid plan for ``problem``; empty when valid.

    For a :class:`Scenario` the plan's paths are checked against the grid first (steps,
    start, goal, critical segments covering every dangerous stretch and asking what its zone
    asks: skill, count, a check on the way out); its trajectories then stand in for the route
    requests. A plan's robot keeps the problem's path (a robot without one has no body). The
    plan's own margin is always verified; with a ``margin`` every stay's supervision must
    also cover that margin's padding on both sides.

    Examples
    --------
    An empty list means the plan is valid:

    >>> from attnplan.model import Robot, Problem
    >>> from attnplan.scheduling.greedy import solve_greedy
    >>> problem = Problem(1, (Robot("a", 10, 1, ((2, 4),)), Robot("b", 10, 1, ((2, 4),))))
    >>> check_plan(problem, solve_greedy(problem))
    []
    """
    if isinstance(problem, Scenario):
        out, problem = _check_routes(problem, plan)
        return out + check_plan(problem, plan, margin=margin)
    # The plan's own claim is always verified; a margin asked for here is required as well.
    margins = [m for m in (plan.margin, margin) if m is not None]
    out: list[Violation] = []
    if plan.operators != problem.operators:
        out.append(Violation("problem", f"plan has {plan.operators} operators, problem has {problem.operators}"))
    else:
        plan, problems = _in_problem_team(problem, plan)
        out.extend(problems)
    if not math.isfinite(plan.switch_time) or not _close(plan.switch_time, problem.switch_time):
        ours, theirs = _distinct(plan.switch_time, problem.switch_time)
        out.append(Violation("problem", f"plan switch_time {ours} != problem's {theirs}"))
    if len(plan.robots) != len(plan.policies):
        return out + [Violation("problem", f"plan has {len(plan.robots)} robots but {len(plan.policies)} policies")]
    by_name = {r.name: r for r in problem.robots}
    plan_names = [r.name for r in plan.robots]
    missing = sorted(set(by_name) - set(plan_names))
    extra = sorted(set(plan_names) - set(by_name))
    twice = sorted({n for n in plan_names if plan_names.count(n) > 1}) if len(set(plan_names)) < len(plan_names) else []
    if missing:
        out.append(Violation("problem", f"plan has no policy for robot(s) {_some(missing)}"))
    if extra:
        out.append(Violation("problem", f"plan has robot(s) not in the problem: {_some(extra)}"))
    if twice:
        return out + [Violation("problem", f"plan has more than one policy for robot(s) {_some(twice)}")]

    stays: list[tuple[str, float, float]] = []
    supervised: list[tuple[str, float, float, tuple[float, float]]] = []  # stays with their margin, and without
    finish: dict[str, float] = {}
    failed: set[str] = set()
    for planned, policy in zip(plan.robots, plan.policies, strict=True):
        robot = by_name.get(planned.name)
        if robot is None:
            continue
        if planned is not robot and not (  # the problem's own robot object agrees with itself
            _same((planned.length, planned.speed, planned.critical), (robot.length, robot.speed, robot.critical))
            and _same([(c.position, c.supervision) for c in planned.checks], [(c.position, c.supervision) for c in robot.checks])
            and _same((planned.acceleration, planned.braking), (robot.acceleration, robot.braking))
            and planned.type == robot.type
            and planned.starts_inside == robot.starts_inside
            and [planned.need(k) for k in range(len(planned.critical))] == [robot.need(k) for k in range(len(planned.critical))]
        ):
            out.append(Violation("problem", f"robot {robot.name}: length, speed, critical segments (with their skills and counts, and whether it starts inside the first), checks, type or acceleration limits differ from the problem"))
        elif planned is not robot and _cells(planned.path) != _cells(robot.path):
            # What runs is the plan's robot: a path of its own would drive (and be drawn) where
            # the collision test below, which follows the problem's path, never looked.
            ours, theirs = _cells(planned.path), _cells(robot.path)
            if ours is None or theirs is None:
                text = f"the plan gives it {'no path' if ours is None else 'a path'}, the problem {'none' if theirs is None else 'one'}"
            else:
                k = next((k for k, (a, b) in enumerate(zip(ours, theirs)) if a != b), min(len(ours), len(theirs)))
                text = f"its path differs from the problem's at cell {k} ({list(ours[k]) if k < len(ours) else 'none'}, not {list(theirs[k]) if k < len(theirs) else 'none'})"
            out.append(Violation("problem", f"robot {robot.name}: {text}"))
        # The problem's robot, not the plan's copy, is what the policy must fit.
        bad = _check_policy(robot, policy) + _check_profile(robot, policy)
        out.extend(bad)
        if bad:
            failed.add(robot.name)  # its stays are unknown: its attention is not judged either
            continue
        finish[robot.name] = end = policy.finish_time
        begin = policy.departure(0.0)  # the robot leaves its start
        short, stands = _check_stands(robot, policy)
        out.extend(short)
        for k, a, b in _stays(robot, policy):
            # Standing at a check at the segment's end is still a stay: the operator is busy.
            s, f = robot.critical[k]
            b = max([b] + [leave for x, leave in stands if s < x <= f])
            stays.append((robot.name, a, b, robot.need(k).operators))
            # An instant inside needs no supervision, with or without a margin; of two margins
            # the wider padding holds the narrower.
            pad, widest = 0.0, None
            if margins and b - a > _tol(a, b):
                pad, widest = max((m.pad(robot.critical[k], robot.speed), str(m)) for m in margins)
            # Padding stops at the robot's departure and at its goal: a robot parked there needs
            # nobody, unless it is parked inside the segment (its stay then starts before it departs).
            supervised.append((robot.name, max(min(begin, a), a - pad) if pad else a, min(end, b + pad) if pad else b, (a, b), robot, k, widest))

    out.extend(_check_capacity(stays, problem.operators))
    out.extend(_check_attention(problem, plan, supervised, failed))
    out.extend(_check_claims(problem, plan, finish))
    if problem.robot_radius is not None:
        if plan.robot_radius is None or not _close(plan.robot_radius, problem.robot_radius):
            out.append(Violation("problem", f"plan robot_radius {plan.robot_radius}, problem's {problem.robot_radius!r}: robots must be kept apart"))
        if len(finish) == len(by_name):  # every policy is valid: their motions can be compared
            order = {r.name: k for k, r in enumerate(plan.robots)}
            robots = list(problem.robots)
            out.extend(check_collisions(robots, [plan.policies[order[r.name]] for r in robots], problem.robot_radius))
    return out


def _check_claims(problem: Problem, plan: Plan, finish: dict[str, float]) -> list[Violation]:
    """The claimed makespan, bound and status, as far as a checker can judge them.

    The makespan is recomputed; a bound above it, a makespan below the checker's own bound,
    or "optimal" with a gap are refuted. That a bound is a true bound (and so that "optimal"
    holds) cannot be verified here.
    """
    out: list[Violation] = []
    claimed = (plan.makespan, plan.lower_bound)
    if not all(math.isfinite(c) for c in claimed):
        return [Violation("makespan", f"claimed makespan {plan.makespan:g} and bound {plan.lower_bound:g} must be finite")]
    if finish and len(finish) == len(problem.robots):
        makespan = max(finish.values())
        if abs(makespan - plan.makespan) > _tol(makespan):
            claimed, real = _distinct(plan.makespan, makespan)
            out.append(Violation("makespan", f"claimed {claimed}, but the last robot finishes at {real}"))
    own = own_lower_bound(problem)
    if plan.makespan < own - _tol(own):
        makespan, bound = _distinct(plan.makespan, own)
        out.append(Violation("bound", f"makespan {makespan} is below the checker's own lower bound {bound}"))
    if plan.lower_bound > plan.makespan + _tol(plan.makespan):
        bound, makespan = _distinct(plan.lower_bound, plan.makespan)
        out.append(Violation("bound", f"lower bound {bound} exceeds the makespan {makespan}"))
    if plan.status == "optimal" and abs(plan.lower_bound - plan.makespan) > _tol(plan.makespan):
        bound, makespan = _distinct(plan.lower_bound, plan.makespan)
        out.append(Violation("status", f"'optimal' claimed with bound {bound} below makespan {makespan}"))
    return out


def _in_problem_team(problem: Problem, plan: Plan) -> tuple[Plan, list[Violation]]:
    """The plan with its attention entries indexing the problem's team. A team is a set of
    named people: the plan may list them in any order, each as the problem has them."""
    if not problem.team and not plan.team:
        return plan, []
    theirs = {person.name: k for k, person in enumerate(problem.team)}
    ours = {person.name: person for person in plan.team}
    if len(ours) != len(plan.team) or set(ours) != set(theirs) or not all(_same(ours[n], problem.team[k]) for n, k in theirs.items()):
        return plan, [Violation("problem", "the plan's operators (names, skills or shifts) differ from the problem's")]
    index = [theirs[person.name] for person in plan.team]
    if index == list(range(len(index))):
        return plan, []
    attention = tuple(replace(a, operator=index[a.operator]) if 0 <= a.operator < len(index) else a for a in plan.attention)
    return replace(plan, attention=attention, team=problem.team), []


def _operator_label(problem: Problem, operator: int) -> str:
    return problem.team[operator].name if problem.team and 0 <= operator < len(problem.team) else str(operator)


def _check_attention(
    problem: Problem, plan: Plan, stays: list[tuple[str, float, float, tuple[float, float], Robot, int, str | None]], failed: set[str]
) -> list[Violation]:
    """Every stay (padded by its margin) lies inside one attention entry of its robot, of as
    many distinct operators as its segment asks for, each with the segment's skills and on
    shift throughout the entry; operators are free and switched. Entries of robots whose
    policy is invalid (``failed``) are not judged against stays nobody knows."""
    out: list[Violation] = []
    entries_of: dict[str, list[int]] = defaultdict(list)
    for k, a in enumerate(plan.attention):
        if not (math.isfinite(a.start) and math.isfinite(a.end)):
            out.append(Violation("attention", f"attention[{k}]: start and end must be finite numbers"))
            continue
        if not 0 <= a.operator < problem.operators:
            out.append(Violation("attention", f"attention[{k}]: operator {a.operator} is not in 0..{problem.operators - 1}"))
            continue
        if a.end < a.start - _tol(a.start):
            out.append(Violation("attention", f"attention[{k}]: ends ({a.end:g}) before it starts ({a.start:g})"))
        if problem.team:
            person = problem.team[a.operator]
            if person.window_of(a.start, a.end, _tol(a.start, a.end)) is None:
                texts = _distinct(a.start, a.end, *(t for w in person.available or () for t in w))
                shifts = ", ".join(f"{texts[2 + 2 * j]}..{texts[3 + 2 * j]}" for j in range(len(person.available or ())))
                out.append(Violation("shift", f"attention[{k}]: operator {person.name} watches {a.robot} at {texts[0]}..{texts[1]}, outside their shifts ({shifts})"))
        entries_of[a.robot].append(k)
    names = {r.name for r in problem.robots}
    for robot in sorted(set(entries_of) - names):
        out.append(Violation("attention", f"attention names unknown robot {robot}"))

    used = [0] * len(plan.attention)
    for name, start, end, inner, robot, segment, margin in stays:
        if inner[1] - inner[0] <= _tol(*inner):
            continue  # an instant inside needs no supervision
        count, skills = robot.need(segment).operators, robot.skills_for(segment)

        def covers(k: int, lo: float, hi: float) -> bool:
            return plan.attention[k].start <= lo + _tol(lo) and plan.attention[k].end >= hi - _tol(hi)

        def first_per_operator(ks: list[int]) -> list[int]:
            seen: dict[int, int] = {}
            for k in ks:
                seen.setdefault(plan.attention[k].operator, k)
            return list(seen.values())

        candidates = [k for k in entries_of.get(name, []) if 0 <= plan.attention[k].operator < problem.operators]
        covering = first_per_operator([k for k in candidates if covers(k, start, end)])
        # An entry that covers the stay but not its margin is short, not pointless.
        for k in first_per_operator([k for k in candidates if covers(k, *inner)]) if len(covering) < count else ():
            used[k] += 1
        lo, hi = _distinct(start, end)
        what = f"stay {lo}..{hi}" if margin is None else f"stay with margin {margin} ({lo}..{hi})"
        if not covering:
            out.append(Violation("attention", f"robot {name}: {what} is supervised by no operator"))
        elif len(covering) < count:
            who = ", ".join(_operator_label(problem, plan.attention[k].operator) for k in covering)
            out.append(Violation("attention", f"robot {name}: {what} needs {count} operators at once, but only {len(covering)} watch it ({who})"))
        if problem.team and skills:
            for k in covering:
                person = problem.team[plan.attention[k].operator]
                if not person.can_watch(skills):
                    missing = ", ".join(sorted(skills - person.skills))
                    out.append(Violation("skill", f"robot {name}: operator {person.name} watches its {what} without the skill(s) {missing}"))
        for k in covering[:count]:
            used[k] += 1
    for k, count in enumerate(used):
        if count == 0 and plan.attention[k].robot in names and plan.attention[k].robot not in failed:
            a = plan.attention[k]
            out.append(Violation("attention", f"attention[{k}]: robot {a.robot} is not in a critical segment for all of {a.start:g}..{a.end:g}"))

    by_operator: dict[int, list[int]] = defaultdict(list)
    for k, a in enumerate(plan.attention):
        if math.isfinite(a.start) and math.isfinite(a.end):
            by_operator[a.operator].append(k)
    for operator, ks in sorted(by_operator.items()):
        ks.sort(key=lambda k: plan.attention[k].start)
        # Compare each entry with the one that keeps the operator busy longest so far, so that
        # a long entry cannot hide behind a short one that starts after it.
        prev = plan.attention[ks[0]]
        for k_next in ks[1:]:
            nxt = plan.attention[k_next]
            need = 0.0 if prev.robot == nxt.robot else problem.switch_time
            if nxt.start < prev.end + need - _tol(prev.end, need):
                what = "overlaps" if nxt.start < prev.end - _tol(prev.end) else f"leaves less than the switch time {need:g} after"
                begins, ends = _distinct(nxt.start, prev.end)
                out.append(Violation("attention", f"operator {_operator_label(problem, operator)}: {nxt.robot} at {begins} {what} {prev.robot} until {ends}"))
            if nxt.end > prev.end:
                prev = nxt
    return out


def _check_routes(scenario: Scenario, plan: Plan) -> tuple[list[Violation], Problem]:
    """Check the plan's paths for the scenario's route requests; return the routed problem."""
    out: list[Violation] = []
    planned = {r.name: r for r in plan.robots}
    grid = scenario.grid
    robots = []
    for wanted in scenario.robots:
        robot = planned.get(wanted.name)
        if not isinstance(wanted, RouteRequest):
            robots.append(wanted)  # a fixed trajectory: checked like any problem robot
            continue
        if robot is None:
            out.append(Violation("problem", f"plan has no route for robot {wanted.name}"))
            continue
        robots.append(robot)
        name, path = wanted.name, robot.path
        if not path:
            out.append(Violation("path", f"robot {name}: no path"))
            continue
        if tuple(path[0]) != wanted.start or tuple(path[-1]) != wanted.goal:
            out.append(Violation("path", f"robot {name}: path runs {list(path[0])} -> {list(path[-1])}, not {list(wanted.start)} -> {list(wanted.goal)}"))
        if abs(robot.speed - wanted.speed) > _tol(wanted.speed):
            out.append(Violation("path", f"robot {name}: speed {robot.speed:g}, not {wanted.speed:g}"))
        if (robot.acceleration, robot.deceleration) != (wanted.acceleration, wanted.deceleration):
            out.append(Violation("path", f"robot {name}: acceleration limits {robot.acceleration}/{robot.deceleration}, not {wanted.acceleration}/{wanted.deceleration}"))
        if robot.type != wanted.type:
            out.append(Violation("path", f"robot {name}: type {robot.type}, not {wanted.type}"))
        at = [0.0]
        for k, (a, b) in enumerate(zip(path, path[1:])):
            dx, dy = b[0] - a[0], b[1] - a[1]
            diagonal = dx != 0 and dy != 0
            ok = max(abs(dx), abs(dy)) == 1 and not (diagonal and grid.connectivity == 4)
            ok = ok and 0 <= b[0] < grid.width and 0 <= b[1] < grid.height and not grid.blocked[b[1], b[0]]
            if ok and diagonal:
                ok = not grid.blocked[a[1], b[0]] and not grid.blocked[b[1], a[0]]
            if not ok:
                out.append(Violation("path", f"robot {name}: step {k + 1} {list(a)} -> {list(b)} is not a legal move"))
            at.append(at[-1] + (SQRT2 if diagonal else 1.0))
        if abs(at[-1] - robot.length) > _tol(at[-1]):
            out.append(Violation("path", f"robot {name}: length {robot.length:g}, but the path is {at[-1]:g} long"))
        last = len(path) - 1
        # A robot over a dangerous cell at its start is inside that cell's segment from t = 0
        # (glossary: it needs an operator from t = 0), though the half-edge rule starts the
        # segment at 0, its boundary: the robot must say so (starts_inside), or its wait
        # before departing would go unwatched. A one-cell path is at its goal: finished.
        parked = last > 0 and 0 <= path[0][0] < grid.width and 0 <= path[0][1] < grid.height and bool(grid.dangerous[path[0][1], path[0][0]])
        if parked and not (robot.starts_inside and robot.critical and robot.critical[0][0] <= _tol(0.0)):
            out.append(Violation("path", f"robot {name}: starts in dangerous cell {list(path[0])} but is not marked as inside its first critical segment from t = 0 (starts_inside)"))
        elif robot.starts_inside and not parked:
            out.append(Violation("path", f"robot {name}: is marked as starting inside a critical segment, but its start cell {list(path[0])} is not dangerous"))
        told: set[tuple[int, str]] = set()  # one message per critical segment and what it lacks
        for k, cell in enumerate(path):
            if not (0 <= cell[0] < grid.width and 0 <= cell[1] < grid.height) or not grid.dangerous[cell[1], cell[0]]:
                continue
            lo = 0.0 if k == 0 else (at[k - 1] + at[k]) / 2
            hi = at[-1] if k == last else (at[k] + at[k + 1]) / 2
            if hi <= lo:
                continue  # a one-cell path: the robot is at its goal from t = 0 and needs no one
            held = [j for j, (s, f) in enumerate(robot.critical) if s <= lo + _tol(lo) and f >= hi - _tol(hi)]
            if not held:
                out.append(Violation("path", f"robot {name}: dangerous cell {list(cell)} ({lo:g}..{hi:g}) is in no critical segment"))
                continue
            beyond = _zone_of(grid, path[k + 1]) if k < last and 0 <= path[k + 1][0] < grid.width and 0 <= path[k + 1][1] < grid.height else None
            for what, text in _zone_shortfalls(robot, held[0], _zone_of(grid, cell), beyond, (at[k] + at[k + 1]) / 2 if k < last else None):
                if (held[0], what) not in told:
                    told.add((held[0], what))
                    out.append(Violation("zone", f"robot {name}: dangerous cell {list(cell)} {text}"))
    radius = scenario.robot_radius if scenario.collisions else None
    return out, Problem(scenario.operators, tuple(robots), scenario.switch_time, robot_radius=radius, team=scenario.team)


def _zone_of(grid, cell):
    """What a dangerous cell of the map asks (its zone: an object with ``skill``,
    ``operators`` and ``supervision``), or None for a safe cell and on a grid without zones
    (whose dangerous cells ask for one operator of any skill). Read from the grid's zone
    numbers and their table, as data."""
    zones = getattr(grid, "zone", None)
    if zones is None or not grid.dangerous[cell[1], cell[0]]:
        return None
    number = int(zones[cell[1], cell[0]])
    return grid.zones[number - 1] if number > 0 else None


def _zone_text(zone) -> str:
    """The zone in a message, by what it asks."""
    parts = [f"the skill {zone.skill}"] if zone.skill is not None else []
    parts += [f"{zone.operators} operators together"] if zone.operators > 1 else []
    parts += [f"a check of {zone.supervision.reserve:g} s where a robot leaves it"] if zone.supervision is not None else []
    return "the zone asking for " + ", ".join(parts[:-1]) + (" and " if len(parts) > 1 else "") + parts[-1] if parts else "a plain zone"


def _zone_shortfalls(robot: Robot, segment: int, zone, beyond, exit_at: float | None) -> list[tuple[str, str]]:
    """What ``robot`` fails to ask, in critical ``segment``, of the ``zone`` of one of its
    cells: its skill, its count, and a check where the robot leaves a checked zone (halfway
    along the edge out of the cell, at ``exit_at``, unless the next cell's zone, ``beyond``,
    has the same check; None: the cell is the robot's goal, where it stops needing anyone)."""
    if zone is None:
        return []
    s, f = robot.critical[segment]
    where = f"of {_zone_text(zone)}"
    out = []
    if zone.skill is not None and zone.skill not in robot.skills_for(segment):
        asked = "operators with " + ", ".join(sorted(robot.skills_for(segment))) if robot.skills_for(segment) else "any operator"
        out.append(("skill", f"{where}: the robot's critical segment {s:g}..{f:g} asks for {asked}, without the zone's skill {zone.skill}"))
    if robot.need(segment).operators < zone.operators:
        count = robot.need(segment).operators
        out.append(("count", f"{where}: the robot's critical segment {s:g}..{f:g} asks for {count} operator{'s' if count > 1 else ''}, not the zone's {zone.operators}"))
    leaving = exit_at is not None and zone.supervision is not None and (beyond is None or not _same(beyond.supervision, zone.supervision))
    if leaving and not any(_close(c.position, exit_at) and _same(c.supervision, zone.supervision) for c in robot.checks):
        out.append(("check", f"{where}: the robot leaves the zone at s={exit_at:g} without a check there with the zone's supervision"))
    return out


# --- Robots as bodies: discs of radius r on a shared map. ---
#
# A robot's centre moves along its path's straight segments; along each, its arc length is the
# policy's: linear in time (plan format 1) or of constant acceleration (format 2). So between
# consecutive instants at which a robot passes a breakpoint or a cell centre, its centre is
# p0 + v tau + a tau^2 / 2, and the gap between two robots on a common time piece is a
# quadratic curve d(tau). Its squared length is a quartic whose derivative, a cubic, has at
# most three roots: the closest approach and the first contact are found exactly (the roots
# bracketed between the cubic's own turning points and bisected to machine precision), never
# by sampling.

def robot_motion(path, length: float, policy: Policy) -> list[tuple[float, float, float, float, float, float, float, float]]:
    """Pieces (t0, t1, x0, y0, vx, vy, ax, ay) of a robot's centre motion: from t0 to t1 it is
    at (x0, y0) + v tau + a tau^2 / 2, tau = t - t0, along one straight segment of its path.

    The pieces start at the policy's breakpoints and at the instants the robot passes a cell
    centre of its path; pieces of zero duration are left out.
    """
    cells = [(float(c[0]), float(c[1])) for c in path]
    at = [0.0]
    for (xa, ya), (xb, yb) in zip(cells, cells[1:]):
        at.append(at[-1] + math.hypot(xb - xa, yb - ya))
    # The path's own arc lengths, rescaled onto the robot's length (equal for checked routes).
    if at[-1] > 0 and length > 0:
        at = [a * length / at[-1] for a in at]

    def segment(s: float) -> tuple[float, float, float, float, float]:
        """The path segment holding arc length s: its start point, unit direction, start arc."""
        if len(cells) == 1:
            return cells[0][0], cells[0][1], 0.0, 0.0, 0.0
        k = max(1, min(len(at) - 1, bisect.bisect_right(at, s)))
        (xa, ya), (xb, yb) = cells[k - 1], cells[k]
        span = at[k] - at[k - 1]
        ex, ey = ((xb - xa) / span, (yb - ya) / span) if span > 0 else (0.0, 0.0)
        return xa, ya, ex, ey, at[k - 1]

    pieces = []
    points, speeds = policy.breakpoints, policy.velocities
    for k in range(len(points) - 1):
        (ta, sa), (tb, sb) = points[k], points[k + 1]
        if tb <= ta:
            continue
        if speeds is None:
            va, accel = (sb - sa) / (tb - ta), 0.0
        else:
            va, accel = speeds[k], (speeds[k + 1] - speeds[k]) / (tb - ta)
        lo, hi = min(sa, sb), max(sa, sb)
        # When the piece passes the cell centres strictly inside it (its arc is monotone).
        cuts = [ta]
        for a in at[1:-1]:
            if lo < a < hi:
                if speeds is None:
                    cuts.append(ta + (tb - ta) * (a - sa) / (sb - sa))
                elif sb > sa:
                    cuts.append(_reach((ta, sa, va, tb, sb, speeds[k + 1]), a))
        cuts = sorted(cuts) + [tb]
        for u0, u1 in zip(cuts, cuts[1:]):
            if u1 <= u0:
                continue
            tau = u0 - ta
            s0, w0 = sa + va * tau + accel * tau * tau / 2, va + accel * tau
            middle = (u1 - u0) / 2
            xa, ya, ex, ey, a0 = segment(s0 + w0 * middle + accel * middle * middle / 2)
            pieces.append((u0, u1, xa + ex * (s0 - a0), ya + ey * (s0 - a0), ex * w0, ey * w0, ex * accel, ey * accel))
    return pieces


def check_collisions(robots: list[Robot], policies: list[Policy], radius: float) -> list[Violation]:
    """Every pair of robots whose centres come closer than 2 * ``radius``, with the first
    such time and the closest distance; robots without a path have no body.

    Exact on each common time piece of two motions (straight, or of constant acceleration:
    see above); a spatial hash over cells of size max(1, 2r) and a sort by time find the
    pieces that can meet. Robots are at their start from t = 0 and stay at their goal after
    they arrive.
    """
    near = _approaches(robots, policies, radius)
    if near is None:
        return []
    names, owner_a, owner_b, distance, _, gap, u0, u1, scale = near
    limit = 2 * radius - _tol(scale * 2 * radius)
    hit = distance < limit
    if not hit.any():
        return []
    # The first contact of each pair of robots: where the distance first drops below 2r.
    when = _first_contact(*(g[hit] for g in gap), u0[hit], u1[hit], limit)
    first_of: dict[tuple[int, int], float] = {}
    closest: dict[tuple[int, int], float] = {}
    for i, j, t, d in zip(owner_a[hit].tolist(), owner_b[hit].tolist(), when.tolist(), distance[hit].tolist()):
        pair = (min(i, j), max(i, j))
        first_of[pair] = min(t, first_of.get(pair, math.inf))
        closest[pair] = min(d, closest.get(pair, math.inf))
    out = []
    for (i, j), t in sorted(first_of.items(), key=lambda item: item[1]):
        shown, bound = _distinct(closest[(i, j)], 2 * radius)
        out.append(
            Violation(
                "collision",
                f"robots {names[i]} and {names[j]} collide at t={t:.6g}: centres {shown} apart (closest), less than 2r = {bound}",
            )
        )
    return out


def min_separation(robots: list[Robot], policies: list[Policy], reach: float = 1.0) -> tuple[float, float, str, str] | None:
    """The closest two robots with a path ever come: (distance, time, robot, robot), among
    pairs whose centres come within 2 * ``reach``; None when no pair does."""
    import numpy as np

    near = _approaches(robots, policies, reach)
    if near is None or not len(near[3]):
        return None
    names, owner_a, owner_b, distance, when, *_ = near
    k = int(np.argmin(distance))
    return float(distance[k]), float(when[k]), names[int(owner_a[k])], names[int(owner_b[k])]


def _approaches(robots: list[Robot], policies: list[Policy], radius: float):
    """Closest approach (distance and time) on every common time piece of two robots'
    motions that may come within 2 * ``radius`` (broad phase), with each piece's gap
    (d0, v, a per axis) for the first contact; None with fewer than two bodies."""
    import numpy as np  # here: the rest of the checker needs no numpy

    bodies = [(r, p) for r, p in zip(robots, policies) if r.path]
    if len(bodies) < 2:
        return None
    motions = [robot_motion(r.path, r.length, p) for r, p in bodies]
    horizon = max([p.breakpoints[-1][0] for _, p in bodies] + [m[-1][1] for m in motions if m]) + 1.0
    rows = []
    for index, ((robot, policy), pieces) in enumerate(zip(bodies, motions)):
        start = _place(robot, policy, pieces, first=True)
        goal = _place(robot, policy, pieces, first=False)
        begin = pieces[0][0] if pieces else horizon
        if begin > 0:  # at its start from t = 0
            rows.append((index, 0.0, begin, *start, 0.0, 0.0, 0.0, 0.0))
        rows.extend((index, *piece) for piece in pieces)
        end = pieces[-1][1] if pieces else horizon
        if end < horizon:  # at its goal after it arrives
            rows.append((index, end, horizon, *goal, 0.0, 0.0, 0.0, 0.0))
    table = np.array(rows, dtype=float)
    owner = table[:, 0].astype(np.int64)
    t0, t1, x0, y0, vx, vy, ax, ay = table[:, 1:].T
    h = t1 - t0
    x1, y1 = x0 + vx * h + ax * h * h / 2, y0 + vy * h + ay * h * h / 2

    # Broad phase: pieces whose boxes, grown by r, share a hash cell and whose times overlap.
    # A piece runs along one straight segment with a monotone arc, so its ends bound it.
    size = max(1.0, 2 * radius)
    grow = radius + 1e-9 * max(1.0, float(np.abs(table[:, 3:5]).max()))
    lo_x = np.floor((np.minimum(x0, x1) - grow) / size).astype(np.int64)
    hi_x = np.floor((np.maximum(x0, x1) + grow) / size).astype(np.int64)
    lo_y = np.floor((np.minimum(y0, y1) - grow) / size).astype(np.int64)
    hi_y = np.floor((np.maximum(y0, y1) + grow) / size).astype(np.int64)
    piece_of, cell_of = [], []
    span = int(max((hi_x - lo_x).max(), (hi_y - lo_y).max())) + 1
    for dx in range(span):
        for dy in range(span):
            keep = (lo_x + dx <= hi_x) & (lo_y + dy <= hi_y)
            piece_of.append(np.nonzero(keep)[0])
            cell_of.append(((lo_x + dx)[keep] << 32) + (lo_y + dy)[keep])
    piece_of, cell_of = np.concatenate(piece_of), np.concatenate(cell_of)
    order = np.lexsort((t0[piece_of], cell_of))
    piece_of, cell_of = piece_of[order], cell_of[order]
    starts = t0[piece_of]
    # Within each cell's block the starts are sorted: entry i meets the entries after it that
    # start no later than it ends. A cell's rank keeps the blocks apart in one searchsorted.
    _, rank = np.unique(cell_of, return_inverse=True)
    key = rank * (horizon + 2.0) + starts
    reach = np.searchsorted(key, rank * (horizon + 2.0) + t1[piece_of], side="right")
    counts = reach - np.arange(len(key)) - 1
    first = np.repeat(np.arange(len(key)), counts)
    offset = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    a, b = piece_of[first], piece_of[first + 1 + offset]
    keep = owner[a] != owner[b]
    a, b = a[keep], b[keep]
    pairs = np.unique(np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1), axis=0) if len(a) else np.zeros((0, 2), int)
    a, b = pairs[:, 0], pairs[:, 1]

    # Narrow phase: the gap d(tau) = d0 + v tau + a tau^2 / 2 on the common time [u0, u1].
    u0, u1 = np.maximum(t0[a], t0[b]), np.minimum(t1[a], t1[b])
    keep = u1 >= u0
    a, b, u0, u1 = a[keep], b[keep], u0[keep], u1[keep]
    ta_, tb_ = u0 - t0[a], u0 - t0[b]
    gap = (
        (x0[a] + vx[a] * ta_ + ax[a] * ta_ * ta_ / 2) - (x0[b] + vx[b] * tb_ + ax[b] * tb_ * tb_ / 2),
        (y0[a] + vy[a] * ta_ + ay[a] * ta_ * ta_ / 2) - (y0[b] + vy[b] * tb_ + ay[b] * tb_ * tb_ / 2),
        (vx[a] + ax[a] * ta_) - (vx[b] + ax[b] * tb_),
        (vy[a] + ay[a] * ta_) - (vy[b] + ay[b] * tb_),
        ax[a] - ax[b],
        ay[a] - ay[b],
    )
    candidates = _turning_points(*gap, u1 - u0)
    squared = _gap_squared(*gap, candidates)
    best = np.argmin(squared, axis=1)
    rows_ = np.arange(len(best))
    distance = np.sqrt(squared[rows_, best])
    when = u0 + candidates[rows_, best]
    scale = max(1.0, float(np.abs(table[:, 3:5]).max()))
    names = [r.name for r, _ in bodies]
    return names, owner[a], owner[b], distance, when, gap, u0, u1, scale


def _place(robot: Robot, policy: Policy, pieces, *, first: bool) -> tuple[float, float]:
    """Where a robot stands before its first piece (its start) or after its last (its goal)."""
    if pieces:
        if first:
            return pieces[0][2], pieces[0][3]
        t0, t1, x, y, vx, vy, ax, ay = pieces[-1]
        h = t1 - t0
        return x + vx * h + ax * h * h / 2, y + vy * h + ay * h * h / 2
    # No motion at all: it stands at the path point of its (only) arc length.
    s = policy.breakpoints[-1][1] if not first else policy.breakpoints[0][1]
    cells = [(float(c[0]), float(c[1])) for c in robot.path]
    return cells[-1] if s > 0 and len(cells) > 1 else cells[0]


def _gap_squared(dx, dy, vx, vy, ax, ay, tau):
    """|d(tau)|^2 for each row's gap at each of its candidate times (rows x candidates)."""
    x = dx[:, None] + vx[:, None] * tau + ax[:, None] * tau * tau / 2
    y = dy[:, None] + vy[:, None] * tau + ay[:, None] * tau * tau / 2
    return x * x + y * y


def _bisect(function, lo, hi, rising, steps: int = 64):
    """Per row, the point of [lo, hi] where ``function`` (monotone there, rising or falling
    as ``rising`` says) crosses zero, to machine precision."""
    import numpy as np

    for _ in range(steps):
        middle = (lo + hi) / 2
        above = function(middle) > 0
        go_low = np.where(rising, above, ~above)
        hi = np.where(go_low, middle, hi)
        lo = np.where(go_low, lo, middle)
    return (lo + hi) / 2


def _turning_points(dx, dy, vx, vy, ax, ay, length):
    """Per row, the times in [0, length] at which |d|^2 may be extreme: both ends and the roots
    of (d . d'), a cubic; absent roots are given as ``length``. Shape (rows, 5)."""
    import numpy as np

    # g(tau) = d . d' = c0 + c1 tau + c2 tau^2 + c3 tau^3
    c0 = dx * vx + dy * vy
    c1 = vx * vx + vy * vy + dx * ax + dy * ay
    c2 = 1.5 * (vx * ax + vy * ay)
    c3 = 0.5 * (ax * ax + ay * ay)

    def g(tau):
        return ((c3 * tau + c2) * tau + c1) * tau + c0

    # g' = c1 + 2 c2 tau + 3 c3 tau^2: its roots split [0, length] into pieces where g is
    # monotone (the stable form of the quadratic's roots).
    qa, qb, qc = 3 * c3, 2 * c2, c1
    disc = qb * qb - 4 * qa * qc
    real = (qa > 0) & (disc > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = -0.5 * (qb + np.copysign(np.sqrt(np.maximum(disc, 0.0)), qb))
        r1 = np.where(real & (qa != 0), q / qa, length)
        r2 = np.where(real & (q != 0), qc / q, length)
    r1 = np.nan_to_num(r1, nan=length, posinf=length, neginf=length)
    r2 = np.nan_to_num(r2, nan=length, posinf=length, neginf=length)
    edges = np.sort(np.stack([np.zeros_like(length), np.clip(r1, 0, length), np.clip(r2, 0, length), length], axis=1), axis=1)
    roots = np.repeat(length[:, None], 3, axis=1)
    # Without relative acceleration g is linear: its root in closed form (most pieces).
    straight = (c3 == 0) & (c2 == 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        roots[:, 0] = np.where(straight & (c1 > 0), np.clip(-c0 / c1, 0, length), length)
    curved = np.nonzero(~straight)[0]
    if len(curved):
        c0, c1, c2, c3 = c0[curved], c1[curved], c2[curved], c3[curved]
        for k in range(3):
            lo, hi = edges[curved, k], edges[curved, k + 1]
            glo, ghi = g(lo), g(hi)
            crosses = (hi > lo) & (np.sign(glo) != np.sign(ghi)) & (glo != 0)
            root = _bisect(g, lo.copy(), hi.copy(), glo < ghi)
            roots[curved, k] = np.where(crosses, root, length[curved])
    return np.concatenate([np.zeros_like(length)[:, None], length[:, None], roots], axis=1)


def _first_contact(dx, dy, vx, vy, ax, ay, u0, u1, limit):
    """The first time in [u0, u1] at which |d(tau)| < limit (it is known to happen): |d|^2 is
    monotone between its turning points, so the first piece that dips below is bisected."""
    import numpy as np

    length = u1 - u0
    times = np.sort(_turning_points(dx, dy, vx, vy, ax, ay, length), axis=1)
    below = _gap_squared(dx, dy, vx, vy, ax, ay, times) - limit * limit
    dips = np.minimum(below[:, :-1], below[:, 1:]) < 0
    piece = np.argmax(dips, axis=1)
    rows = np.arange(len(piece))
    lo, hi = times[rows, piece], times[rows, piece + 1]
    inside = below[rows, piece] < 0

    def excess(tau):
        return _gap_squared(dx, dy, vx, vy, ax, ay, tau[:, None])[:, 0] - limit * limit

    crossing = _bisect(excess, lo.copy(), hi.copy(), np.zeros(len(lo), bool))
    return u0 + np.where(inside, lo, crossing)
