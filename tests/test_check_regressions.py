"""The checker's second adversarial round (issue 26): each hole found by altering valid plans
is a case here, and a property test keeps real (accelerating, braking) motion of robots with
bodies from slipping through the collision test again."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rational_check import collision_sizes, violation_sizes

from attnplan.check import check_collisions, check_plan, min_separation
from attnplan.errors import InputError
from attnplan.io import load_plan, load_problem, write_plan
from attnplan.model import Attention, Check, Distribution, Margin, Operator, Plan, Policy, Problem, Robot
from attnplan.planning.planner import solve

R = math.sqrt(2) / 4  # 2r = 0.7071
EXAMPLES = "examples"


def body(name: str, path: list, speed: float = 1.0, **more) -> Robot:
    length = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(path, path[1:]))
    return Robot(name, length, speed, (), tuple(path), **more)


def messages(robots, policies, radius=R) -> list[str]:
    return [v.message for v in check_collisions(robots, policies, radius)]


# --- Robots with bodies follow their real motion, not the chords of their breakpoints. ---

def test_a_robot_braking_over_one_piece_meets_the_robot_ahead_that_its_chord_keeps_away():
    # a brakes from 1 to 0 over 4 s (s = t - t^2/8); b ahead at 0.5 per second. The chord
    # (s = t/2) keeps them 1 apart; in truth they come to 0.5 at t = 2.
    a, b = body("a", [(0, 0), (1, 0), (2, 0)]), body("b", [(1, 0), (2, 0), (3, 0)])
    pa, pb = Policy(((0.0, 0.0), (4.0, 2.0)), (1.0, 0.0)), Policy(((0.0, 0.0), (4.0, 2.0)))
    found = messages([a, b], [pa, pb])
    assert len(found) == 1 and "centres 0.5 apart" in found[0], found
    distance, when, *_ = min_separation([a, b], [pa, pb])
    assert distance == pytest.approx(0.5, abs=1e-12) and when == pytest.approx(2.0, abs=1e-6)


def test_a_robot_speeding_up_meets_a_crossing_robot_that_its_chord_misses():
    # a speeds up from 0 to 1 over 4 s (s = t^2/8); b crosses its row at x = 0 at t = 2,
    # where a truly is 0.5 away (the chord is 1 away then and never closer than 0.894).
    a = body("a", [(0, 0), (1, 0), (2, 0)])
    b = body("b", [(0, -2), (0, -1), (0, 0), (0, 1), (0, 2)])
    pa, pb = Policy(((0.0, 0.0), (4.0, 2.0)), (0.0, 1.0)), Policy(((0.0, 0.0), (4.0, 4.0)))
    found = messages([a, b], [pa, pb])
    assert len(found) == 1, found
    # The first contact: |(t^2/8, 0) - (0, t - 2)| = 2r, solved apart by bisection.
    lo, hi = 0.0, 2.0
    for _ in range(80):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if math.hypot(mid * mid / 8, mid - 2) >= 2 * R else (lo, mid)
    assert f"collide at t={lo:.6g}" in found[0], found


def test_a_braking_robot_that_truly_stays_clear_is_accepted_though_its_chord_comes_close():
    # The mirror case: b crosses at x = 0.5 at t = 2; the chord passes 0.447 from it, the
    # real (braking) motion no closer than 0.874.
    a = body("a", [(0, 0), (1, 0), (2, 0)])
    b = body("b", [(0.5, 2), (0.5, 1), (0.5, 0), (0.5, -1), (0.5, -2)])
    pa, pb = Policy(((0.0, 0.0), (4.0, 2.0)), (1.0, 0.0)), Policy(((0.0, 0.0), (4.0, 4.0)))
    assert messages([a, b], [pa, pb]) == []
    t = np.linspace(0, 4, 400_001)
    dense = float(np.hypot(t - t * t / 8 - 0.5, 2 - t).min())
    assert min_separation([a, b], [pa, pb])[0] == pytest.approx(dense, abs=1e-9)


def test_a_wait_then_an_accelerating_crossing_reports_the_true_closest_approach():
    # b waits 1.5 s, then speeds up from 0 to 1 over 2 s and cruises across a's column.
    a = body("a", [(1, -1), (1, 0), (1, 1)])
    b = body("b", [(0, 0), (1, 0), (2, 0), (3, 0)])
    pa = Policy(((0.0, 0.0), (4.0, 2.0)))  # a at 0.5 per second
    pb = Policy(((0.0, 0.0), (1.5, 0.0), (3.5, 1.0), (5.5, 3.0)), (0.0, 0.0, 1.0, 1.0))
    t = np.linspace(0, 6, 60_001)
    arc = np.array([pb.position(x) for x in t])
    dense = float(np.hypot(arc - 1, -1 + np.minimum(t / 2, 2)).min())
    closest, *_ = min_separation([a, b], [pa, pb], reach=2.0)
    assert dense - 1e-4 * 1.5 <= closest <= dense + 1e-9  # sampled every 1e-4 s, speeds at most 1 and 0.5
    verdict = messages([a, b], [pa, pb])
    assert bool(verdict) == (closest < 2 * R)


def test_the_rational_re_check_finds_the_same_closest_approaches_by_its_own_quartics():
    """tests/support/rational_check.py measures bodies apart from the checker (rationals, the quartic
    of the squared distance per common piece): the braking robot comes 0.5 from the one ahead
    (2r - 0.5 too close), the mirror case stays clear, a diagonal pass just touches (allowed)."""
    a, b = body("a", [(0, 0), (1, 0), (2, 0)]), body("b", [(1, 0), (2, 0), (3, 0)])
    pa, pb = Policy(((0.0, 0.0), (4.0, 2.0)), (1.0, 0.0)), Policy(((0.0, 0.0), (4.0, 2.0)))
    (kind, size), = collision_sizes([a, b], [pa, pb], R)
    assert kind == "collision" and float(size) == pytest.approx(2 * R - 0.5, abs=1e-15)
    b = body("b", [(0.5, 2), (0.5, 1), (0.5, 0), (0.5, -1), (0.5, -2)])
    assert collision_sizes([a, b], [pa, Policy(((0.0, 0.0), (4.0, 4.0)))], R) == []
    # A diagonal move past a robot standing in the neighbouring cell: closest exactly 2r.
    mover, standing = body("m", [(0, 0), (1, 1)]), body("s", [(1, 0)])
    found = collision_sizes([mover, standing], [Policy(((0.0, 0.0), (2.0, math.sqrt(2)))), Policy(((0.0, 0.0),))], R)
    assert all(float(size) <= 1e-15 for _, size in found), found


def test_a_plan_with_speeds_and_bodies_goes_through_check_plan():
    a, b = body("a", [(0, 0), (1, 0), (2, 0)]), body("b", [(1, 0), (2, 0), (3, 0)])
    problem = Problem(1, (a, b), robot_radius=R)
    braking = Policy(((0.0, 0.0), (4.0, 2.0)), (1.0, 0.0))
    ahead = Policy(((0.0, 0.0), (4.0, 2.0)), (0.5, 0.5))
    plan = Plan(1, 0.0, (a, b), (braking, ahead), (), 4.0, 2.0, "feasible", "hand", robot_radius=R)
    found = [v for v in check_plan(problem, plan) if v.kind == "collision"]
    assert len(found) == 1 and "0.5 apart" in found[0].message


def _centre(path: np.ndarray, arcs: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Centre positions at arc lengths s by plain interpolation along the path (written apart)."""
    if len(path) == 1:
        return np.repeat(path, len(s), axis=0)
    return np.stack([np.interp(s, arcs, path[:, 0]), np.interp(s, arcs, path[:, 1])], axis=1)


