"""A brute-force reference scheduler for tiny instances, written independently of attnplan.

Serial schedule generation over every order of the stays and every operator choice: each
stay starts as early as its robot and its operator allow. Some order and assignment
reproduces an optimal schedule (place stays in the optimal schedule's start order), so the
minimum over all of them is the optimum.
"""

from __future__ import annotations

import itertools


def _jobs(robots):
    """[(robot, index, duration, approach)] and tails, from (length, speed, segments) triples."""
    jobs, tails = [], []
    for r, (length, speed, segments) in enumerate(robots):
        end = 0.0
        for j, (s, f) in enumerate(segments):
            jobs.append((r, j, (f - s) / speed, (s - end) / speed))
            end = f
        tails.append((length - end) / speed)
    return jobs, tails


def _keeps_chains(order, jobs) -> bool:
    """True when every robot's stays appear in their own order."""
    following = {}
    for k in order:
        robot, index = jobs[k][0], jobs[k][1]
        if following.get(robot, 0) != index:
            return False
        following[robot] = index + 1
    return True


def brute_force_makespan(robots, operators: int, switch_time: float = 0.0) -> float:
    """Optimal makespan of robots given as (length, speed, [(s, f), ...]) with merged segments."""
    jobs, tails = _jobs(robots)
    if not jobs:
        return max(t for t in tails)
    if operators == 0:
        raise ValueError("infeasible")
    best = float("inf")
    for order in itertools.permutations(range(len(jobs))):
        if not _keeps_chains(order, jobs):
            continue
        for choice in itertools.product(range(operators), repeat=len(jobs)):
            placed = [[] for _ in range(operators)]  # per operator: (robot, start, end)
            robot_free = {}
            finish = {}
            for k in order:
                r, j, d, a = jobs[k]
                release = robot_free.get(r, 0.0) + a
                op = choice[k]

                def fits(t):
                    for r2, s2, e2 in placed[op]:
                        g = 0.0 if r2 == r else switch_time
                        if not (t + d + g <= s2 + 1e-12 or t >= e2 + g - 1e-12):
                            return False
                    return True

                candidates = sorted({release} | {e2 + (0.0 if r2 == r else switch_time) for r2, _, e2 in placed[op]})
                start = next(t for t in candidates if t >= release - 1e-12 and fits(t))
                placed[op].append((r, start, start + d))
                robot_free[r] = start + d
                finish[r] = start + d
            makespan = max(finish.get(r, 0.0) + tails[r] if r in finish else tails[r] for r in range(len(robots)))
            best = min(best, makespan)
    return best


def brute_force_team_makespan(robots, team, switch_time: float = 0.0) -> float:
    """Optimal makespan with named operators.

    ``robots``: (length, speed, [(s, f), ...], [(skills, count), ...]) with one need per
    segment; ``team``: [(skills, windows or None)], windows [(a, b), ...]. Every order of the
    stays and every choice of ``count`` able operators per stay; each stay starts at the first
    moment its robot and all its operators allow (free, switched, on shift for the whole stay).
    """
    chains = []
    for length, speed, segments, _ in robots:
        ends = [0.0] + [f for _, f in segments]
        chains.append(([(s - ends[j]) / speed for j, (s, _) in enumerate(segments)], [(f - s) / speed for s, f in segments], (length - ends[-1]) / speed))
    return _team_makespan(chains, [need for *_, wanted in robots for need in wanted], team, switch_time)


def brute_force_choice_makespan(robots, team, switch_time: float = 0.0) -> float:
    """Optimal makespan when each robot chooses one of several ways to drive.

    ``robots``: per robot a list of alternatives, each (approaches, durations, tail, needs):
    stay j starts at least ``approaches[j]`` after the robot is free (from the start, or
    from the end of stay j - 1) and lasts ``durations[j]``; ``tail`` after the last; needs
    per stay (skills, count). ``team`` as in :func:`brute_force_team_makespan`. Every choice
    of alternatives, then every order and operator choice as there.
    """
    best = float("inf")
    for choice in itertools.product(*robots):
        best = min(best, _team_makespan([(a, d, t) for a, d, t, _ in choice], [n for *_, needs in choice for n in needs], team, switch_time))
    return best


def _team_makespan(chains, needs, team, switch_time: float) -> float:
    """The team brute force over explicit chains (approaches, durations, tail)."""
    jobs, tails = [], []
    for r, (approaches, durations, tail) in enumerate(chains):
        for j, (a, d) in enumerate(zip(approaches, durations)):
            jobs.append((r, j, d, a))
        tails.append(tail)
    shifts = [list(windows) if windows is not None else [(0.0, float("inf"))] for _, windows in team]
    options = [list(itertools.combinations([o for o, (has, _) in enumerate(team) if set(skills) <= set(has)], count)) for skills, count in needs]
    best = float("inf")
    for order in itertools.permutations(range(len(jobs))):
        if not _keeps_chains(order, jobs):
            continue
        for picked in itertools.product(*options):
            placed = [[] for _ in team]
            free, ok = {}, True
            for k in order:
                r, _, d, a = jobs[k]
                t0 = free.get(r, 0.0) + a
                chosen = picked[k]

                def fits(t, chosen=chosen, r=r, d=d):
                    for op in chosen:
                        if not any(w0 <= t + 1e-12 and t + d <= w1 + 1e-12 for w0, w1 in shifts[op]):
                            return False
                        for r2, s2, e2 in placed[op]:
                            g = 0.0 if r2 == r else switch_time
                            if not (t + d + g <= s2 + 1e-12 or t >= e2 + g - 1e-12):
                                return False
                    return True

                candidates = sorted({t0, *(e + (0.0 if r2 == r else switch_time) for op in chosen for r2, _, e in placed[op]), *(w0 for op in chosen for w0, _ in shifts[op])})
                start = next((max(t, t0) for t in candidates if t >= t0 - 1e-12 and fits(max(t, t0))), None)
                if start is None:
                    ok = False
                    break
                for op in chosen:
                    placed[op].append((r, start, start + d))
                free[r] = start + d
            if ok:
                best = min(best, max(free.get(r, 0.0) + tails[r] if r in free else tails[r] for r in range(len(chains))))
    return best
