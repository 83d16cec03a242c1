"""The application layer: one request, one checked plan, whichever caller asks.

The command line (``attnplan solve``) and a sweep's run (``execute_run``) both go through
:func:`attnplan.planning.application.checked_plan`; the same request must give the same plan
on both roads. Exact with one CP-SAT worker on these tiny missions proves optimality long
before its time limit, so the plans are reproducible.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from attnplan.check import check_plan
from attnplan.cli import main
from attnplan.errors import InputError
from attnplan.experiments.sweep import execute_run, expand_runs, sweep_from_data
from attnplan.io import load_problem, plan_from_data, plan_to_data
from attnplan.model import Margin, Scenario
from attnplan.planning.application import PlanRequest, checked_plan, option_conflicts

EXAMPLES = Path(__file__).parents[2] / "examples"
FIGURE4 = EXAMPLES / "figure4.yaml"
CORRIDOR = EXAMPLES / "corridor.yaml"  # a workspace whose robots have bodies (the default)


def without_bodies(folder: Path) -> Path:
    """examples/corridor.yaml with the paper's robots, which may drive through each other."""
    data = yaml.safe_load(CORRIDOR.read_text())
    data["workspace"]["collisions"] = False
    path = folder / "corridor-paper.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def timeless(data: dict) -> dict:
    return {k: v for k, v in data.items() if k != "stats"}


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    return err


CASES = [  # (problem file, solver, replan): a problem, a workspace without bodies, one with bodies
    ("figure4", "exact", "none"),
    ("paper", "exact", "none"),
    ("paper", "exact", "sipp"),
    ("corridor", "exact", "none"),
]


@pytest.mark.parametrize(("which", "solver", "mode"), CASES)
def test_the_same_request_gives_the_same_plan_through_the_cli_and_a_sweep(tmp_path, which, solver, mode):
    path = {"figure4": FIGURE4, "corridor": CORRIDOR, "paper": None}[which] or without_bodies(tmp_path)
    out = tmp_path / "plan.json"
    argv = ["solve", str(path), "-o", str(out), "--solver", solver, "--seed", "3", "--time-limit", "20", "-q"]
    if which != "figure4":
        argv += ["--replan", mode]
    # Robots with bodies under replan none run no solver: a worker count does not apply there.
    if which != "corridor":
        argv += ["--workers", "1"]
    assert main(argv) == 0
    config = sweep_from_data(
        {"name": "same", "scenarios": [str(path)], "methods": [{"solver": solver, "replan": mode}], "seeds": [3], "time_limit": 20},
        tmp_path / "sweep.yaml",
    )
    (spec,) = expand_runs(config)
    row = execute_run(spec)
    assert row["status"] != "failed", row.get("error")
    from_cli, from_sweep = json.loads(out.read_text()), json.loads(row["plan"])
    assert timeless(from_cli) == timeless(from_sweep)
    # And the library's own road gives it too.
    problem = load_problem(path)
    direct = checked_plan(PlanRequest(problem, solver, mode if isinstance(problem, Scenario) else None, time_limit=20, seed=3,
                                      options={} if which == "corridor" else {"workers": 1}))
    assert timeless(plan_to_data(direct)) == timeless(from_cli)


def test_every_plan_is_checked(tmp_path):
    paper = load_problem(without_bodies(tmp_path))
    figure4, corridor = load_problem(FIGURE4), load_problem(CORRIDOR)
    requests = [
        PlanRequest(figure4, "greedy", time_limit=2),
        PlanRequest(figure4, "exact", margin=Margin(seconds=1.0), time_limit=5, options={"workers": 1}),
        PlanRequest(figure4, "rrt", time_limit=5, options={"samples": 2000}),
        PlanRequest(paper, "greedy", "joint", time_limit=3),
        PlanRequest(paper, "exact", "none", margin=Margin(fraction=0.1), time_limit=5, options={"workers": 1}),
        PlanRequest(paper, "rrt", "paper", time_limit=5, options={"samples": 2000}),
        PlanRequest(corridor, "auto", "none", time_limit=5),
        PlanRequest(corridor, "exact", "sipp", margin=Margin(seconds=0.5), time_limit=5, options={"workers": 1}),
    ]
    for request in requests:
        plan = checked_plan(request)
        assert check_plan(request.problem, plan) == [], request
        # What the plan file says is what the checker accepts, too.
        assert check_plan(request.problem, plan_from_data(json.loads(json.dumps(plan_to_data(plan))))) == []
        if request.margin is not None:
            assert plan.margin == request.margin


def test_a_margin_of_zero_is_no_margin():
    problem = load_problem(FIGURE4)
    plan = checked_plan(PlanRequest(problem, "greedy", margin=Margin(), time_limit=2))
    assert plan.margin is None and check_plan(problem, plan) == []


