"""Workspace problem files (scenarios): validation, shortest routes, plans with paths, checks."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from attnplan.check import check_plan
from attnplan.cli import main
from attnplan.io import load_plan, load_problem
from attnplan.model import Scenario
from attnplan.planning.planner import solve
from attnplan.workspace.routing import shortest_routes

CORRIDOR = Path(__file__).parents[2] / "examples" / "corridor.yaml"  # robots with bodies, the default
# The same without bodies (the paper's assumption): the checker tests below tamper with its plans.
CORRIDOR_NO_BODIES = Path(__file__).parents[1] / "data" / "corridor.yaml"

BASE = """\
operators: 1
workspace: {width: 6, height: 3, obstacles: [[3, 0, 3, 1]], dangerous: [[1, 0, 1, 2]]}
robots:
"""

BAD = {
    "start outside": ("  - {name: a, start: [6, 0], goal: [0, 0]}", "robots[0] (a): start: cell [6, 0] is outside the 6 x 3 grid"),
    "goal blocked": ("  - {name: a, start: [0, 0], goal: [3, 1]}", "robots[0] (a): goal: cell [3, 1] is blocked"),
    "bad cell": ("  - {name: a, start: [0], goal: [1, 1]}", "start: must be a cell [x, y]"),
    "both forms": ("  - {name: a, start: [0, 0], goal: [1, 1], length: 3}", "give either 'start' and 'goal' or 'length' and 'critical', not both"),
    "missing goal": ("  - {name: a, start: [0, 0]}", "robots[0] (a): missing key 'goal'"),
}


def write(tmp_path, text, name="scenario.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_robots_in_a_workspace(tmp_path, capsys, case):
    robot, message = BAD[case]
    path = write(tmp_path, BASE + robot + "\n")
    assert main(["solve", str(path), "-o", str(tmp_path / "plan.json")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "plan.json").exists()


@pytest.mark.parametrize(
    "workspace, message",
    [
        ("{width: 6}", "workspace: missing key 'height'"),
        ("{width: 6, height: 3, connectivity: 6}", "connectivity: must be 4 or 8"),
        ("{width: 6, height: 3, dangerous: [[0, 0, 9, 0]]}", "dangerous[0]: rectangle [0, 0, 9, 0] must satisfy"),
        ("{width: 6, height: 3, obstacles: [[0, 0, 1]]}", "obstacles[0]: must be [x0, y0, x1, y1]"),
        ("{width: 6, height: 3, colour: red}", "workspace: unknown key 'colour'"),
        ("{map: nowhere.map}", "nowhere.map: no such map file"),
        ("{map: m.map, width: 3}", "give either 'map' or 'width' and 'height'"),
    ],
)
def test_bad_workspaces(tmp_path, capsys, workspace, message):
    (tmp_path / "m.map").write_text("type octile\nheight 1\nwidth 2\nmap\n..\n")
    path = write(tmp_path, f"operators: 1\nworkspace: {workspace}\nrobots:\n  - {{name: a, start: [0, 0], goal: [1, 0]}}\n")
    assert main(["solve", str(path)]) == 2
    assert message in capsys.readouterr().err


def test_start_and_goal_need_a_workspace(tmp_path, capsys):
    path = write(tmp_path, "operators: 1\nrobots:\n  - {name: a, start: [0, 0], goal: [1, 0]}\n")
    assert main(["solve", str(path)]) == 2
    assert "need a 'workspace'" in capsys.readouterr().err


def test_unreachable_goal_is_infeasible(tmp_path, capsys):
    path = write(tmp_path, "operators: 1\nworkspace: {width: 3, height: 2, obstacles: [[1, 0, 1, 1]]}\nrobots:\n  - {name: a, start: [0, 0], goal: [2, 1]}\n")
    assert main(["solve", str(path), "-o", str(tmp_path / "plan.json")]) == 3
    assert "robot a has no route from [0, 0] to [2, 1]" in capsys.readouterr().err
    assert not (tmp_path / "plan.json").exists()


def test_moving_ai_map_relative_to_the_problem_file(tmp_path):
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "tiny.map").write_text("type octile\r\nheight 3\r\nwidth 5\r\nmap\r\n..S..\r\n.@S..\r\n..W..\r\n")
    path = write(tmp_path, "operators: 1\nworkspace: {map: maps/tiny.map, dangerous: [[4, 0, 4, 0]], collisions: false}\nrobots:\n"
                 "  - {name: a, start: [0, 0], goal: [4, 2]}\n  - {name: b, start: [0, 2], goal: [4, 0]}\n")
    scenario = load_problem(path)
    assert isinstance(scenario, Scenario)
    assert scenario.grid.dangerous[0, 4] and scenario.grid.blocked[1, 1]
    problem = shortest_routes(scenario)
    assert all(r.critical for r in problem.robots)  # both cross the swamp column
    plan = solve(problem, "exact")
    assert check_plan(scenario, plan) == []


def test_corridor_end_to_end(tmp_path, capsys):
    out = tmp_path / "plan.json"
    assert main(["solve", str(CORRIDOR), "-o", str(out), "--replan", "none"]) == 0
    assert "robots kept apart: discs of radius 0.3536" in capsys.readouterr().out  # the default
    plan = load_plan(out)
    assert plan.robot_radius == pytest.approx(2**0.5 / 4)
    assert all(r.path and r.path[0][0] == 0 and r.path[-1][0] == 19 for r in plan.robots)
    assert main(["check", str(CORRIDOR), str(out)]) == 0
    # Without bodies the shortest routes are scheduled for the operator alone, optimally; a
    # plan for robots without bodies is no plan for the example, whose robots have them.
    assert main(["solve", str(CORRIDOR_NO_BODIES), "-o", str(out), "--replan", "none"]) == 0
    assert "schedule for these routes optimal" in capsys.readouterr().out
    assert main(["check", str(CORRIDOR_NO_BODIES), str(out)]) == 0
    assert main(["check", str(CORRIDOR), str(out)]) == 1
    assert "robots must be kept apart" in capsys.readouterr().out


def tampered(tmp_path, change):
    out = tmp_path / "plan.json"
    assert main(["solve", str(CORRIDOR_NO_BODIES), "-o", str(out), "-q"]) == 0
    data = json.loads(out.read_text())
    change(data["robots"][0])
    out.write_text(json.dumps(data))
    return out


def test_check_catches_an_illegal_step(tmp_path, capsys):
    def jump(robot):
        robot["path"][3] = [robot["path"][3][0], robot["path"][3][1] + 3]

    assert main(["check", str(CORRIDOR_NO_BODIES), str(tampered(tmp_path, jump))]) == 1
    assert "is not a legal move" in capsys.readouterr().out


def test_check_catches_an_unsupervised_dangerous_cell(tmp_path, capsys):
    def forget(robot):
        robot["critical"] = []

    assert main(["check", str(CORRIDOR_NO_BODIES), str(tampered(tmp_path, forget))]) == 1
    listing = capsys.readouterr().out
    assert "is in no critical segment" in listing


def test_check_catches_a_wrong_start(tmp_path, capsys):
    def elsewhere(robot):
        robot["path"][0] = [0, 2]

    assert main(["check", str(CORRIDOR_NO_BODIES), str(tampered(tmp_path, elsewhere))]) == 1
    assert "path runs [0, 2]" in capsys.readouterr().out


def test_solve_asks_for_routes_first():
    from attnplan.errors import InputError

    with pytest.raises(InputError, match="needs routes first"):
        solve(load_problem(CORRIDOR), "exact")
    with pytest.raises(InputError, match="unknown solver"):
        solve(shortest_routes(load_problem(CORRIDOR)), "magic")


def test_generate_gives_robots_bodies_unless_told_otherwise(tmp_path, capsys):
    bodies, plain = tmp_path / "bodies.yaml", tmp_path / "plain.yaml"
    args = ["generate", "--robots", "8", "--operators", "2", "--size", "40x40", "--seed", "4"]  # make demo's scenario
    assert main(args + ["-o", str(bodies)]) == 0
    assert "robots kept apart" in capsys.readouterr().out
    assert main(args + ["--no-collisions", "-o", str(plain)]) == 0
    assert "robots without bodies (collisions: false)" in capsys.readouterr().out
    with_bodies, without = load_problem(bodies), load_problem(plain)
    assert with_bodies.collisions and not without.collisions
    # The file says so itself, and the same seed draws the same robots (none share a cell here).
    assert "collisions: true" in bodies.read_text() and "collisions: false" in plain.read_text()
    assert with_bodies.robots == without.robots and len({r.start for r in with_bodies.robots}) == 8
