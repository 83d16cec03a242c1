"""A brute-force plan checker in exact rational arithmetic, written apart from attnplan.check.

It shares no code with the checker or the solvers: every float of the plan is read as the
exact rational it stands for (``Fraction(float)``), every test compares all pairs (of
breakpoints, of attention entries) instead of keeping running extremes, and stays come from
the monotone definition [sup{t: sigma(t) <= s}, inf{t: sigma(t) >= f}] instead of a sweep over
pieces (with the checker's one tolerance rule: a position within its tolerance of a segment's
end is at that end). Instead of a verdict it returns how large each violation is, so that a test can say:
exactly valid -> the checker accepts; violated by more than its stated tolerance -> it rejects.
"""

from __future__ import annotations

from fractions import Fraction

from dataclasses import replace

from attnplan.check import ABSOLUTE_TOLERANCE, RELATIVE_TOLERANCE
from attnplan.model import Plan, Problem

# A categorical violation (wrong operator index, a robot missing): larger than any tolerance.
CATEGORICAL = Fraction(10) ** 12


def _q(value: float) -> Fraction:
    return Fraction(value)


def _slack(value: Fraction) -> Fraction:
    """The checker's stated tolerance for a quantity of this magnitude (its one rule: a
    position within it of a segment's end is at that end, not inside)."""
    return _q(RELATIVE_TOLERANCE) * abs(value) + _q(ABSOLUTE_TOLERANCE)


def _same_team(problem: Problem, plan: Plan) -> Plan | None:
    """The plan with its entries indexing the problem's team (a team is a set of named
    people), or None when the teams differ; numbers compared exactly here."""
    ours = {person.name: person for person in plan.team}
    theirs = {person.name: k for k, person in enumerate(problem.team)}
    if len(ours) != len(plan.team) or ours.keys() != theirs.keys() or any(ours[n] != problem.team[k] for n, k in theirs.items()):
        return None
    index = [theirs[person.name] for person in plan.team]
    entries = tuple(replace(a, operator=index[a.operator]) if 0 <= a.operator < len(index) else a for a in plan.attention)
    return replace(plan, attention=entries, team=problem.team)


def _policy_violations(length: Fraction, speed: Fraction, points: list[tuple[Fraction, Fraction]]) -> list[tuple[str, Fraction]]:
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
    return [(kind, size) for kind, size in out if size > 0]


def _enter(points, s: Fraction) -> Fraction:
    """sup{t : sigma(t) <= s} for a monotone policy."""
    for (ta, xa), (tb, xb) in zip(points, points[1:]):
        if xa <= s < xb:
            return ta + (s - xa) * (tb - ta) / (xb - xa)
    return points[-1][0]


def _leave(points, f: Fraction) -> Fraction:
    """inf{t : sigma(t) >= f} for a monotone policy."""
    if points[0][1] >= f:
        return points[0][0]
    for (ta, xa), (tb, xb) in zip(points, points[1:]):
        if xa < f <= xb:
            return ta + (f - xa) * (tb - ta) / (xb - xa)
    return points[-1][0]