def test_robust_plans_of_robots_with_bodies_are_planned_and_checked():
    from attnplan.model import Robustness
    from attnplan.noise import DriveNoise

    corridor = load_problem(CORRIDOR)
    plan = checked_plan(PlanRequest(corridor, "auto", "none", robust=Robustness(DriveNoise(0.1), scenarios=100), time_limit=10))
    assert check_plan(corridor, plan) == [] and plan.robust.noise.speed_noise == 0.1


@pytest.mark.parametrize("which", ["figure4", "paper"])
def test_progress_reaches_the_solver(tmp_path, which):
    seen = []
    problem = load_problem(FIGURE4 if which == "figure4" else without_bodies(tmp_path))
    checked_plan(PlanRequest(problem, "greedy", "none" if which == "paper" else None, time_limit=2, progress=seen.append))
    assert seen and all(p.solver == "greedy" for p in seen)


BAD = [  # (request fields, what the one-line refusal says)
    ({"solver": "magic"}, "unknown solver 'magic'"),
    ({"replan": "sideways", "problem": "paper"}, "unknown re-planning mode 'sideways'"),
    ({"replan": "joint"}, "re-planning 'joint' chooses routes on a map, and this problem has none"),
    ({"solver": "rrt", "replan": "sipp", "problem": "paper"}, "re-planning 'sipp' schedules every candidate route set it tries, with the auto, exact or greedy solver, not rrt"),
    ({"solver": "exact", "replan": "paper", "problem": "paper"}, "re-planning 'paper' judges routes with Attention RRT*"),
    ({"solver": "exact", "options": {"samples": 10}}, "solver option 'samples' applies to the rrt solver only, not exact"),
    ({"options": {"colour": "red"}}, "unknown solver option 'colour'"),
    ({"solver": "exact", "replan": "none", "problem": "corridor", "options": {"workers": 1}},
     "solver option 'workers' does not apply to robots that share a map with bodies under re-planning 'none'"),
    ({"solver": "rrt", "replan": "paper", "problem": "paper", "options": {"steer": 2.0}},
     "solver option 'steer' does not apply to re-planning 'paper': its judge is Attention RRT* with the paper's settings"),
    ({"time_limit": 0}, "the time limit must be a positive number of seconds"),
]


@pytest.mark.parametrize(("fields", "says"), BAD)
def test_bad_requests_are_refused_with_one_line(tmp_path, fields, says):
    problems = {"figure4": FIGURE4, "corridor": CORRIDOR, "paper": None}
    which = fields.pop("problem", "figure4")
    problem = load_problem(problems[which] or without_bodies(tmp_path))
    with pytest.raises(InputError) as caught:
        checked_plan(PlanRequest(problem, **fields))
    message = str(caught.value)
    assert says in message and "\n" not in message and "--" not in message, message


def test_option_conflicts_name_every_option_that_cannot_apply(tmp_path):
    corridor = load_problem(CORRIDOR)
    request = PlanRequest(corridor, "rrt", "none", options={"samples": 10, "steer": 1.0})
    assert set(option_conflicts(request)) == {"samples", "steer"}
    # Under a re-planning mode the mode's candidate routes are scheduled with the solver: they apply.
    assert option_conflicts(PlanRequest(corridor, "exact", "joint", options={"workers": 1})) == {}
    assert option_conflicts(PlanRequest(load_problem(without_bodies(tmp_path)), "auto", "paper", options={"samples": 10})) == {}


@pytest.mark.parametrize(("argv", "says"), [
    (["--solver", "exact", "--samples", "10"], "attnplan: --samples applies to the rrt solver only, not exact"),
    (["--replan", "sipp"], "re-planning 'sipp' chooses routes on a map, and this problem has none"),
])
def test_the_cli_refuses_bad_requests_with_one_line_naming_the_flag(capsys, argv, says):
    assert main(["solve", str(FIGURE4), *argv]) == 2
    err = one_error_line(capsys)
    assert err.startswith("attnplan: ") and says in err, err
    assert "--" in err  # the command line names its flags


def test_the_cli_refuses_options_robots_with_bodies_cannot_use(capsys):
    assert main(["solve", str(CORRIDOR), "--replan", "none", "--solver", "exact", "--workers", "2"]) == 2
    err = one_error_line(capsys)
    assert err.startswith("attnplan: --workers does not apply to robots that share a map with bodies under re-planning 'none'"), err


def test_the_cli_passes_solver_options_to_workspace_problems(tmp_path, capsys):
    paper = without_bodies(tmp_path)
    out = tmp_path / "plan.json"
    assert main(["solve", str(paper), "--replan", "none", "--solver", "rrt", "--samples", "1500", "--seed", "1", "-o", str(out), "-q"]) == 0
    plan = plan_from_data(json.loads(out.read_text()))
    assert plan.solver == "rrt" and check_plan(load_problem(paper), plan) == []
    assert plan.stats["samples"] == 1500  # --samples reached the scheduling call
