"""Supervision margins and robust plans: every solver, checked on the real problem, and the
robust plan's stated coverage re-measured here by an independent Monte Carlo."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from reference import brute_force_makespan

from attnplan.check import check_plan
from attnplan.cli import main
from attnplan.execution.robot import FaultModel
from attnplan.execution.simulate import simulate
from attnplan.io import load_plan, load_problem
from attnplan.model import Margin, Problem, Robot, Robustness
from attnplan.noise import DriveNoise
from attnplan.planning.planner import solve
from attnplan.planning.replan import replan
from attnplan.planning.robust import expand_segments
from attnplan.planning.shared_map import replan_with_bodies
from attnplan.instances import random_scenario

FIGURE4 = Path(__file__).resolve().parents[2] / "examples" / "figure4.yaml"
TWO = Problem(1, (Robot("a", 12.0, 1.0, ((2.0, 5.0),)), Robot("b", 12.0, 1.0, ((3.0, 6.0), (8.0, 9.0)))))


def test_expanding_pads_at_full_speed_and_merges():
    robot = Robot("a", 20.0, 2.0, ((1.0, 3.0), (6.0, 8.0), (17.0, 19.0)))
    # 1 s at speed 2 is 2 length units each side: [0, 5] and [4, 10] merge, [15, 20] is cut at the goal.
    assert expand_segments(robot, Margin(1.0)) == ((0.0, 10.0), (15.0, 20.0))
    assert expand_segments(robot, Margin(0.0, 0.5)) == ((0.0, 4.0), (5.0, 9.0), (16.0, 20.0))


@pytest.mark.parametrize("solver", ["greedy", "exact", "rrt", "lattice"])
def test_every_solver_keeps_the_margin(solver):
    margin = Margin(1.0)
    options = {"samples": 3000, "seed": 1} if solver == "rrt" else {"time_limit": 3.0}
    plan = solve(TWO, solver, margin=margin, **options)
    assert plan.margin == margin
    assert check_plan(TWO, plan) == []
    nominal = solve(TWO, "exact")
    # Without its margin the nominal plan hands the operator over with no slack at all.
    assert check_plan(TWO, nominal, margin=margin) != []
    assert plan.makespan >= nominal.makespan


def test_exact_with_a_margin_is_optimal_for_the_expanded_problem():
    problem = load_problem(FIGURE4)
    for margin in (Margin(1.0), Margin(0.0, 0.5)):
        plan = solve(problem, "exact", margin=margin, time_limit=5)
        wide = [(r.length, r.speed, list(expand_segments(r, margin))) for r in problem.robots]
        assert plan.status == "optimal"
        assert plan.makespan == pytest.approx(brute_force_makespan(wide, problem.operators))
        assert check_plan(problem, plan) == []


def test_the_checker_measures_the_margin_from_the_real_stays():
    plan = solve(TWO, "exact", margin=Margin(1.0))
    assert check_plan(TWO, plan, margin=Margin(1.0)) == []
    assert check_plan(TWO, plan, margin=Margin(0.0)) == []
    # One more second than the plan keeps is found, with the stay named.
    found = [str(v) for v in check_plan(TWO, plan, margin=Margin(2.5))]
    assert found and all("with margin 2.5 s" in v for v in found)
    # Shortening one attention entry by a little more than the tolerance is caught.
    first = plan.attention[0]
    short = replace(plan, attention=(replace(first, start=first.start + 1e-6),) + plan.attention[1:])
    if first.start > 0:
        assert any("supervised by no operator" in str(v) for v in check_plan(TWO, short))


def test_padding_stops_at_the_start_and_the_goal():
    # A segment at the very start and one at the very end: nothing to pad before or after.
    problem = Problem(1, (Robot("a", 6.0, 1.0, ((0.0, 2.0), (5.0, 6.0))), Robot("b", 6.0, 1.0, ((1.0, 3.0),))))
    plan = solve(problem, "exact", margin=Margin(2.0))
    assert check_plan(problem, plan) == []


@pytest.mark.slow
def test_workspace_modes_keep_the_margin():
    margin = Margin(0.5)
    scenario = random_scenario(4, 1, rng=np.random.default_rng(3), width=16, height=16, collisions=False)
    for mode in ("none", "joint", "paper"):
        plan = replan(scenario, mode, time_limit=2.0, samples=2000, solver_options={"margin": margin})
        assert plan.margin == margin
        assert check_plan(scenario, plan) == []
    bodies = random_scenario(4, 1, rng=np.random.default_rng(4), width=16, height=16, collisions=True)
    plan = replan_with_bodies(bodies, "joint", radius=bodies.robot_radius, time_limit=4.0, margin=margin)
    assert plan.margin == margin and check_plan(bodies, plan) == []


def _hold_to_plan_coverage(problem: Problem, plan, sigma: float, runs: int, seed: int) -> float:
    """Independently of attnplan.planning.robust: unit steps with lognormal speed factors (and
    the controller's 0.02 s per step); a
    robot holds before each segment until the plan has it enter, then enters when it gets
    there (no arbiter). The share of runs in which never more than p robots are inside."""
    rng = np.random.default_rng(seed)
    spans = []
    for robot, policy in zip(problem.robots, plan.policies):
        clock, position = np.zeros(runs), 0.0
        for s, f in robot.critical:
            for a, b in ((position, s), (s, f)):
                steps = int(math.ceil(b - a - 1e-9))
                if steps:
                    factors = np.exp(sigma * rng.standard_normal((runs, steps)))
                    lengths = np.full(steps, 1.0)
                    lengths[-1] = (b - a) - (steps - 1)
                    # Each step also takes the controller's round trip, 0.02 s.
                    clock = clock + (lengths / robot.speed / factors).sum(axis=1) + 0.02 * steps
                if a == position:  # at the segment's start: hold until the planned entry
                    clock = np.maximum(clock, policy.departure(s))
                    enter = clock
            spans.append((enter, clock))
            position = f
    ok = np.ones(runs, dtype=bool)
    for k, (enter, _) in enumerate(spans):
        inside = sum(((e <= enter) & (enter < x)).astype(int) for j, (e, x) in enumerate(spans) if j != k)
        ok &= inside < problem.operators
    return float(ok.mean())


def test_a_robust_plan_holds_as_often_as_it_says():
    problem = load_problem(FIGURE4)
    noise = Robustness(DriveNoise(0.2), quantile=0.9, scenarios=500, seed=2)
    plan = solve(problem, "greedy", robust=noise, time_limit=2)
    assert check_plan(problem, plan) == []
    stated = plan.stats["robust"]
    measured = _hold_to_plan_coverage(problem, plan, 0.2, 4000, seed=9)
    nominal = solve(problem, "exact")
    # Binomial noise of 4000 runs is about 0.005; the plan is tested on fresh scenarios too.
    assert measured >= 0.9 - 0.03 and abs(measured - stated["coverage"]) < 0.05
    assert _hold_to_plan_coverage(problem, nominal, 0.2, 4000, seed=9) < 0.2  # the nominal plan has no slack
    assert nominal.makespan < stated["nominal_makespan"] <= plan.makespan + 1e-9
    # No noise: nothing to reserve, the nominal optimum.
    calm = solve(problem, "exact", robust=Robustness(DriveNoise(0.0), step_overhead=0.0), time_limit=5)
    assert calm.makespan == pytest.approx(nominal.makespan) and calm.stats["robust"]["coverage"] == 1.0


@pytest.mark.slow
def test_robust_plans_execute_and_re_plan_robustly():
    problem = load_problem(FIGURE4)
    plan = solve(problem, "greedy", robust=Robustness(DriveNoise(0.2), quantile=0.9, scenarios=300), time_limit=1)
    report = simulate(plan, 6, FaultModel(speed_noise=0.2, stall_prob=0.05), seed=3)
    summary = report.summary()
    assert summary["completed"] == 6 and summary["violations"] == 0 and max(summary["max_supervised"]) <= 1


def test_the_command_line_plans_and_checks_margins_and_robust_plans(tmp_path, capsys):
    out = tmp_path / "m.json"
    assert main(["solve", str(FIGURE4), "--margin", "10%", "-o", str(out), "-q"]) == 0
    assert load_plan(out).margin == Margin(0.0, 0.1)
    assert main(["check", str(FIGURE4), str(out)]) == 0
    nominal = tmp_path / "n.json"
    assert main(["solve", str(FIGURE4), "-o", str(nominal), "-q"]) == 0
    assert main(["check", str(FIGURE4), str(nominal), "--margin", "1s"]) == 1
    assert "with margin 1 s" in capsys.readouterr().out
    robust = tmp_path / "r.json"
    assert main(["solve", str(FIGURE4), "--robust", "--speed-noise", "0.2", "--scenarios", "200", "--solver", "greedy", "-o", str(robust)]) == 0
    assert "stays hold without re-planning" in capsys.readouterr().out
    assert main(["check", str(FIGURE4), str(robust)]) == 0


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--margin", "x"], "not seconds"),
        (["--margin", "-1"], "must be 0 or"),
        (["--margin", "5000%"], "between 0% and"),
        (["--quantile", "0.9"], "--quantile applies with --robust only"),
        (["--robust"], "--robust needs --speed-noise"),
        (["--robust", "--speed-noise", "0.2", "--quantile", "1"], "in [0.5, 1)"),
    ],
)
def test_bad_reserve_flags_are_one_line_errors(argv, message, capsys):
    try:
        code = main(["solve", str(FIGURE4), *argv])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


CHECKS = """
operators: 1
robots:
  - name: a
    length: 20
    critical:
      - {segment: [2, 6], supervision: {extra: [1, 3]}}
      - [10, 12]
  - name: b
    length: 18
    critical:
      - {segment: [3, 7], supervision: {dist: lognormal, mean: 2, sd: 1}}
"""


def _time_equivalent(robot: Robot) -> tuple[float, float, list[tuple[float, float]]]:
    """The robot as (length, speed, segments) in seconds, each check lengthening its segment."""
    shift, segments = 0.0, []
    for s, f in robot.critical:
        s_t = s / robot.speed + shift
        shift += robot.check_time((s, f))
        segments.append((s_t, f / robot.speed + shift))
    return robot.length / robot.speed + shift, 1.0, segments


@pytest.mark.slow
def test_supervision_times_are_reserved_checked_and_drawn(tmp_path):
    path = tmp_path / "checks.yaml"
    path.write_text(CHECKS)
    problem = load_problem(path)
    a, b = problem.robots
    assert a.checks[0].position == 6.0 and a.checks[0].supervision.reserve == 3.0
    # The lognormal's 95% quantile: exp(mu + 1.645 sigma) for mean 2, sd 1.
    sigma = math.sqrt(math.log(1 + 0.25))
    assert b.check_time((3.0, 7.0)) == pytest.approx(math.exp(math.log(2) - sigma**2 / 2 + 1.6448536269514722 * sigma))
    plan = solve(problem, "exact")
    # Optimal for the model on its clock; a checked robot keeps its operator until it has
    # clearly left the check (nanoseconds), which the proven bound leaves out.
    assert plan.stats["model_status"] == "optimal" and check_plan(problem, plan) == []
    assert plan.makespan == pytest.approx(brute_force_makespan([_time_equivalent(r) for r in problem.robots], 1))
    assert plan.makespan - plan.lower_bound < 1e-5
    # Leaving before the check is done, or dropping the operator before, is caught.
    early = list(plan.policies[0].breakpoints)
    k = next(i for i, (t, x) in enumerate(early) if x == 6.0 and i + 1 < len(early) and early[i + 1][1] == 6.0)
    hurried = [(t - (0.5 if i > k else 0.0), x) for i, (t, x) in enumerate(early)]
    bad = replace(plan, policies=(type(plan.policies[0])(tuple(hurried)),) + plan.policies[1:])
    assert any(v.kind == "check" for v in check_plan(problem, bad))
    first = min((x for x in plan.attention if x.robot == "a"), key=lambda x: x.start)
    cut = replace(plan, attention=tuple(replace(x, end=x.end - 0.5) if x == first else x for x in plan.attention))
    assert any("supervised by no operator" in str(v) for v in check_plan(problem, cut))
    # The plan file keeps the checks; the simulator draws them; RRT* refuses them.
    out = tmp_path / "plan.json"
    assert main(["solve", str(path), "-o", str(out), "-q"]) == 0
    assert load_plan(out).robots[0].checks == a.checks
    report = simulate(load_plan(out), 12, FaultModel(speed_noise=0.1), seed=4).summary()
    assert report["completed"] == 12 and report["violations"] == 0
    spans = simulate(load_plan(out), 12, FaultModel(), seed=4).makespans
    assert max(spans) - min(spans) > 0.1  # the checks' times differ from run to run
    with pytest.raises(Exception, match="does not plan supervision times"):
        solve(problem, "rrt")
    for margin_or_robust in ({"margin": Margin(1.0)}, {"robust": Robustness(DriveNoise(0.2), scenarios=200)}):
        assert check_plan(problem, solve(problem, "greedy", **margin_or_robust)) == []


@pytest.mark.parametrize(
    "segment, message",
    [
        ("{segment: [2, 20], supervision: {extra: [1, 3]}}", "must end before the goal"),
        ("{segment: [2, 6], supervision: {extra: [3, 1]}}", "lo 3 is above hi 1"),
        ("{segment: [2, 6], supervision: {dist: normal, mean: 1, sd: 1}}", "must be {extra"),
        ("{segment: [2, 6], supervision: {extra: [1, 3], mean: 2}}", "not both"),
        ("{segment: [2, 6], supervison: {extra: [1, 3]}}", "unknown key 'supervison'"),
    ],
)
def test_bad_supervision_is_a_one_line_error(tmp_path, segment, message, capsys):
    path = tmp_path / "p.yaml"
    path.write_text(f"operators: 1\nrobots:\n  - name: a\n    length: 20\n    critical:\n      - {segment}\n")
    assert main(["solve", str(path), "-q"]) == 2
    err = capsys.readouterr().err
    assert message in err and "robots[0] (a): critical[0]" in err and "Traceback" not in err


@pytest.mark.slow
def test_under_the_noise_it_is_made_for_the_robust_plan_needs_no_arbiter():
    problem = load_problem(FIGURE4)
    nominal = solve(problem, "exact")
    robust = solve(problem, "exact", robust=Robustness(DriveNoise(0.2), quantile=0.95), time_limit=5)
    faults = FaultModel(speed_noise=0.2)
    held = {name: simulate(plan, 12, faults, seed=5).summary() for name, plan in (("nominal", nominal), ("robust", robust))}
    assert held["nominal"]["held_runs"] == 12  # every run, someone waits for the operator
    assert held["robust"]["held_runs"] <= 3 and held["robust"]["replans"] <= 2
