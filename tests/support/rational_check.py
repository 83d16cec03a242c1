"""A brute-force plan checker in exact rational arithmetic, written apart from attnplan.check.

It shares no code with the checker or the solvers: every float of the plan is read as the
exact rational it stands for (``Fraction(float)``), every test compares all pairs (of
breakpoints, of attention entries) instead of keeping running extremes, and stays come from
the monotone definition [sup{t: sigma(t) <= s}, inf{t: sigma(t) >= f}] instead of a sweep over
pieces (with the checker's one tolerance rule: a position within its tolerance of a segment's
end is at that end). Instead of a verdict it returns how large each violation is, so that a
test can say: exactly valid -> the checker accepts; violated by more than its stated
tolerance -> it rejects.

The combined model is re-checked too:

- velocity-continuous policies (plan format 2): pieces of constant acceleration, their
  positions against their speeds piece by piece, the speed, acceleration and braking limits,
  rest at both ends and no jump of speed for robots with limits. Where a time is the root of
  a piece's quadratic (when it reaches a position) it is bracketed by bisection on rationals
  to 2**-90 of the piece, far below any tolerance;
- checks: the robot stands at the check for its reserved time, and the stay (the operator)
  lasts until it leaves the check;
- k-operator segments, with and without margins (each of the k operators covers the padded
  stay), skills, shifts, switch times between an operator's robots;
- robots with bodies: the closest approach of every pair of discs, from the exact quartic of
  their squared distance on each common time piece (its turning points isolated through its
  derivatives, each root by bisection), against 2r;
- workspaces (:func:`route_sizes`): legal steps, ends, length, dangerous cells inside
  critical segments, and what each zone asks (skill, count, a check where a robot leaves a
  checked zone), read cell by cell from the grid.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import replace
from fractions import Fraction

from attnplan.check import ABSOLUTE_TOLERANCE, RELATIVE_TOLERANCE
from attnplan.model import Plan, Problem, Robot, RouteRequest, Scenario

# A categorical violation (wrong operator index, a robot missing): larger than any tolerance.
CATEGORICAL = Fraction(10) ** 12

# Bisection steps for a root inside one piece: 2**-90 of its duration.
STEPS = 90


def _q(value: float) -> Fraction:
    return Fraction(value)


def _slack(value: Fraction) -> Fraction:
    """The checker's stated tolerance for a quantity of this magnitude (its one rule: a
    position within it of a segment's end is at that end, not inside)."""
    return _q(RELATIVE_TOLERANCE) * abs(value) + _q(ABSOLUTE_TOLERANCE)


