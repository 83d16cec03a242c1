"""Moving AI scenario files: parsing, the first K agents, and errors that name the line."""

from __future__ import annotations

from pathlib import Path

import pytest

from attnplan.errors import InputError
from attnplan.workspace.grid import with_rectangles, empty_grid
from attnplan.workspace.movingai import load_map
from attnplan.workspace.scen import parse_scen, scen_agents

SHARED = Path(__file__).resolve().parents[3] / "shared" / "maps"

TEXT = "version 1\r\n0\tm.map\t4\t3\t0\t0\t3\t2\t3.82842712\r\n\r\n1\tm.map\t4\t3\t3\t0\t0\t2\t3.82842712\n"


def test_rows_and_the_first_k_agents():
    rows = parse_scen(TEXT, "s.scen")
    assert [(r.line, r.bucket, r.start, r.goal) for r in rows] == [(2, 0, (0, 0), (3, 2)), (4, 1, (3, 0), (0, 2))]
    grid = empty_grid(4, 3)
    assert scen_agents(rows, 1, grid) == [((0, 0), (3, 2))]
    assert scen_agents(rows, 2, grid) == [((0, 0), (3, 2)), ((3, 0), (0, 2))]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("0\tm.map\t4\t3\t0\t0\t3\t2\t1\n", "line 1: expected 'version 1'"),
        ("version 1\n0\tm.map\t4\t3\t0\t0\t3\t2\n", "line 2: expected 9 tab-separated fields, found 8"),
        ("version 1\n0\tm.map\t4\t3\tx\t0\t3\t2\t1\n", "line 2: bucket, width, height and coordinates must be whole numbers"),
        ("version 1\n0\tm.map\t4\t3\t0\t0\t3\t2\tnan\n", "line 2: optimal length 'nan'"),
    ],
)
def test_malformed_files_name_the_line(text, message):
    with pytest.raises(InputError, match=message):
        parse_scen(text, "s.scen")


@pytest.mark.parametrize(
    ("row", "message"),
    [
        ("0\tm.map\t4\t3\t4\t0\t3\t2\t1", r"line 3: start \[4, 0\] is outside the 4x3 map"),
        ("0\tm.map\t4\t3\t1\t1\t3\t2\t1", r"line 3: start \[1, 1\] is on a blocked cell"),
        ("0\tm.map\t4\t3\t0\t0\t2\t2\t1", r"line 3: start \[0, 0\] is also the start of line 2"),
        ("0\tm.map\t4\t3\t2\t0\t3\t2\t1", r"line 3: goal \[3, 2\] is also the goal of line 2"),
        ("0\tm.map\t5\t3\t2\t0\t1\t2\t1", "line 3: map size 5x3 differs from the map's 4x3"),
    ],
)
def test_agents_are_checked_against_the_map(row, message):
    rows = parse_scen("version 1\n0\tm.map\t4\t3\t0\t0\t3\t2\t1\n" + row + "\n", "s.scen")
    grid = with_rectangles(empty_grid(4, 3), obstacles=[(1, 1, 1, 1)])
    with pytest.raises(InputError, match=message):
        scen_agents(rows, 2, grid, "s.scen")
    with pytest.raises(InputError, match="3 asked for, but the file has only 2 rows"):
        scen_agents(rows, 3, grid, "s.scen")


@pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/maps is not beside the project")
def test_the_shared_benchmark_scenarios_fit_their_maps():
    for name in ("random-32-32-20", "den520d"):
        grid = load_map(SHARED / f"{name}.map")
        rows = parse_scen((SHARED / "scen" / f"{name}-random-1.scen").read_text(), name)
        assert len(rows) == 400
        assert len(scen_agents(rows, 400, grid, name)) == 400


EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "maps"


def test_a_scenario_file_becomes_an_explicit_scenario(tmp_path):
    import numpy as np

    from attnplan.io import problem_from_data
    from attnplan.workspace.generate import scen_scenario_data

    data = scen_scenario_data(
        EXAMPLES / "random-16-16.map", EXAMPLES / "random-16-16-random-1.scen", 12, 2,
        rng=np.random.default_rng(1), dangerous_regions=3, relative_to=tmp_path,
    )
    rows = parse_scen((EXAMPLES / "random-16-16-random-1.scen").read_text())
    assert [r["start"] for r in data["robots"]] == [list(r.start) for r in rows[:12]]
    assert [r["goal"] for r in data["robots"]] == [list(r.goal) for r in rows[:12]]
    assert len(data["workspace"]["dangerous"]) == 3
    # The map is named relative to the folder the scenario will be written to, and loads.
    scenario = problem_from_data(data, tmp_path / "scenario.yaml")
    assert scenario.grid.width == 16 and len(scenario.robots) == 12 and scenario.grid.dangerous.any()
    with pytest.raises(InputError, match="41 asked for, but the file has only 40 rows"):
        scen_scenario_data(EXAMPLES / "random-16-16.map", EXAMPLES / "random-16-16-random-1.scen", 41, 2, rng=np.random.default_rng(1))


def _write_problem(tmp_path, workspace_extra: str, robots: str = "") -> Path:
    import shutil

    for name in ("random-16-16.map", "random-16-16-random-1.scen"):
        shutil.copy(EXAMPLES / name, tmp_path / name)
    path = tmp_path / "p.yaml"
    path.write_text("operators: 1\nworkspace:\n  map: random-16-16.map\n" + workspace_extra + robots)
    return path


