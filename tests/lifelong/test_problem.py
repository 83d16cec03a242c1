"""Lifelong problems: LoRR files as they are, attnplan's YAML, and bad input refused up front."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from attnplan.cli import main
from attnplan.errors import InputError
from attnplan.lifelong.problem import load_lifelong, tasks_of

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "lifelong"
LORR = EXAMPLES / "lorr" / "aisles-example_6.json"


def test_a_lorr_file_reads_as_the_start_kit_does():
    problem = load_lifelong(LORR)
    assert problem.robots == 6 and len(problem.tasks) == 40
    assert problem.reveal == 9  # int(numTasksReveal x teamSize) = int(1.5 x 6)
    # Agents are linearised row * width + column: 16 is row 1, column 0, i.e. cell (x 0, y 1).
    assert problem.starts[0] == (0, 1) and problem.starts[4] == (15, 1)
    first = (EXAMPLES / "lorr" / "tasks" / "aisles-example_6.tasks").read_text().splitlines()[2].split(",")
    assert problem.tasks[0].errands == tuple((int(v) % 16, int(v) // 16) for v in first)
    # E and S are free errand points in LoRR maps, not Moving AI's swamp.
    assert not problem.grid.dangerous.any() and not problem.grid.blocked[0, 0] and not problem.grid.blocked[0, 15]
    assert problem.delays.p_delay == 0.02 and problem.delays.max_delay == 3


def test_a_lorr_file_extended_with_zones_and_operators():
    problem = load_lifelong(EXAMPLES / "aisles-danger.yaml")
    assert problem.operators == 1 and problem.grid.dangerous[2:7, 6:10].all() and problem.grid.dangerous.sum() == 20
    assert problem.starts == load_lifelong(LORR).starts


def test_arrivals_are_seeded_and_on_reachable_free_cells():
    problem = load_lifelong(EXAMPLES / "site.yaml")
    tasks = tasks_of(problem, 400)
    assert tasks == tasks_of(problem, 400) and 30 < len(tasks) < 90  # rate 0.15 per s
    assert all(not problem.grid.is_blocked(c) for t in tasks for c in t.errands)
    assert [t.release for t in tasks] == sorted(t.release for t in tasks)
    assert {o.name for o in problem.team} == {"ana", "ben", "cy"}


def _write(folder: Path, text: str) -> Path:
    path = folder / "problem.yaml"
    path.write_text(text)
    return path


SMALL = """
workspace: {width: 6, height: 4, obstacles: [[2, 0, 2, 2]], dangerous: [[4, 0, 5, 1]]}
operators: 1
robots: [{start: [0, 0]}, {start: [0, 3]}]
"""


@pytest.mark.parametrize("extra, message", [
    ("tasks: [{errands: [[2, 1]]}]", "task 0: errand 0 [2, 1] is on a blocked cell"),
    ("tasks: [{errands: [[9, 1]]}]", "tasks[0]: errands[0]: cell [9, 1] is outside the 6 x 4 map"),
    ("tasks: [{errands: [[1, 1]], release: 3}, {errands: [[1, 2]]}]", "give every task a release time, or none"),
    ("arrivals: {rate: 0}", "arrivals: rate: must be > 0"),
])
def test_bad_tasks_are_refused_with_one_line(tmp_path, extra, message):
    with pytest.raises(InputError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_lifelong(_write(tmp_path, SMALL + extra))


def test_an_errand_no_operator_can_watch_and_crowded_dangerous_starts_are_refused(tmp_path):
    with pytest.raises(InputError, match=r"errand 0 \[5, 0\] is in a zone that needs 1 operator\(s\); only 0 can ever watch it"):
        load_lifelong(_write(tmp_path, SMALL.replace("operators: 1", "operators: 0") + "tasks: [{errands: [[5, 0]]}]"))
    crowded = SMALL.replace("robots: [{start: [0, 0]}, {start: [0, 3]}]", "robots: [{start: [4, 0]}, {start: [5, 1]}]")
    with pytest.raises(InputError, match="2 robots start in dangerous cells and need 2 operators from the start; there are 1"):
        load_lifelong(_write(tmp_path, crowded + "tasks: [{errands: [[1, 1]]}]"))


def test_zones_that_ask_for_different_operators_may_not_touch(tmp_path):
    text = """
workspace: {width: 6, height: 4, dangerous: [{rect: [1, 0, 2, 1], skill: weld}, {rect: [3, 0, 4, 1]}]}
operators: [{name: a, skills: [weld]}]
robots: [{start: [0, 3]}]
tasks: [{errands: [[5, 3]]}]
"""
    with pytest.raises(InputError, match="touch"):
        load_lifelong(_write(tmp_path, text))
    checked = text.replace("{rect: [3, 0, 4, 1]}", "{rect: [3, 3, 4, 3], supervision: {extra: [1, 2]}}")
    with pytest.raises(InputError, match="do not plan checks yet"):
        load_lifelong(_write(tmp_path, checked))


def test_a_lorr_agent_outside_the_map_is_refused_by_the_command(tmp_path, capsys):
    folder = tmp_path / "lorr"
    shutil.copytree(LORR.parent, folder)
    agents = folder / "agents" / "aisles-example_6.agents"
    agents.write_text(agents.read_text().replace("\n16\n", "\n999\n", 1))
    code = main(["lifelong", str(folder / LORR.name), "--duration", "10", "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    assert "agent 0: cell 999 is outside the 16 x 10 map" in err
    data = json.loads((folder / LORR.name).read_text())
    data["teamSize"] = 60
    (folder / LORR.name).write_text(json.dumps(data))
    assert main(["lifelong", str(folder / LORR.name), "--duration", "10", "-q"]) == 2