def _diff(a, b) -> Fraction:
    """How far two pieces of problem data are apart: numbers by their difference, the rest
    (names, skills, None against a number) categorically."""
    if a is None or b is None or isinstance(a, (str, bool, frozenset)) or isinstance(b, (str, bool, frozenset)):
        return Fraction(0) if a == b else CATEGORICAL
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        if not (math.isfinite(a) and math.isfinite(b)):
            return Fraction(0) if a == b else CATEGORICAL
        return abs(_q(a) - _q(b))
    if isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)):
        if len(a) != len(b):
            return CATEGORICAL
        return max((_diff(x, y) for x, y in zip(a, b)), default=Fraction(0))
    if hasattr(a, "__dataclass_fields__") and type(a) is type(b):
        return max((_diff(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__), default=Fraction(0))
    return Fraction(0) if a == b else CATEGORICAL


def _same_team(problem: Problem, plan: Plan) -> tuple[Plan, Fraction]:
    """The plan with its entries indexing the problem's team (a team is a set of named
    people), and how far the teams differ (their shifts by the largest difference)."""
    ours = {person.name: person for person in plan.team}
    theirs = {person.name: k for k, person in enumerate(problem.team)}
    if len(ours) != len(plan.team) or ours.keys() != theirs.keys():
        return plan, CATEGORICAL
    off = max((_diff(ours[n], problem.team[k]) for n, k in theirs.items()), default=Fraction(0))
    if not plan.team:
        return plan, off
    index = [theirs[person.name] for person in plan.team]
    entries = tuple(replace(a, operator=index[a.operator]) if 0 <= a.operator < len(index) else a for a in plan.attention)
    return replace(plan, attention=entries, team=problem.team), off


# --- A policy's motion, piece by piece, in rationals. ---


class _Piece:
    """sigma on [ta, tb]: xa + va tau + acc tau^2 / 2 (tau = t - ta): a straight piece of
    plan format 1 (acc = 0, va its slope) or a piece of constant acceleration (format 2)."""

    __slots__ = ("ta", "tb", "xa", "va", "acc")

    def __init__(self, ta: Fraction, tb: Fraction, xa: Fraction, va: Fraction, acc: Fraction) -> None:
        self.ta, self.tb, self.xa, self.va, self.acc = ta, tb, xa, va, acc

    def at(self, t: Fraction) -> Fraction:
        tau = t - self.ta
        return self.xa + self.va * tau + self.acc * tau * tau / 2

    @property
    def xb(self) -> Fraction:
        return self.at(self.tb)

    def when(self, y: Fraction) -> Fraction:
        """A time in [ta, tb] at which the piece is at ``y`` (x(ta) <= y <= x(tb)): exact on
        straight pieces, bracketed to 2**-STEPS of the piece on curved ones."""
        if self.acc == 0:
            return self.ta + (y - self.xa) / self.va if self.va else self.ta
        lo, hi = self.ta, self.tb
        for _ in range(STEPS):
            mid = (lo + hi) / 2
            if self.at(mid) < y:
                lo = mid
            else:
                hi = mid
        return (lo + hi) / 2


def _pieces(points: list[tuple[Fraction, Fraction]], speeds: list[Fraction] | None) -> list[_Piece]:
    """The pieces of positive duration of a policy (waits included)."""
    out = []
    for k in range(len(points) - 1):
        (ta, xa), (tb, xb) = points[k], points[k + 1]
        if tb <= ta:
            continue
        if speeds is None:
            out.append(_Piece(ta, tb, xa, (xb - xa) / (tb - ta), Fraction(0)))
        else:
            out.append(_Piece(ta, tb, xa, speeds[k], (speeds[k + 1] - speeds[k]) / (tb - ta)))
    return out


def _enter(pieces: list[_Piece], end: Fraction, s: Fraction) -> Fraction:
    """sup{t : sigma(t) <= s} for a monotone policy (``end``: its last time)."""
    for piece in pieces:
        if piece.xb > s:
            return piece.ta if piece.xa > s else piece.when(s)
    return end


def _leave(pieces: list[_Piece], end: Fraction, f: Fraction) -> Fraction:
    """inf{t : sigma(t) >= f} for a monotone policy (``end``: its last time)."""
    if not pieces:
        return end if f > 0 else Fraction(0)
    if pieces[0].xa >= f:
        return pieces[0].ta
    for piece in pieces:
        if piece.xb >= f:
            return piece.ta if piece.xa >= f else piece.when(f)
    return end


def _policy_violations(robot: Robot, points: list[tuple[Fraction, Fraction]], speeds: list[Fraction] | None) -> list[tuple[str, Fraction]]:
    length, speed = _q(robot.length), _q(robot.speed)
    out = []
    t0, x0 = points[0]
    out += [("start", abs(t0)), ("start", abs(x0))]
    for j in range(len(points)):
        for k in range(j + 1, len(points)):
            (tj, xj), (tk, xk) = points[j], points[k]
            out.append(("time back", tj - tk))
            out.append(("reverse", xj - xk))
            out.append(("speed", (xk - xj) - speed * (tk - tj)))
    out.append(("end", abs(points[-1][1] - length)))
    out.append(("beyond", max(x for _, x in points) - length))
    limited = robot.acceleration is not None
    if speeds is None:
        if limited:
            out.append(("no speeds", CATEGORICAL))
    elif len(speeds) != len(points):
        out.append(("speeds", CATEGORICAL))
    else:
        up = _q(robot.acceleration) if limited else None
        down = _q(robot.deceleration) if robot.deceleration is not None else up
        if limited:
            out += [("not at rest", abs(speeds[0])), ("not at rest", abs(speeds[-1]))]
        for v in speeds:
            out += [("speed below 0", -v), ("speed", v - speed)]
        for k in range(len(points) - 1):
            (ta, xa), (tb, xb), va, vb = points[k], points[k + 1], speeds[k], speeds[k + 1]
            span = max(tb - ta, Fraction(0))
            # Constant acceleration from va to vb covers exactly (va + vb) / 2 * span.
            out.append(("shape", abs((xb - xa) - (va + vb) / 2 * span)))
            if limited:
                # The speed change beyond what the limits allow over the piece (a jump when
                # the piece takes no time).
                out += [("acceleration", (vb - va) - up * span), ("deceleration", (va - vb) - down * span)]
    return [(kind, size) for kind, size in out if size > 0]


# --- Robots with bodies: centres on their paths, the closest approach of two. ---


def _arcs(robot: Robot) -> tuple[list[tuple[Fraction, Fraction]], list[Fraction]]:
    """The path's cell centres and their arc lengths, rescaled onto the robot's length."""
    cells = [(Fraction(c[0]), Fraction(c[1])) for c in robot.path]
    at = [Fraction(0)]
    for a, b in zip(robot.path, robot.path[1:]):
        at.append(at[-1] + _q(math.hypot(b[0] - a[0], b[1] - a[1])))
    if at[-1] > 0 and robot.length > 0:
        at = [a * _q(robot.length) / at[-1] for a in at]
    return cells, at


def _centre_pieces(robot: Robot, pieces: list[_Piece], horizon: Fraction):
    """(u0, u1, P0, P1, P2) per piece of the centre's motion: P0 + P1 tau + P2 tau^2 (vectors,
    tau = t - u0) on [u0, u1], from t = 0 (at its start) to ``horizon`` (at its goal)."""
    cells, at = _arcs(robot)

    def segment(s: Fraction) -> int:
        if len(cells) == 1:
            return 0
        return max(1, min(len(at) - 1, bisect.bisect_right(at, s))) - 1

    def point(s: Fraction) -> tuple[Fraction, Fraction]:
        j = segment(s)
        if len(cells) == 1 or at[j + 1] == at[j]:
            return cells[j]
        w = (s - at[j]) / (at[j + 1] - at[j])
        return cells[j][0] + (cells[j + 1][0] - cells[j][0]) * w, cells[j][1] + (cells[j + 1][1] - cells[j][1]) * w

    out = []
    clock = Fraction(0)
    for piece in pieces:
        if piece.ta > clock:  # (never for a valid policy) standing where it is
            x, y = point(piece.xa)
            out.append((clock, piece.ta, (x, y), (Fraction(0),) * 2, (Fraction(0),) * 2))
        lo, hi = min(piece.xa, piece.xb), max(piece.xa, piece.xb)
        cuts = [piece.ta] + sorted(piece.when(a) for a in at[1:-1] if lo < a < hi) + [piece.tb]
        for u0, u1 in zip(cuts, cuts[1:]):
            if u1 <= u0:
                continue
            middle = piece.at((u0 + u1) / 2)
            j = segment(middle)
            if len(cells) == 1 or at[j + 1] == at[j]:
                ex = ey = Fraction(0)
            else:
                span = at[j + 1] - at[j]
                ex, ey = (cells[j + 1][0] - cells[j][0]) / span, (cells[j + 1][1] - cells[j][1]) / span
            # sigma(u0 + tau) = s0 + w0 tau + acc tau^2 / 2 along the straight segment j.
            s0, w0 = piece.at(u0), piece.va + piece.acc * (u0 - piece.ta)
            base = (cells[j][0] + ex * (s0 - at[j]), cells[j][1] + ey * (s0 - at[j]))
            out.append((u0, u1, base, (ex * w0, ey * w0), (ex * piece.acc / 2, ey * piece.acc / 2)))
        clock = piece.tb
    goal = point(pieces[-1].xb) if pieces else point(Fraction(0))
    if clock < horizon:
        out.append((clock, horizon, goal, (Fraction(0),) * 2, (Fraction(0),) * 2))
    return out


def _shifted(p0, p1, p2, d: Fraction):
    """The polynomial P0 + P1 tau + P2 tau^2 re-based at tau = d."""
    return (
        tuple(a + b * d + c * d * d for a, b, c in zip(p0, p1, p2)),
        tuple(b + 2 * c * d for b, c in zip(p1, p2)),
        p2,
    )


def _poly_value(coefficients: list[Fraction], x: Fraction) -> Fraction:
    value = Fraction(0)
    for c in reversed(coefficients):
        value = value * x + c
    return value


def _derivative(coefficients: list[Fraction]) -> list[Fraction]:
    return [k * c for k, c in enumerate(coefficients)][1:]


def _roots(coefficients: list[Fraction], lo: Fraction, hi: Fraction) -> list[Fraction]:
    """Points of [lo, hi] within 2**-STEPS of every root of the polynomial there, found by
    splitting at the roots of its derivative (where it is monotone) and bisecting."""
    while coefficients and coefficients[-1] == 0:
        coefficients = coefficients[:-1]
    if len(coefficients) <= 1:
        return []
    if len(coefficients) == 2:
        root = -coefficients[0] / coefficients[1]
        return [root] if lo <= root <= hi else []
    edges = [lo] + _roots(_derivative(coefficients), lo, hi) + [hi]
    out = []
    for a, b in zip(edges, edges[1:]):
        fa, fb = _poly_value(coefficients, a), _poly_value(coefficients, b)
        if fa == 0:
            out.append(a)
            continue
        if (fa > 0) == (fb > 0) or b <= a:
            continue
        rising = fa < 0
        for _ in range(STEPS):
            mid = (a + b) / 2
            if (_poly_value(coefficients, mid) < 0) == rising:
                a = mid
            else:
                b = mid
        out.append((a + b) / 2)
    return out


def _closest(first, second) -> Fraction:
    """The smallest squared distance of two centre motions (lists of pieces from
    :func:`_centre_pieces` covering the same times)."""
    best = None
    j = 0
    for u0, u1, p0, p1, p2 in first:
        while j < len(second) and second[j][1] <= u0:
            j += 1
        k = j
        while k < len(second) and second[k][0] < u1:
            v0, v1, q0, q1, q2 = second[k]
            lo, hi = max(u0, v0), min(u1, v1)
            if hi > lo:
                a0, a1, a2 = _shifted(p0, p1, p2, lo - u0)
                b0, b1, b2 = _shifted(q0, q1, q2, lo - v0)
                g0, g1, g2 = (tuple(x - y for x, y in zip(a, b)) for a, b in ((a0, b0), (a1, b1), (a2, b2)))
                # |g|^2 = sum over axes of (g0 + g1 tau + g2 tau^2)^2: a quartic in tau.
                quartic = [Fraction(0)] * 5
                for x0, x1, x2 in zip(g0, g1, g2):
                    quartic[0] += x0 * x0
                    quartic[1] += 2 * x0 * x1
                    quartic[2] += x1 * x1 + 2 * x0 * x2
                    quartic[3] += 2 * x1 * x2
                    quartic[4] += x2 * x2
                h = hi - lo
                candidates = [Fraction(0), h] + _roots(_derivative(quartic), Fraction(0), h)
                value = min(_poly_value(quartic, c) for c in candidates)
                best = value if best is None else min(best, value)
            k += 1
    return best if best is not None else CATEGORICAL


def _bounds(motion):
    """The box each centre piece stays in (its arc is monotone along a straight segment, so
    its ends bound it), as floats, for the broad phase."""
    out = []
    for u0, u1, p0, p1, p2 in motion:
        h = u1 - u0
        end = tuple(a + b * h + c * h * h for a, b, c in zip(p0, p1, p2))
        out.append((float(u0), float(u1), min(float(p0[0]), float(end[0])), max(float(p0[0]), float(end[0])),
                    min(float(p0[1]), float(end[1])), max(float(p0[1]), float(end[1]))))
    return out


def _near(first, second, boxes_a, boxes_b, reach: float):
    """The pieces of ``first`` and ``second`` whose boxes, in time and space, come within
    ``reach`` of each other (with a wide margin for the floats' rounding)."""
    keep_a, keep_b = set(), set()
    for i, (a0, a1, ax0, ax1, ay0, ay1) in enumerate(boxes_a):
        for k, (b0, b1, bx0, bx1, by0, by1) in enumerate(boxes_b):
            if b0 >= a1 or a0 >= b1:
                continue
            dx = max(0.0, bx0 - ax1, ax0 - bx1)
            dy = max(0.0, by0 - ay1, ay0 - by1)
            if math.hypot(dx, dy) <= reach + 1e-6:
                keep_a.add(i)
                keep_b.add(k)
    return keep_a, keep_b


def collision_sizes(robots: list[Robot], policies, radius: float) -> list[tuple[str, Fraction]]:
    """Per pair of robots with a path whose discs of ``radius`` overlap: by how much (2r minus
    their closest approach, in length units)."""
    bodies = [(r, p) for r, p in zip(robots, policies) if r.path]
    if len(bodies) < 2:
        return []
    two_r = 2 * _q(radius)
    motions = []
    ends = []
    for robot, policy in bodies:
        points = [(_q(t), _q(x)) for t, x in policy.breakpoints]
        speeds = None if policy.velocities is None else [_q(v) for v in policy.velocities]
        motions.append(_pieces(points, speeds))
        ends.append(points[-1][0])
    horizon = max(ends) + 1
    centres = [_centre_pieces(robot, pieces, horizon) for (robot, _), pieces in zip(bodies, motions)]
    boxes = [_bounds(c) for c in centres]
    out = []
    for i in range(len(bodies)):
        for j in range(i + 1, len(bodies)):
            keep_a, keep_b = _near(centres[i], centres[j], boxes[i], boxes[j], float(two_r))
            if not keep_a:
                continue
            # Only the near pieces: the far ones cannot come within 2r.
            first = [c for k, c in enumerate(centres[i]) if k in keep_a]
            second = [c for k, c in enumerate(centres[j]) if k in keep_b]
            squared = _closest(first, second)
            if squared < two_r * two_r:
                root = Fraction(math.sqrt(float(squared)))
                out.append(("collision", (two_r * two_r - squared) / (two_r + root)))
    return out


# --- The whole plan. ---


def violation_sizes(problem: Problem | Scenario, plan: Plan, margin=None) -> list[tuple[str, Fraction]]:
    """Every violation of ``plan`` with its size (seconds or length units); empty when the
    plan is exactly valid. Stays of a policy violated by more than the checker's tolerance
    are not derived (as in the checker). A ``margin`` is required on top of the plan's own.
    A :class:`~attnplan.model.Scenario` is re-checked through :func:`route_sizes` first."""
    if isinstance(problem, Scenario):
        out, routed = route_sizes(problem, plan)
        return out + violation_sizes(routed, plan, margin)
    out: list[tuple[str, Fraction]] = []
    plan, team_off = _same_team(problem, plan)
    if plan.operators != problem.operators or _q(plan.switch_time) != _q(problem.switch_time):
        out.append(("problem", CATEGORICAL))
    out.append(("team", team_off))
    tolerance = _q(RELATIVE_TOLERANCE) * _q(scale_of(plan)) + _q(ABSOLUTE_TOLERANCE)
    team = problem.team
    by_name = {r.name: r for r in problem.robots}
    names = [r.name for r in plan.robots]
    if sorted(names) != sorted(by_name):
        out.append(("robots", CATEGORICAL))
    if problem.robot_radius is not None:
        out.append(("radius", CATEGORICAL if plan.robot_radius is None else abs(_q(plan.robot_radius) - _q(problem.robot_radius))))
    switch = _q(problem.switch_time)
    stays: list[tuple[str, Fraction, Fraction]] = []
    needs: list[tuple[int, frozenset]] = []  # per stay: how many operators, which skills
    padded: list[tuple[str, Fraction, Fraction, int, frozenset]] = []  # stays with a margin
    margins = [m for m in (plan.margin, margin) if m is not None]
    finish = {}
    invalid: set[str] = set()
    for planned, policy in zip(plan.robots, plan.policies):
        robot = by_name.get(planned.name)
        if robot is None:
            continue
        if planned.type != robot.type or [planned.need(k) for k in range(len(planned.critical))] != [robot.need(k) for k in range(len(robot.critical))]:
            out.append(("problem", CATEGORICAL))
        if len(planned.critical) != len(robot.critical) or len(planned.checks) != len(robot.checks):
            out.append(("problem", CATEGORICAL))
        if (planned.path is None) != (robot.path is None) or (robot.path is not None and [tuple(c) for c in planned.path] != [tuple(c) for c in robot.path]):
            out.append(("path", CATEGORICAL))
        # The plan's copy of the robot's numbers: off by how much (the checker's one rule).
        ours = [planned.length, planned.speed] + [v for segment in planned.critical for v in segment]
        theirs = [robot.length, robot.speed] + [v for segment in robot.critical for v in segment]
        out += [("copy", abs(_q(a) - _q(b))) for a, b in zip(ours, theirs)]
        out.append(("copy", _diff([(c.position, c.supervision) for c in planned.checks], [(c.position, c.supervision) for c in robot.checks])))
        out.append(("copy", _diff((planned.acceleration, planned.braking), (robot.acceleration, robot.braking))))
        points = [(_q(t), _q(x)) for t, x in policy.breakpoints]
        speeds = None if policy.velocities is None else [_q(v) for v in policy.velocities]
        bad = _policy_violations(robot, points, speeds)
        out += bad
        if any(size > tolerance for _, size in bad):
            invalid.add(robot.name)  # its violation is counted with its size; no stays follow
            continue
        if speeds is not None and len(speeds) != len(points):
            invalid.add(robot.name)
            continue
        pieces = _pieces(points, speeds)
        end = points[-1][0]
        finish[robot.name] = next((t for t, x in points if x >= _q(robot.length)), end)
        # Checks: the robot stands at each for its reserved time (at a check is within the
        # tolerance of it, on the way in and out).
        leaves = []
        for check in robot.checks:
            x = _q(check.position)
            stood = _leave(pieces, end, x + _slack(x)) - _leave(pieces, end, x - _slack(x))
            out.append(("check", _q(check.supervision.reserve) - stood))
            leaves.append((x, _leave(pieces, end, x + _slack(x))))
        for k, (s, f) in enumerate(robot.critical):
            s, f = _q(s), _q(f)
            start = _enter(pieces, end, s + _slack(s))
            stop = max([_leave(pieces, end, f - _slack(f))] + [t for x, t in leaves if s < x <= f])
            stays.append((robot.name, start, stop))
            needs.append((robot.need(k).operators, robot.skills_for(k)))
            for m in margins:
                # The margin's padding, cut at the robot's leaving its start and at its goal.
                pad = _q(m.seconds) + _q(m.fraction) * (f - s) / _q(robot.speed)
                if stop > start and pad > 0:
                    padded.append((robot.name, max(_enter(pieces, end, Fraction(0)), start - pad), min(finish[robot.name], stop + pad),
                                   robot.need(k).operators, robot.skills_for(k)))

    # Capacity: the total time during which the robots strictly inside need more than p operators.
    moments = sorted({t for _, a, b in stays for t in (a, b)})
    over = Fraction(0)
    for a, b in zip(moments, moments[1:]):
        inside = sum(count for (_, s, f), (count, _) in zip(stays, needs) if s <= a and b <= f)
        if inside > problem.operators:
            over += b - a
    if over > 0:
        out.append(("capacity", over))

    # Attention: each stay of positive length inside entries of as many able operators as it needs.
    entries = [(a.operator, a.robot, _q(a.start), _q(a.end)) for a in plan.attention]

    def ranked(name: str, s: Fraction, f: Fraction, skills: frozenset) -> list[tuple[Fraction, int]]:
        """Per able operator its best entry for [s, f] (how far short, entry), best first."""
        best_of: dict[int, tuple[Fraction, int]] = {}
        for k, (operator, robot, start, end) in enumerate(entries):
            if robot != name or not 0 <= operator < problem.operators:
                continue
            if team and not skills <= team[operator].skills:
                continue
            candidate = (max(start - s, f - end, Fraction(0)), k)
            if operator not in best_of or candidate < best_of[operator]:
                best_of[operator] = candidate
        return sorted(best_of.values())

    first_cover = set()
    for (name, s, f), (count, skills) in zip(stays, needs):
        if f <= s:
            continue
        # The count-th best operator decides.
        best = ranked(name, s, f, skills)
        if len(best) < count:
            out.append(("unsupervised", f - s if not best else CATEGORICAL))
            continue
        worst = best[count - 1][0]
        if worst > 0:
            out.append(("unsupervised", worst))
        # The count best entries are this stay's covers, short or not (a short one is counted
        # above by how much): the others of the count are not unused for it.
        first_cover.update(k for d, k in best[:count] if d == 0 or count > 1)
    for name, s, f, count, skills in padded:
        # Each of the count operators keeps the padding too.
        best = ranked(name, s, f, skills)
        if len(best) < count:
            out.append(("unsupervised margin", f - s if not best else CATEGORICAL))
        elif best[count - 1][0] > 0:
            out.append(("unsupervised margin", best[count - 1][0]))
    for k, (operator, robot, start, end) in enumerate(entries):
        if not 0 <= operator < problem.operators or robot not in by_name:
            out.append(("operator", CATEGORICAL))
        if end < start:
            out.append(("backwards entry", start - end))
        if team and 0 <= operator < len(team) and team[operator].available is not None:
            outside = min(max(_q(a) - start, end - _q(b), Fraction(0)) for a, b in team[operator].available)
            if outside > 0:
                out.append(("off shift", outside))
        if k not in first_cover and robot not in invalid:
            # How far this entry is from being the cover of some stay of its robot.
            own = [max(start - s, f - end, Fraction(0)) for name, s, f in stays if name == robot and f > s]
            size = min(own, default=CATEGORICAL)
            out.append(("unused entry", size if size > 0 else CATEGORICAL))
    for i in range(len(entries)):
        for j in range(i + 1, len(entries)):
            (oi, ri, si, ei), (oj, rj, sj, ej) = entries[i], entries[j]
            if oi != oj:
                continue
            need = Fraction(0) if ri == rj else switch
            clash = min(ei + need - sj, ej + need - si)
            if clash > 0:
                out.append(("operator clash", clash))

    # Bodies: compared only when every policy is valid (as the checker does).
    if problem.robot_radius is not None and len(finish) == len(by_name):
        order = {r.name: k for k, r in enumerate(plan.robots)}
        robots = list(problem.robots)
        out += collision_sizes(robots, [plan.policies[order[r.name]] for r in robots], problem.robot_radius)

    # Claims.
    makespan, bound = _q(plan.makespan), _q(plan.lower_bound)
    if finish and len(finish) == len(by_name):
        out.append(("makespan", abs(max(finish.values()) - makespan)))
    travel = max((_q(r.length) / _q(r.speed) for r in problem.robots), default=Fraction(0))
    critical = sum((r.need(k).operators * (_q(f) - _q(s)) / _q(r.speed) for r in problem.robots for k, (s, f) in enumerate(r.critical)), Fraction(0))
    own = max(travel, critical / problem.operators) if problem.operators else travel
    out.append(("below bound", own - makespan))
    out.append(("bound above makespan", bound - makespan))
    if plan.status == "optimal":
        out.append(("optimal with a gap", makespan - bound))
    return [(kind, size) for kind, size in out if size > 0]


# --- Workspaces: routes on the grid and what its zones ask. ---


def route_sizes(scenario: Scenario, plan: Plan) -> tuple[list[tuple[str, Fraction]], Problem]:
    """The violations of the plan's routes for the scenario's route requests, and the routed
    problem (the plan's robots for the requests, the scenario's fixed trajectories)."""
    out: list[tuple[str, Fraction]] = []
    grid = scenario.grid
    planned = {r.name: r for r in plan.robots}
    robots = []
    for wanted in scenario.robots:
        if not isinstance(wanted, RouteRequest):
            robots.append(wanted)
            continue
        robot = planned.get(wanted.name)
        if robot is None or not robot.path:
            out.append(("route", CATEGORICAL))
            if robot is not None:
                robots.append(robot)
            continue
        robots.append(robot)
        path = [tuple(c) for c in robot.path]
        if path[0] != tuple(wanted.start) or path[-1] != tuple(wanted.goal):
            out.append(("route ends", CATEGORICAL))
        out.append(("route speed", abs(_q(robot.speed) - _q(wanted.speed))))
        if (robot.acceleration, robot.deceleration, robot.type) != (wanted.acceleration, wanted.deceleration, wanted.type):
            out.append(("route robot", CATEGORICAL))
        lengths = [Fraction(0)]
        inside = lambda c: 0 <= c[0] < grid.width and 0 <= c[1] < grid.height  # noqa: E731
        for a, b in zip(path, path[1:]):
            dx, dy = b[0] - a[0], b[1] - a[1]
            legal = max(abs(dx), abs(dy)) == 1 and inside(b) and not grid.blocked[b[1]][b[0]]
            if dx and dy:
                legal = legal and grid.connectivity != 4 and not grid.blocked[a[1]][b[0]] and not grid.blocked[b[1]][a[0]]
            if not legal:
                out.append(("illegal step", CATEGORICAL))
            lengths.append(lengths[-1] + _q(math.hypot(dx, dy)))
        out.append(("route length", abs(lengths[-1] - _q(robot.length))))
        if not all(inside(c) for c in path):
            continue
        last = len(path) - 1
        critical = [(_q(s), _q(f)) for s, f in robot.critical]
        for k, cell in enumerate(path):
            zone = grid.zone_at(cell)
            if zone is None:
                continue
            lo = Fraction(0) if k == 0 else (lengths[k - 1] + lengths[k]) / 2
            hi = lengths[-1] if k == last else (lengths[k] + lengths[k + 1]) / 2
            if hi <= lo:
                continue  # a one-cell path: at its goal from t = 0
            # The segment that holds the cell's stretch best, and by how much it misses.
            short, j = min(((max(s - lo, Fraction(0)) + max(hi - f, Fraction(0)), j) for j, (s, f) in enumerate(critical)), default=(hi - lo, -1))
            if short > 0:
                out.append(("dangerous cell outside", short))
            if j < 0:
                continue
            need = robot.need(j)
            if zone.skill is not None and zone.skill not in robot.skills_for(j):
                out.append(("zone skill", CATEGORICAL))
            if need.operators < zone.operators:
                out.append(("zone count", CATEGORICAL))
            if zone.supervision is not None and k < last:
                beyond = grid.zone_at(path[k + 1])
                if beyond is None or beyond.supervision != zone.supervision:
                    # The robot leaves a checked zone halfway along the edge out of the cell.
                    x = (lengths[k] + lengths[k + 1]) / 2
                    near = [abs(_q(c.position) - x) for c in robot.checks if c.supervision == zone.supervision]
                    out.append(("zone check", min(near, default=CATEGORICAL)))
    radius = scenario.robot_radius if scenario.collisions else None
    return [(kind, size) for kind, size in out if size > 0], Problem(scenario.operators, tuple(robots), scenario.switch_time, robot_radius=radius, team=scenario.team)


def scale_of(plan: Plan) -> float:
    """The largest magnitude in the plan: the checker's relative tolerance applies to it."""
    numbers = [abs(v) for p in plan.policies for point in p.breakpoints for v in point if math.isfinite(v)]
    numbers += [abs(v) for a in plan.attention for v in (a.start, a.end) if math.isfinite(v)]
    numbers += [abs(v) for v in (plan.makespan, plan.lower_bound) if math.isfinite(v)] + [r.length for r in plan.robots]
    return max(numbers, default=0.0)
