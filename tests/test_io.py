"""Problem and plan files: round trips, and a clear one-line error for every malformed input."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import pytest

from attnplan.cli import main
from attnplan.check import check_plan
from attnplan.io import load_plan, load_problem, plan_to_data, write_plan
from attnplan.model import Attention, Plan, Policy, Problem, Robot
from attnplan.planning.planner import solve

CORRIDOR_PLAN = Path(__file__).parent / "data" / "corridor.plan.json"

GOOD = """\
operators: 2
switch_time: 0.5
robots:
  - name: r1
    length: 60
    speed: 1.0
    critical: [[40, 48], [10, 15], [15, 20]]
  - {name: r2, length: 30}
"""


def write(tmp_path, text: str, name: str = "problem.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_load_problem_merges_touching_segments_and_applies_defaults(tmp_path):
    problem = load_problem(write(tmp_path, GOOD))
    assert problem.operators == 2 and problem.switch_time == 0.5
    r1, r2 = problem.robots
    assert r1.critical == ((10.0, 20.0), (40.0, 48.0))
    assert r2.speed == 1.0 and r2.critical == ()


def test_json_problem_by_extension(tmp_path):
    data = {"operators": 1, "robots": [{"name": "a", "length": 5, "critical": [[1, 2]]}]}
    problem = load_problem(write(tmp_path, json.dumps(data), "p.json"))
    assert problem.robots[0].critical == ((1.0, 2.0),)


def test_plan_round_trip(tmp_path):
    """Every field of the loaded plan equals the solver's, compared field by field."""
    problem = load_problem(write(tmp_path, GOOD))
    plan = solve(problem, "greedy")
    write_plan(plan, tmp_path / "plan.json")
    again = load_plan(tmp_path / "plan.json")
    for field in dataclasses.fields(Plan):
        assert getattr(again, field.name) == getattr(plan, field.name), field.name
    assert again.robots[0].critical == ((10.0, 20.0), (40.0, 48.0))  # GOOD's segments, merged
    assert again.policies[0].breakpoints[-1][1] == 60.0 and again.policies[1].breakpoints[-1][1] == 30.0


# A plan written by hand: r1 takes the operator over [2, 4] (at t 2..4), then r2 over its
# segment [1, 3] at speed 2 after waiting 3.5 s at arc length 1 (t 4..5).
HAND_PLAN = Plan(
    operators=1,
    switch_time=0.0,
    robots=(Robot("r1", 10.0, 1.0, ((2.0, 4.0),)), Robot("r2", 6.0, 2.0, ((1.0, 3.0),), ((0, 0), (1, 0), (2, 0), (3, 0), (4, 0), (5, 0), (6, 0)))),
    policies=(
        Policy(((0.0, 0.0), (2.0, 2.0), (4.0, 4.0), (10.0, 10.0))),
        Policy(((0.0, 0.0), (0.5, 1.0), (4.0, 1.0), (5.0, 3.0), (6.5, 6.0))),
    ),
    attention=(Attention(0, "r1", 2.0, 4.0), Attention(0, "r2", 4.0, 5.0)),
    makespan=10.0,
    lower_bound=10.0,
    status="optimal",
    solver="greedy",
    stats={"passes": 1, "rule": "most-work-remaining", "nested": {"a": [1, 2.5]}},
)
HAND_DATA = {
    "format": "attnplan.plan/1",
    "operators": 1,
    "switch_time": 0.0,
    "makespan": 10.0,
    "lower_bound": 10.0,
    "status": "optimal",
    "solver": "greedy",
    "stats": {"passes": 1, "rule": "most-work-remaining", "nested": {"a": [1, 2.5]}},
    "robots": [
        {"name": "r1", "length": 10.0, "speed": 1.0, "critical": [[2.0, 4.0]], "policy": [[0.0, 0.0], [2.0, 2.0], [4.0, 4.0], [10.0, 10.0]]},
        {
            "name": "r2", "length": 6.0, "speed": 2.0, "critical": [[1.0, 3.0]],
            "path": [[0, 0], [1, 0], [2, 0], [3, 0], [4, 0], [5, 0], [6, 0]],
            "policy": [[0.0, 0.0], [0.5, 1.0], [4.0, 1.0], [5.0, 3.0], [6.5, 6.0]],
        },
    ],
    "attention": [{"operator": 0, "robot": "r1", "start": 2.0, "end": 4.0}, {"operator": 0, "robot": "r2", "start": 4.0, "end": 5.0}],
}