def _random_profile(rng: np.random.Generator, length: float, speed: float) -> Policy:
    """A velocity-continuous profile to ``length``: random pieces of constant acceleration
    (speeding up, braking, coasting, standing), ending at rest."""
    times, places, speeds = [0.0], [0.0], [0.0]
    while length - places[-1] > 1e-9:
        v, left = speeds[-1], length - places[-1]
        kind = rng.choice(["stand", "change", "change", "change"]) if v == 0 else rng.choice(["change", "brake", "coast"])
        span = float(rng.uniform(0.3, 3.0))
        target = 0.0 if kind in ("stand", "brake") else v if kind == "coast" else float(rng.uniform(0.05, speed))
        covered = (v + target) / 2 * span
        if covered >= left:  # the last piece: brake to rest exactly at the goal
            if v == 0:
                target, span = 0.0, 0.0
                times += [times[-1] + 2 * left / speed, times[-1] + 4 * left / speed]
                places += [places[-1] + left / 2, length]
                speeds += [speed / 2, 0.0]  # up to speed/2 and down again, covering left
                break
            span = 2 * left / v
            times.append(times[-1] + span)
            places.append(length)
            speeds.append(0.0)
            break
        times.append(times[-1] + span)
        places.append(places[-1] + covered)
        speeds.append(target)
    return Policy(tuple(zip(times, places)), tuple(speeds))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**31 - 1))