def violation_sizes(problem: Problem, plan: Plan, margin=None) -> list[tuple[str, Fraction]]:
    """Every violation of ``plan`` with its size (seconds or length units); empty when the
    plan is exactly valid. Stays of an invalid policy are not derived (as in the checker).
    A ``margin`` is required on top of the plan's own."""
    out: list[tuple[str, Fraction]] = []
    same = _same_team(problem, plan)
    if plan.operators != problem.operators or _q(plan.switch_time) != _q(problem.switch_time) or same is None:
        out.append(("problem", CATEGORICAL))
    plan = same or plan
    team = problem.team
    by_name = {r.name: r for r in problem.robots}
    names = [r.name for r in plan.robots]
    if sorted(names) != sorted(by_name):
        out.append(("robots", CATEGORICAL))
    switch = _q(problem.switch_time)
    stays: list[tuple[str, Fraction, Fraction]] = []
    needs: list[tuple[int, frozenset]] = []  # per stay: how many operators, which skills
    padded: list[tuple[str, Fraction, Fraction]] = []  # stays with the plan's margin
    margins = [m for m in (plan.margin, margin) if m is not None]
    finish = {}
    invalid: set[str] = set()
    for planned, policy in zip(plan.robots, plan.policies):
        robot = by_name.get(planned.name)
        if robot is None:
            continue
        if planned.type != robot.type or [planned.need(k) for k in range(len(planned.critical))] != [robot.need(k) for k in range(len(robot.critical))]:
            out.append(("problem", CATEGORICAL))
        # The plan's copy of the robot's numbers: off by how much (the checker's one rule).
        if len(planned.critical) != len(robot.critical):
            out.append(("problem", CATEGORICAL))
        ours = [planned.length, planned.speed] + [v for segment in planned.critical for v in segment]
        theirs = [robot.length, robot.speed] + [v for segment in robot.critical for v in segment]
        out += [("copy", abs(_q(a) - _q(b))) for a, b in zip(ours, theirs)]
        points = [(_q(t), _q(x)) for t, x in policy.breakpoints]
        bad = _policy_violations(_q(robot.length), _q(robot.speed), points)
        out += bad
        if bad:
            invalid.add(robot.name)  # its violation is counted with its size; no stays follow
            continue
        finish[robot.name] = next(t for t, x in points if x >= _q(robot.length))
        for k, (s, f) in enumerate(robot.critical):
            s, f = _q(s), _q(f)
            stays.append((robot.name, _enter(points, s + _slack(s)), _leave(points, f - _slack(f))))
            needs.append((robot.need(k).operators, robot.skills_for(k)))
            for margin in margins:
                # The margin's padding, cut at the robot's leaving its start and at its goal.
                pad = _q(margin.seconds) + _q(margin.fraction) * (f - s) / _q(robot.speed)
                start, end = stays[-1][1], stays[-1][2]
                if end > start and pad > 0:
                    padded.append((robot.name, max(_enter(points, Fraction(0)), start - pad), min(finish[robot.name], end + pad)))

    # Capacity: the total time during which the robots strictly inside need more than p operators.
    moments = sorted({t for _, a, b in stays for t in (a, b)})
    over = Fraction(0)
    for a, b in zip(moments, moments[1:]):
        inside = sum(count for (_, s, f), (count, _) in zip(stays, needs) if s <= a and b <= f)
        if inside > problem.operators:
            over += b - a
    if over > 0:
        out.append(("capacity", over))

    # Attention: each stay of positive length inside one entry of its robot.
    entries = [(a.operator, a.robot, _q(a.start), _q(a.end)) for a in plan.attention]
    first_cover = set()
    for (name, s, f), (count, skills) in zip(stays, needs):
        if f <= s:
            continue
        # Per able operator its best entry for this stay; the count-th best operator decides.
        best_of: dict[int, tuple[Fraction, int]] = {}
        for k, (operator, robot, start, end) in enumerate(entries):
            if robot != name or not 0 <= operator < problem.operators:
                continue
            if team and not skills <= team[operator].skills:
                continue
            candidate = (max(start - s, f - end, Fraction(0)), k)
            if operator not in best_of or candidate < best_of[operator]:
                best_of[operator] = candidate
        ranked = sorted(best_of.values())
        if len(ranked) < count:
            out.append(("unsupervised", f - s if not ranked else CATEGORICAL))
            continue
        worst = ranked[count - 1][0]
        if worst > 0:
            out.append(("unsupervised", worst))
        # The count best entries are this stay's covers, short or not (a short one is counted
        # above by how much): the others of the count are not unused for it.
        first_cover.update(k for d, k in ranked[:count] if d == 0 or count > 1)
    for name, s, f in padded:
        best = min((max(start - s, f - end, Fraction(0)) for _, robot, start, end in entries if robot == name), default=f - s)
        if best > 0:
            out.append(("unsupervised margin", best))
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


def scale_of(plan: Plan) -> float:
    """The largest magnitude in the plan: the checker's relative tolerance applies to it."""
    numbers = [abs(v) for p in plan.policies for point in p.breakpoints for v in point]
    numbers += [abs(v) for a in plan.attention for v in (a.start, a.end)]
    numbers += [abs(plan.makespan), abs(plan.lower_bound)] + [r.length for r in plan.robots]
    return max(numbers, default=0.0)