def test_plan_file_is_the_hand_written_format(tmp_path):
    write_plan(HAND_PLAN, tmp_path / "plan.json")
    assert json.loads((tmp_path / "plan.json").read_text()) == HAND_DATA
    (tmp_path / "hand.json").write_text(json.dumps(HAND_DATA))
    assert load_plan(tmp_path / "hand.json") == HAND_PLAN
    assert check_plan(Problem(1, HAND_PLAN.robots), HAND_PLAN) == []  # the hand-written plan is itself valid


def test_stored_plan_survives_load_and_write(tmp_path):
    """A plan file from the repository (workspace paths, nested stats, a plan in its stats)
    comes back byte for byte as the same JSON data."""
    stored = json.loads(CORRIDOR_PLAN.read_text())
    write_plan(load_plan(CORRIDOR_PLAN), tmp_path / "again.json")
    assert json.loads((tmp_path / "again.json").read_text()) == stored


def test_crlf_and_bom_are_accepted(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_bytes(b"\xef\xbb\xbf" + GOOD.replace("\n", "\r\n").encode())
    assert len(load_problem(path).robots) == 2


BAD = {
    "empty": ("", "file is empty"),
    "blank": ("   \n\n", "file is empty"),
    "invalid yaml": ("operators: [1,\nrobots: x", "invalid YAML"),
    "not a mapping": ("- 1\n- 2\n", "must be a mapping"),
    "missing operators": ("robots: [{name: a, length: 5}]", "missing key 'operators'"),
    "missing robots": ("operators: 1", "missing key 'robots'"),
    "misspelt key": ("operators: 1\nrobts: []\n", "unknown key 'robts' (did you mean 'robots'?)"),
    "unknown robot key": ("operators: 1\nrobots: [{name: a, length: 5, sped: 1}]", "robots[0] (a): unknown key 'sped'"),
    "duplicate yaml key": ("operators: 1\noperators: 2\nrobots: [{name: a, length: 5}]", "duplicate key 'operators'"),
    "negative operators": ("operators: -1\nrobots: [{name: a, length: 5}]", "operators: must be >= 0"),
    "fractional operators": ("operators: 1.5\nrobots: [{name: a, length: 5}]", "operators: must be a whole number"),
    "boolean operators": ("operators: true\nrobots: [{name: a, length: 5}]", "operators: must be a whole number"),
    "no robots": ("operators: 1\nrobots: []", "robots: must list at least one robot"),
    "robots not a list": ("operators: 1\nrobots: {a: 1}", "robots: must be a list"),
    "robot not a mapping": ("operators: 1\nrobots: [5]", "robots[0]: must be a mapping"),
    "missing name": ("operators: 1\nrobots: [{length: 5}]", "robots[0]: missing key 'name'"),
    "name not a string": ("operators: 1\nrobots: [{name: 7, length: 5}]", "robots[0]: name: must be a non-empty string"),
    "missing length": ("operators: 1\nrobots: [{name: a}]", "robots[0] (a): missing key 'length'"),
    "length below the range": ("operators: 1\nrobots: [{name: a, length: 1.0e-9}]", "robots[0] (a): length: 1e-09 is outside the supported range"),
    "negative length": ("operators: 1\nrobots: [{name: a, length: -3}]", "length: must be > 0"),
    "nan length": ("operators: 1\nrobots: [{name: a, length: .nan}]", "length: must be a finite number"),
    "infinite length": ("operators: 1\nrobots: [{name: a, length: .inf}]", "length: must be a finite number"),
    "string length": ("operators: 1\nrobots: [{name: a, length: ten}]", "length: must be a number, not the text 'ten'"),
    "zero speed": ("operators: 1\nrobots: [{name: a, length: 5, speed: 0}]", "speed: must be > 0"),
    "negative switch": ("operators: 1\nswitch_time: -1\nrobots: [{name: a, length: 5}]", "switch_time: must be >= 0"),
    "segment outside": ("operators: 1\nrobots: [{name: a, length: 5, critical: [[3, 6]]}]", "critical[0]: segment [3, 6] must satisfy"),
    "segment negative": ("operators: 1\nrobots: [{name: a, length: 5, critical: [[-1, 2]]}]", "critical[0]: segment [-1, 2]"),
    "segment reversed": ("operators: 1\nrobots: [{name: a, length: 5, critical: [[1, 2], [4, 3]]}]", "critical[1]: segment [4, 3]"),
    "segment empty": ("operators: 1\nrobots: [{name: a, length: 5, critical: [[2, 2]]}]", "critical[0]: segment [2, 2]"),
    "segment malformed": ("operators: 1\nrobots: [{name: a, length: 5, critical: [[1, 2, 3]]}]", "critical[0]: must be a pair"),
    "segment not a list": ("operators: 1\nrobots: [{name: a, length: 5, critical: [1, 2]}]", "critical[0]: must be a pair"),
    "segment nan": ("operators: 1\nrobots: [{name: a, length: 5, critical: [[.nan, 2]]}]", "critical[0]: start: must be a finite"),
    "critical not a list": ("operators: 1\nrobots: [{name: a, length: 5, critical: 3}]", "critical: must be a list"),
    "duplicate names": ("operators: 1\nrobots: [{name: a, length: 5}, {name: a, length: 6}]", "robots[1] (a): duplicate name (also robots[0])"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_problem_gives_one_line_error_and_exit_2(tmp_path, capsys, case):
    text, expected = BAD[case]
    path = write(tmp_path, text)
    out = tmp_path / "plan.json"
    assert main(["solve", str(path), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert expected in err, err
    assert str(path) in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    "text, expected",
    [
        ('{"operators": 1, "robots": [}', "invalid JSON"),
        ('{"operators": 1, "robots": [{"name": "a", "length": NaN}]}', "invalid JSON: NaN is not a number"),
        ('{"operators": 1, "robots": [{"name": "a", "length": Infinity}]}', "invalid JSON: Infinity is not a number"),
    ],
)
def test_bad_json_problem(tmp_path, capsys, text, expected):
    path = write(tmp_path, text, "p.json")
    assert main(["solve", str(path)]) == 2
    assert expected in capsys.readouterr().err


def test_missing_file(tmp_path, capsys):
    assert main(["solve", str(tmp_path / "nope.yaml")]) == 2
    assert "nope.yaml: no such file" in capsys.readouterr().err


def test_directory_instead_of_file(tmp_path, capsys):
    assert main(["solve", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their mode")
def test_unreadable_file(tmp_path, capsys):
    path = write(tmp_path, GOOD)
    path.chmod(0)
    assert main(["solve", str(path)]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_binary_file(tmp_path, capsys):
    path = tmp_path / "p.yaml"
    path.write_bytes(b"\xff\xfe\x00garbage")
    assert main(["solve", str(path)]) == 2
    assert "not UTF-8" in capsys.readouterr().err


def test_critical_segments_without_operators_is_infeasible(tmp_path, capsys):
    path = write(tmp_path, "operators: 0\nrobots: [{name: a, length: 5, critical: [[1, 2]]}]")
    out = tmp_path / "plan.json"
    assert main(["solve", str(path), "-o", str(out)]) == 3
    err = capsys.readouterr().err
    assert "infeasible" in err and "0 operators" in err and "a" in err
    assert not out.exists()


def test_no_operators_and_no_critical_segments_is_fine(tmp_path):
    path = write(tmp_path, "operators: 0\nrobots: [{name: a, length: 5}]")
    assert main(["solve", str(path), "-o", str(tmp_path / "plan.json"), "-q"]) == 0
    assert load_plan(tmp_path / "plan.json").makespan == 5.0


def test_refuses_to_overwrite_the_problem_with_the_plan(tmp_path, capsys):
    path = write(tmp_path, GOOD)
    assert main(["solve", str(path), "-o", str(path)]) == 2
    assert "refusing" in capsys.readouterr().err
    assert path.read_text() == GOOD


def test_output_folder_must_exist(tmp_path, capsys):
    path = write(tmp_path, GOOD)
    assert main(["solve", str(path), "-o", str(tmp_path / "no" / "plan.json")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_existing_plan_is_replaced_whole(tmp_path):
    path = write(tmp_path, GOOD)
    out = tmp_path / "plan.json"
    out.write_text("old")
    assert main(["solve", str(path), "-o", str(out), "-q"]) == 0
    assert load_plan(out).robots[0].name == "r1"
    assert [p.name for p in tmp_path.iterdir()] != [] and not list(tmp_path.glob(".plan.json.*"))


PLAN_BAD = {
    "wrong format": (lambda d: d.update(format="other/2"), "format: must be 'attnplan.plan/1'"),
    "bad status": (lambda d: d.update(status="great"), "status: must be one of"),
    "missing policy": (lambda d: d["robots"][0].pop("policy"), "robots[0] (r1): missing key 'policy'"),
    "bad breakpoint": (lambda d: d["robots"][0].update(policy=[[0, 0], [1]]), "policy[1]: must be a pair"),
    "unknown key": (lambda d: d.update(colour=1), "unknown key 'colour'"),
    "bad attention": (lambda d: d["attention"][0].update(operator=-1), "attention[0]: operator: must be >= 0"),
}


@pytest.mark.parametrize("case", sorted(PLAN_BAD))
def test_malformed_plan_file_is_exit_2(tmp_path, capsys, case):
    mutate, expected = PLAN_BAD[case]
    path = write(tmp_path, GOOD)
    data = plan_to_data(solve(load_problem(path), "greedy"))
    mutate(data)
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps(data))
    assert main(["check", str(path), str(plan)]) == 2
    err = capsys.readouterr().err
    assert expected in err and err.count("\n") == 1


@pytest.mark.parametrize("name", ["p.yaml", "p.json"])
def test_write_problem_round_trip(tmp_path, name):
    from attnplan.io import write_problem

    problem = load_problem(write(tmp_path, GOOD))
    write_problem(problem, tmp_path / name)
    assert load_problem(tmp_path / name) == problem


def test_wider_bodies_than_the_plan_graph_keeps_apart_are_refused(tmp_path):
    from attnplan.errors import InputError

    text = (Path(__file__).parent.parent / "examples" / "corridor.yaml").read_text()
    path = tmp_path / "wide.yaml"
    path.write_text(text.replace("  connectivity: 8\n", "  connectivity: 8\n  robot_radius: 0.4\n"))
    with pytest.raises(InputError, match=r"robot_radius: robots kept apart \(collisions: true\) are planned up to 0.353553"):
        load_problem(path)
    path.write_text(text.replace("  connectivity: 8\n", "  connectivity: 8\n  robot_radius: 0.4\n  collisions: false\n"))
    assert load_problem(path).robot_radius == 0.4


def test_typed_robust_and_before_fields_are_written_where_plan_files_always_had_them(tmp_path):
    """Plan.robust and Plan.before are the file's stats.robust (what the plan was made for,
    before what was measured) and stats.before; a file reads back to the same fields and
    writes back byte for byte."""
    from attnplan.model import Robustness
    from attnplan.noise import DriveNoise

    one = Robot("a", 4.0, 1.0, ((1.0, 2.0),))
    base = Plan(1, 0.0, (one,), (Policy(((0.0, 0.0), (4.0, 4.0))),), (Attention(0, "a", 1.0, 2.0),), 4.0, 4.0, "optimal", "greedy")
    robust = Robustness(DriveNoise(0.2, stall_prob=0.02), 0.9, 300, level=0.75)
    plan = dataclasses.replace(base, stats={"seconds": 0.1, "robust": {"coverage": 0.95}}, robust=robust, before=base)
    data = plan_to_data(plan)
    assert list(data["stats"]) == ["seconds", "robust", "before"]
    assert data["stats"]["robust"] == {"speed_noise": 0.2, "stall_prob": 0.02, "quantile": 0.9, "scenarios": 300, "level": 0.75, "coverage": 0.95}
    assert data["stats"]["before"] == plan_to_data(base)
    path = tmp_path / "plan.json"
    write_plan(plan, path)
    loaded = load_plan(path)
    assert loaded.robust == robust and loaded.before == base and loaded.stats == plan.stats
    again = tmp_path / "again.json"
    write_plan(loaded, again)
    assert again.read_bytes() == path.read_bytes()


def test_a_stats_robust_that_says_less_stays_free_form(tmp_path):
    """A plan file whose stats.robust lacks what the plan was made for loads as before: its
    stats as they are, and no robust field (it executes as a nominal plan)."""
    data = json.loads(CORRIDOR_PLAN.read_text())
    data["stats"]["robust"] = {"speed_noise": 0.2, "coverage": 0.9}
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(data))
    plan = load_plan(path)
    assert plan.robust is None and plan.stats["robust"] == {"speed_noise": 0.2, "coverage": 0.9}


def test_one_reader_for_the_distributions_of_files_and_flags():
    import math

    from attnplan.errors import InputError
    from attnplan.io import parse_distribution
    from attnplan.model import Distribution

    flag = parse_distribution("lognormal:2,0.5", "--confirm-delay")
    assert flag == Distribution.lognormal(2.0, 0.5) and flag.dist == "lognormal"
    # Its median and log-sd, back from the mean and sd that problem files give.
    assert math.exp(flag._log_params()[0]) == pytest.approx(2.0) and flag._log_params()[1] == pytest.approx(0.5)
    assert parse_distribution("3", "--confirm-delay") == Distribution("constant", 3.0, 3.0)
    assert parse_distribution("uniform:1,2", "--confirm-delay") == Distribution("uniform", 1.0, 2.0)
    for bad in ("lognormal:0,1", "lognormal:2,50", "uniform:2,1", "normal:1,2", "-1", "1,2"):
        with pytest.raises(InputError, match="--confirm-delay .*: give seconds"):
            parse_distribution(bad, "--confirm-delay")
