"""Sweeps of robots that share a map: bodies by default, and the rows of a Moving AI .scen file."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from attnplan.cli import main
from attnplan.errors import InputError
from attnplan.experiments.store import open_store
from attnplan.experiments.sweep import execute_run, expand_runs, load_sweep, resolve_config, run_sweep, sweep_from_data
from attnplan.io import plan_from_data
from attnplan.model import DEFAULT_ROBOT_RADIUS
from attnplan.workspace.generate import random_scenario_data
from attnplan.workspace.scen import parse_scen

MAPS = Path(__file__).parents[2] / "examples" / "maps"
SCEN = "random-16-16-random-1.scen"

# The keys of _config(tmp_path, False), as attnplan computed them for the same config without
# a collisions key before bodies became the default (robots without bodies then): stored runs
# of sweeps without bodies keep their keys.
KEYS_WITHOUT_BODIES = [
    "0e696bc5e497ea7535dc3e06de0895c7cc8b6a73efd5067cfb878b399ffb1bb5",
    "0435208d3182a04342da81a0700b37fdc4f91393dcadffa6f03ac984b871d93a",
    "71afd891ea5bba0df04f898409da6123d0a42f9ec2eaab4ffa2835530d18d611",
]


def _config(tmp_path, collisions):
    generator = {"size": "20x20", "dangerous": 2, "obstacles": 2}
    if collisions is not None:
        generator["collisions"] = collisions
    data = {"name": "bodies", "generator": generator, "robots": [5], "operators": [1],
            "methods": [{"solver": "exact", "replan": "none"}], "seeds": [0, 1, 2], "time_limit": 2}
    return sweep_from_data(data, tmp_path / "bodies.yaml")


def test_collisions_false_keeps_the_run_keys_of_sweeps_without_bodies(tmp_path):
    plain = [r.key for r in expand_runs(_config(tmp_path, False))]
    assert plain == KEYS_WITHOUT_BODIES
    bodies = [r.key for r in expand_runs(_config(tmp_path, None))]
    assert [r.key for r in expand_runs(_config(tmp_path, True))] == bodies  # the default
    assert not set(bodies) & set(plain)
    # The paper's protocol keeps its robots without bodies.
    assert all("collisions" not in r.scenario for r in expand_runs(load_sweep(resolve_config("table1"))))


def test_every_run_with_bodies_is_kept_apart_or_fails_naming_the_robots(tmp_path):
    from attnplan.check import check_collisions

    rows = [execute_run(spec) for spec in expand_runs(_config(tmp_path, None))]
    planned = 0
    for row in rows:
        if row["status"] == "failed":
            assert "robot" in row["error"], row["error"]
            continue
        planned += 1
        plan = plan_from_data(json.loads(row["plan"]))
        assert plan.robot_radius == DEFAULT_ROBOT_RADIUS
        assert check_collisions(list(plan.robots), list(plan.policies), DEFAULT_ROBOT_RADIUS) == []
    assert planned >= 2


def test_robots_with_bodies_get_cells_of_their_own_and_otherwise_the_same_environments():
    shared = 0
    for seed in range(40):
        plain = random_scenario_data(5, 1, rng=np.random.default_rng(seed), width=20, height=20, collisions=False)
        bodies = random_scenario_data(5, 1, rng=np.random.default_rng(seed), width=20, height=20)
        assert plain["workspace"].pop("collisions") is False and bodies["workspace"].pop("collisions") is True
        for what in ("start", "goal"):
            assert len({tuple(r[what]) for r in bodies["robots"]}) == 5
        if any(len({tuple(r[what]) for r in plain["robots"]}) < 5 for what in ("start", "goal")):
            shared += 1
        else:
            assert bodies == plain  # the draws are the same unless a drawn pair was refused
    assert shared >= 1  # robots without bodies do share cells on some of these seeds


# -- the first K rows of a Moving AI scenario file ----------------------------------------
def _scen_folder(folder: Path, **changes) -> Path:
    (folder / "maps").mkdir(parents=True, exist_ok=True)
    for name in ("random-16-16.map", SCEN):
        shutil.copy(MAPS / name, folder / "maps" / name)
    data = {"name": "scen", "generator": {"map": "maps/random-16-16.map", "scen": f"maps/{SCEN}", "dangerous": 2},
            "agents": [2, 3], "operators": [1], "methods": [{"solver": "exact", "replan": "none"}], "seeds": [0],
            "time_limit": 2}
    for key, value in changes.items():
        where, key = (data["generator"], key.removeprefix("generator.")) if key.startswith("generator.") else (data, key)
        if value is None:
            del where[key]
        else:
            where[key] = value
    path = folder / "sweep.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_a_sweep_runs_the_first_agents_rows_of_a_scen_file_with_bodies(tmp_path):
    config = load_sweep(_scen_folder(tmp_path / "a"))
    rows = parse_scen((MAPS / SCEN).read_text())
    with open_store(tmp_path / "r.sqlite") as store:
        outcome = run_sweep(config, store, workers=1)
        runs = store.runs()
    assert outcome.stored == 2 and outcome.failed == 0, (outcome, [(r.robots, r.status, r.error) for r in runs])
    assert sorted(r.robots for r in runs) == [2, 3]  # a row records agents as its robots ...
    for run in runs:
        assert run.scenario_file == str(tmp_path / "a" / "maps" / SCEN) and run.size is None  # ... and the scen file
        assert run.scenario.endswith(f"{SCEN} agents {run.robots} operators 1 seed 0")
        plan = plan_from_data(json.loads(run.plan))
        assert plan.robot_radius == DEFAULT_ROBOT_RADIUS
        assert [(r.path[0], r.path[-1]) for r in plan.robots] == [(row.start, row.goal) for row in rows[:run.robots]]
    # Keys name the files' contents, not where they are; the settings are in them.
    keys = {r.key for r in expand_runs(config)}
    assert {r.key for r in expand_runs(load_sweep(_scen_folder(tmp_path / "b")))} == keys
    for change in ({"generator.collisions": False}, {"generator.dangerous": 1}, {"generator.connectivity": 4}):
        assert not keys & {r.key for r in expand_runs(load_sweep(_scen_folder(tmp_path / "c", **change)))}, change


def _bad_scen(folder: Path) -> str:
    (folder / "maps").mkdir(parents=True, exist_ok=True)
    lines = (MAPS / SCEN).read_text().splitlines()
    (folder / "maps" / "bad.scen").write_text("\n".join(lines[:3] + ["0\trandom-16-16.map\t16"] + lines[3:]) + "\n")
    return "maps/bad.scen"


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"generator.scen": "maps/none.scen"}, "generator.scen: {folder}/maps/none.scen: no such scenario file"),
        ({"generator.map": "maps/none.map"}, "generator.map: {folder}/maps/none.map: no such map file"),
        ({"agents": [2, 41]}, f"agents: 41 rows asked for, but generator.scen {{folder}}/maps/{SCEN} has only 40"),
        ({"generator.scen": "bad"}, "generator.scen: {folder}/maps/bad.scen: line 4: expected 9 tab-separated fields, found 3"),
        ({"agents": None}, "agents: required"),
        ({"robots": [2]}, "robots: with generator.scen, sweep agents"),
        ({"generator.size": "16x16"}, "generator.size: does not apply with generator.map"),
        ({"generator.scen": None}, "generator: 'map' and 'scen' go together"),
    ],
)
def test_scen_settings_are_checked_before_anything_runs(tmp_path, capsys, change, named):
    folder = tmp_path / "s"
    if change.get("generator.scen") == "bad":
        change = {"generator.scen": _bad_scen(folder)}
    path = _scen_folder(folder, **change)
    db = tmp_path / "r.sqlite"
    assert main(["experiment", "sweep", str(path), "--db", str(db)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and f"{path}: {named.format(folder=folder)}" in err, err
    assert not db.exists()


def test_agents_belong_to_scen_sweeps(tmp_path):
    with pytest.raises(InputError, match="agents: applies to generator.scen only"):
        sweep_from_data({**_config(tmp_path, None).as_data(), "agents": [2]}, tmp_path / "c.yaml")


def test_a_worker_refuses_a_scen_file_changed_since_the_sweep_was_loaded(tmp_path):
    config = load_sweep(_scen_folder(tmp_path))
    spec = expand_runs(config)[0]
    scen = tmp_path / "maps" / SCEN
    scen.write_text(scen.read_text().replace("\t0\t9\t10\t1\t", "\t0\t9\t10\t2\t", 1))
    row = execute_run(spec)
    assert row["status"] == "failed" and f"generator.scen: {scen} differs from the file the sweep started with" in row["error"]