def test_braking_and_accelerating_pieces_on_a_shared_map_are_judged_by_their_true_distance(seed):
    """Two robots on a 5x5 map with random velocity-continuous profiles: the collision test
    agrees with the densely sampled true motion (sampled every dt, off by at most the
    two speeds times dt / 2) whenever the sampled distance is clear of 2r."""
    rng = np.random.default_rng(seed)
    robots, policies, where = [], [], []
    dt = 2e-3
    for name in ("a", "b"):
        path = [tuple(int(v) for v in rng.integers(0, 5, 2))]
        for _ in range(int(rng.integers(1, 6))):
            x, y = path[-1]
            moves = [(x + dx, y + dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if (dx or dy) and 0 <= x + dx < 5 and 0 <= y + dy < 5]
            path.append(moves[int(rng.integers(len(moves)))])
        r = body(name, path)
        robots.append(r)
        policies.append(_random_profile(rng, r.length, r.speed))
    horizon = max(p.breakpoints[-1][0] for p in policies) + 1.0
    times = np.arange(0.0, horizon, dt)
    for r, p in zip(robots, policies):
        cells = np.array(r.path, float)
        arcs = np.r_[0.0, np.cumsum(np.hypot(*np.diff(cells, axis=0).T))] if len(cells) > 1 else np.zeros(1)
        s = np.array([p.position(t) for t in times])
        where.append(_centre(cells, arcs, s))
    sampled = float(np.hypot(*(where[0] - where[1]).T).min())
    drift = (robots[0].speed + robots[1].speed) * dt / 2
    closest = min_separation(robots, policies, reach=10.0)
    assert closest is not None and sampled - drift - 1e-9 <= closest[0] <= sampled + 1e-9
    found = messages(robots, policies)
    if sampled < 2 * R - 1e-9:
        assert found, (seed, sampled)
    elif sampled - drift > 2 * R + 1e-9:
        assert not found, (seed, sampled, found)


# --- One tolerance rule for every comparison. ---

def _one(robot: Robot, points, attention, makespan: float, **more) -> tuple[Problem, Plan]:
    problem = Problem(1, (robot,), **{k: v for k, v in more.items() if k in ("team", "switch_time")})
    plan = Plan(1, problem.switch_time, (robot,), (Policy(tuple(points)),), tuple(attention), makespan, 0.0, "feasible", "hand",
                team=problem.team)
    return problem, plan


@pytest.mark.parametrize("offset, valid", [(1e-12, True), (-1e-12, True), (1e-6, False)])
def test_a_wait_a_hair_inside_a_segment_start_is_a_wait_at_the_start(offset, valid):
    robot = Robot("a", 10.0, 1.0, ((2.0, 4.0),))
    s = 2.0 + offset
    points = [(0.0, 0.0), (s, s), (s + 5, s), (9.0, 4.0), (15.0, 10.0)]
    problem, plan = _one(robot, points, [Attention(0, "a", s + 5, 9.0)], 15.0)
    found = check_plan(problem, plan)
    assert (found == []) == valid, found
    assert (violation_sizes(problem, plan) == []) == valid


def test_a_robot_standing_a_millionth_past_its_check_far_out_stands_at_it():
    x = 1e6
    robot = Robot("a", 2e6, 1.0, ((5e5, x),), checks=(Check(x, Distribution("uniform", 0.0, 5.0)),))
    here = x + 1e-6  # relative 1e-12
    points = [(0.0, 0.0), (here, here), (here + 5.0, here), (2e6 + 5.0, 2e6)]
    problem, plan = _one(robot, points, [Attention(0, "a", 5e5, here + 5.0)], 2e6 + 5.0)
    assert check_plan(problem, plan) == []
    short = [(0.0, 0.0), (here, here), (here + 4.0, here), (2e6 + 4.0, 2e6)]
    problem, plan = _one(robot, short, [Attention(0, "a", 5e5, here + 4.0)], 2e6 + 4.0)
    assert [v.kind for v in check_plan(problem, plan)] == ["check"]


@pytest.fixture(scope="module")
def accel_plan():
    problem = load_problem(f"{EXAMPLES}/figure4-accel.yaml")
    return problem, solve(problem, "greedy", time_limit=2.0)


@pytest.fixture(scope="module")
def team_plan():
    problem = load_problem(f"{EXAMPLES}/team12.yaml")
    return problem, solve(problem, "greedy", time_limit=2.0)


@pytest.mark.parametrize("change, valid", [(1e-12, True), (1e-3, False)])
def test_the_plans_copies_of_numbers_agree_under_the_same_rule(accel_plan, team_plan, change, valid):
    problem, plan = accel_plan
    robots = (replace(plan.robots[0], acceleration=plan.robots[0].acceleration + change),) + plan.robots[1:]
    assert (check_plan(problem, replace(plan, robots=robots)) == []) == valid

    problem, plan = team_plan
    k = next(k for k, person in enumerate(plan.team) if person.available)
    person = plan.team[k]
    (a, b), *rest = person.available
    moved = replace(person, available=((a, b + change), *rest))
    assert (check_plan(problem, replace(plan, team=plan.team[:k] + (moved,) + plan.team[k + 1:])) == []) == valid

    checked = Robot("a", 10.0, 1.0, ((2.0, 4.0),), checks=(Check(4.0, Distribution("uniform", 0.0, 6.0)),))
    problem, plan = _one(checked, [(0, 0), (4, 4), (10, 4), (16, 10)], [Attention(0, "a", 2.0, 10.0)], 16.0)
    copy = replace(checked, checks=(Check(4.0, Distribution("uniform", 0.0, 6.0 + change)),))
    assert (check_plan(problem, replace(plan, robots=(copy,))) == []) == valid

    a, b = body("a", [(0, 0), (1, 0)]), body("b", [(3, 3), (4, 3)])
    bodies = Problem(1, (a, b), robot_radius=R)
    apart = Plan(1, 0.0, (a, b), (Policy(((0, 0), (1, 1))), Policy(((0, 0), (1, 1)))), (), 1.0, 1.0, "feasible", "hand", robot_radius=R + change)
    assert (check_plan(bodies, apart) == []) == valid


def test_a_team_is_a_set_of_named_people_and_messages_name_who_watches(team_plan):
    problem, plan = team_plan
    order = list(reversed(range(len(plan.team))))
    position = {old: new for new, old in enumerate(order)}
    listed = replace(plan, team=tuple(plan.team[k] for k in order), attention=tuple(replace(a, operator=position[a.operator]) for a in plan.attention))
    assert check_plan(problem, plan) == [] and check_plan(problem, listed) == []
    # An entry made to overlap another of its operator names that operator, as the plan does.
    first = listed.attention[0]
    clash = next(a for a in listed.attention[1:] if a.operator != first.operator)
    moved = replace(clash, operator=first.operator, start=first.start, end=max(first.end, clash.end))
    broken = replace(listed, attention=listed.attention + (moved,))
    who = listed.team[first.operator].name
    texts = [str(v) for v in check_plan(problem, broken)]
    assert any(f"operator {who}:" in t for t in texts), texts
    others = {p.name for p in listed.team} - {who}
    assert not any(f"operator {name}:" in t for t in texts for name in others), texts


# --- Claims that the plan makes are verified; honest bounds. ---

@pytest.fixture(scope="module")
def figure4():
    return load_problem(f"{EXAMPLES}/figure4.yaml")


def test_check_with_a_margin_adds_it_to_the_plans_own_claim(figure4):
    plan = solve(figure4, "greedy", margin=Margin(0.5), time_limit=2.0)
    assert check_plan(figure4, plan) == []
    claims_more = replace(plan, margin=Margin(1.0))
    assert check_plan(figure4, claims_more)
    assert check_plan(figure4, claims_more, margin=Margin(0.5))  # the claim is still verified
    assert check_plan(figure4, plan, margin=Margin(1.0))  # the option asks more than was kept
    assert check_plan(figure4, plan, margin=Margin(0.25)) == []


def test_a_robust_plan_states_a_bound_on_the_problem_it_names(figure4):
    from attnplan.model import Robustness
    from attnplan.noise import DriveNoise

    exact = solve(figure4, "exact", time_limit=10.0)
    assert exact.status == "optimal" and exact.makespan == pytest.approx(69.0)
    robust = solve(figure4, "greedy", robust=Robustness(DriveNoise(0.2), scenarios=200), time_limit=2.0)
    assert robust.lower_bound <= exact.makespan + 1e-9
    assert robust.status != "optimal" or robust.makespan <= exact.makespan + 1e-9
    assert robust.stats["robust"]["warped_lower_bound"] > exact.makespan  # the warped problem's, kept apart


def test_messages_print_the_digits_that_show_the_violation():
    robot = Robot("a", 10.0, 1.0, ((2.0, 4.0),))
    problem, plan = _one(robot, [(0, 0), (10, 10)], [Attention(0, "a", 2.0, 4.0)], 10.0)
    text = " ".join(str(v) for v in check_plan(problem, replace(plan, lower_bound=10.0000001)))
    assert "10.0000001 exceeds the makespan 10" in text, text
    team = (Operator("d1", available=((0.0, 10.0),)),)
    problem, plan = _one(robot, [(0, 0), (10, 10)], [Attention(0, "a", 2.0, 10.000001)], 10.0, team=team)
    text = " ".join(str(v) for v in check_plan(problem, plan))
    assert "2..10.000001, outside their shifts (0..10)" in text, text
    a, b = body("a", [(0, 0)]), body("b", [(2 * R - 1e-6, 0)])
    text = " ".join(messages([a, b], [Policy(((0.0, 0.0),)), Policy(((0.0, 0.0),))]))
    shown = text.split("centres ")[1].split(" apart")[0]
    assert float(shown) < 2 * R and text.split("2r = ")[1] != shown, text


def test_a_failed_policy_is_reported_once_not_echoed_by_its_attention():
    robot = Robot("a", 10.0, 1.0, ((2.0, 4.0),))
    problem, plan = _one(robot, [(0, 0), (5, 10)], [Attention(0, "a", 1.0, 2.0)], 5.0)  # twice the speed
    found = check_plan(problem, plan)
    assert [v.kind for v in found if v.kind != "bound"] == ["policy"], found


# --- Files: duplicate keys are errors in JSON as in YAML. ---

def test_duplicate_keys_in_json_problem_and_plan_files_are_refused(tmp_path, figure4):
    path = tmp_path / "twice.json"
    path.write_text('{"operators": 1, "operators": 2, "robots": [{"name": "a", "length": 5}]}')
    with pytest.raises(InputError, match="duplicate key 'operators'"):
        load_problem(path)
    plan = solve(figure4, "greedy", time_limit=1.0)
    written = tmp_path / "plan.json"
    write_plan(plan, written)
    text = written.read_text()
    entry = '"robot": "' + plan.attention[0].robot + '"'
    assert entry in text
    (tmp_path / "twice.plan.json").write_text(text.replace(entry, entry + ', "robot": "r3"', 1))
    with pytest.raises(InputError, match="duplicate key 'robot'"):
        load_plan(tmp_path / "twice.plan.json")
    json.loads(text)  # the untouched file is fine


def test_check_cli_refuses_a_duplicate_key_in_one_line(tmp_path, capsys):
    from attnplan.cli import main

    (tmp_path / "p.json").write_text('{"operators": 1, "robots": [{"name": "a", "length": 5, "length": 6}]}')
    (tmp_path / "plan.json").write_text("{}")
    code = main(["check", str(tmp_path / "p.json"), str(tmp_path / "plan.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "duplicate key 'length'" in err[0] and "Traceback" not in err[0]


# --- Realised runs: written in the form that describes them, judged on what they did. ---

def test_a_realised_run_of_robots_with_speeds_is_written_with_speeds_and_judged(accel_plan, tmp_path):
    from attnplan.execution.robot import FaultModel
    from attnplan.execution.simulate import realised_plan, realised_violations, simulate

    problem, plan = accel_plan
    report = simulate(plan, runs=1, faults=FaultModel(), seed=1)
    run = report.runs[0]
    assert run.completed and run.violations == ()
    assert all(p.velocities is not None for p in run.policies)
    trace = tmp_path / "trace.json"
    write_plan(realised_plan(plan, run), trace)
    back = load_plan(trace)
    assert all(p.velocities is not None for p in back.policies)
    # check reads it as the motion it was: no supervision or capacity fault, as simulate said
    assert {v.kind for v in check_plan(problem, back)} <= {"dynamics"}
    # A realised run of such robots whose operator left early is caught (its stays count).
    cut = tuple(replace(a, end=a.start + (a.end - a.start) / 2) for a in run.attention)
    violations, _ = realised_violations(plan, run.policies, cut)
    assert violations