def test_a_problem_file_takes_its_robots_from_a_scenario_file(tmp_path):
    from attnplan.io import load_problem
    from attnplan.model import DEFAULT_ROBOT_RADIUS

    scenario = load_problem(_write_problem(tmp_path, "  scen: random-16-16-random-1.scen\n  agents: 5\n  collisions: true\n"))
    rows = parse_scen((EXAMPLES / "random-16-16-random-1.scen").read_text())
    assert [r.name for r in scenario.robots] == ["a1", "a2", "a3", "a4", "a5"]
    assert [(r.start, r.goal) for r in scenario.robots] == [(r.start, r.goal) for r in rows[:5]]
    assert scenario.collisions and scenario.robot_radius == DEFAULT_ROBOT_RADIUS
    # Robots have bodies unless the file says otherwise; `collisions: false` is the paper's assumption.
    one = "robots: [{name: r, start: [0, 9], goal: [10, 1]}]\n"
    assert load_problem(_write_problem(tmp_path, "", one)).collisions
    assert not load_problem(_write_problem(tmp_path, "  collisions: false\n", one)).collisions


@pytest.mark.parametrize(
    ("extra", "robots", "message"),
    [
        ("  scen: random-16-16-random-1.scen\n  agents: 3\n", "robots: [{name: r, start: [0, 9], goal: [10, 1]}]\n", "give either 'robots' or 'workspace: scen'"),
        ("  scen: random-16-16-random-1.scen\n", "", "'scen' and 'agents' go together"),
        ("  scen: random-16-16-random-1.scen\n  agents: 41\n", "", "41 asked for, but the file has only 40 rows"),
        ("  robot_radius: 0.7\n", "robots: [{name: r, start: [0, 9], goal: [10, 1]}]\n", "robot_radius: must be at most 0.5"),
        ("  collisions: yes please\n", "robots: [{name: r, start: [0, 9], goal: [10, 1]}]\n", "collisions: must be true or false"),
        ("", "", "missing key 'robots'"),
    ],
)
def test_bad_bodies_and_scenario_settings_are_one_line_errors(tmp_path, extra, robots, message):
    from attnplan.io import load_problem

    with pytest.raises(InputError, match=message):
        load_problem(_write_problem(tmp_path, extra, robots))


def test_generate_solve_and_check_a_benchmark_scenario_from_the_command_line(tmp_path, capsys):
    import json

    from attnplan.cli import main
    from attnplan.io import load_problem

    out = tmp_path / "bench.yaml"
    args = ["generate", "--map", str(EXAMPLES / "random-16-16.map"), "--scen", str(EXAMPLES / "random-16-16-random-1.scen")]
    assert main(args + ["--agents", "6", "--operators", "2", "--dangerous", "2", "--seed", "3", "-o", str(out), "-q"]) == 0
    plan = tmp_path / "plan.json"
    assert main(["solve", str(out), "--replan", "none", "-o", str(plan), "-q"]) == 0
    assert json.loads(plan.read_text())["robot_radius"] == pytest.approx(2**0.5 / 4)
    assert main(["check", str(out), str(plan)]) == 0
    # The same plan with its robots driven straight through each other is refused.
    data = json.loads(plan.read_text())
    for robot in data["robots"]:
        robot["policy"] = [[0.0, 0.0], [robot["length"] / robot["speed"], robot["length"]]]
    data["attention"], data["makespan"], data["lower_bound"] = [], max(r["length"] for r in data["robots"]), 0.0
    plan.write_text(json.dumps(data))
    capsys.readouterr()
    assert main(["check", str(out), str(plan)]) == 1
    assert "collision: robots" in capsys.readouterr().out
    assert main(["generate", "--map", str(EXAMPLES / "random-16-16.map"), "--operators", "1", "-o", str(out)]) == 2
    # --connectivity and --no-collisions reach the scenario too.
    assert main(args + ["--agents", "6", "--operators", "2", "--connectivity", "4", "--no-collisions", "-o", str(out), "-q"]) == 0
    plain = load_problem(out)
    assert plain.grid.connectivity == 4 and not plain.collisions


def test_robots_kept_apart_need_a_start_and_a_goal_cell_each(tmp_path):
    from attnplan.io import load_problem

    robots = "robots: [{name: r, start: [0, 9], goal: [10, 1]}, {name: s, start: [0, 9], goal: [7, 12]}]\n"
    for default_or_true in ("", "  collisions: true\n"):
        with pytest.raises(InputError, match=r"robots\[1\] \(s\): start: cell \[0, 9\] is also the start of robots\[0\] \(r\)"):
            load_problem(_write_problem(tmp_path, default_or_true, robots))
    assert len(load_problem(_write_problem(tmp_path, "  collisions: false\n", robots)).robots) == 2  # without bodies they may


def test_joint_re_routes_through_a_mapf_solution_where_fixed_routes_block_each_other(tmp_path, capsys):
    import json

    from attnplan.cli import main

    out = tmp_path / "bench.yaml"
    args = ["generate", "--map", str(EXAMPLES / "random-16-16.map"), "--scen", str(EXAMPLES / "random-16-16-random-1.scen")]
    assert main(args + ["--agents", "10", "--operators", "2", "--dangerous", "2", "-o", str(out), "-q"]) == 0
    plan = tmp_path / "plan.json"
    assert main(["solve", str(out), "--replan", "none", "-o", str(plan), "-q"]) == 3  # a4 and a9 block each other
    assert "robot a4 cannot follow its route" in capsys.readouterr().err
    assert main(["solve", str(out), "--replan", "joint", "-o", str(plan), "-q", "--time-limit", "6"]) == 0
    data = json.loads(plan.read_text())
    # Either MAPF candidate (8- or 4-connected) may be the shorter within the time limit.
    assert data["stats"]["routes"] in ("mapf", "mapf-4") and "makespan_without_replanning" not in data["stats"]
    assert main(["check", str(out), str(plan)]) == 0
