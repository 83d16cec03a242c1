"""examples/compose/ (bench/compose.py's ten missions) stay valid problem files."""

from pathlib import Path

import pytest

from attnplan.io import load_problem
from attnplan.model import Scenario

FOLDER = Path(__file__).resolve().parent.parent / "examples" / "compose"
MISSIONS = sorted(FOLDER.glob("*.yaml"))


def test_there_are_ten_missions():
    assert len(MISSIONS) == 10


@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_mission_loads(path):
    problem = load_problem(path)
    assert len(problem.robots) >= 3
    # The first six are the corridor's floor (robots with bodies), the last four Figure 4's lanes.
    assert isinstance(problem, Scenario) == path.name.split("-")[1].startswith("corridor")
    assert path.read_text().startswith("# Compose ")
