"""The Table I experiment (experiments/table1.py): ``experiment table1`` runs the shipped table1
sweep (one path, issue 11, section 7), and a tiny seeded run writes both files with the paper's
numbers beside ours."""

from __future__ import annotations

import csv
import sqlite3
from pathlib import Path

import pytest

from attnplan.cli import main
from attnplan.experiments.sweep import expand_runs, load_sweep, resolve_config
from attnplan.experiments.table1 import table1_config

ROOT = Path(__file__).parents[2]


def test_the_default_options_are_the_shipped_sweep_run_for_run():
    shipped = expand_runs(load_sweep(resolve_config("table1")))
    assert {r.key for r in expand_runs(table1_config())} == {r.key for r in shipped} and len(shipped) == 600
    # Fewer cells or environments: a subset of the very same runs (same environments, same seeds).
    subset = expand_runs(table1_config(environments=3, robots=(2, 8), operators=(1,)))
    assert len(subset) == 2 * 1 * 3 * 5 and {r.key for r in subset} <= {r.key for r in shipped}
    assert not (ROOT / "bench" / "merge_table1.py").exists()


@pytest.mark.slow
def test_experiment_table1_stores_its_runs_and_resumes(tmp_path, capsys):
    argv = ["experiment", "table1", "--environments", "2", "--robots", "2", "--operators", "1", "--samples", "800",
            "--time-limit", "10", "--workers", "2", "-q", "-o", str(tmp_path)]
    assert main(argv) == 0
    db = tmp_path / "table1.sqlite"
    with sqlite3.connect(db) as connection:
        stored = dict(connection.execute("SELECT key, makespan FROM runs").fetchall())
        methods = connection.execute("SELECT solver, replan, seed, makespan FROM runs").fetchall()
    connection.close()
    config = table1_config(environments=2, robots=(2,), operators=(1,), samples=800, time_limit=10)
    assert set(stored) == {r.key for r in expand_runs(config)}
    [row] = list(csv.DictReader((tmp_path / "table1.csv").open()))
    exact = [m for s, r, _, m in methods if (s, r) == ("exact", "none")]
    assert abs(float(row["makespan_exact"]) - sum(exact) / len(exact)) < 1e-6  # the table is read from the stored runs
    first = (tmp_path / "table1.csv").read_text()
    assert main(argv) == 0  # a second run computes nothing and writes the same table
    assert (tmp_path / "table1.csv").read_text() == first
    with sqlite3.connect(db) as connection:
        assert dict(connection.execute("SELECT key, makespan FROM runs").fetchall()) == stored
    connection.close()
    assert (tmp_path / "table1.md").read_text().startswith("# Table I")
    from PIL import Image

    with Image.open(tmp_path / "table1.png") as image:  # a drawn figure, not an empty file
        assert image.format == "PNG" and len(image.convert("RGB").getcolors(1 << 20)) > 10


def test_options_the_sweep_refuses_are_one_line_naming_the_command(tmp_path, capsys):
    for extra, message in ((["--robots", "2", "2"], "experiment table1: robots: lists a value twice"),
                           (["--seed", "2147483647", "--environments", "2"], "experiment table1: seeds: start + count must be at most")):
        assert main(["experiment", "table1", *extra, "-q", "-o", str(tmp_path)]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and err.startswith(f"attnplan: {message}"), err
    assert list(tmp_path.iterdir()) == []  # refused before anything was written


def test_table1_tiny_run_is_reproducible(tmp_path, capsys):
    argv = ["experiment", "table1", "--environments", "2", "--robots", "2", "--operators", "1", "2",
            "--samples", "1500", "--time-limit", "30", "-q"]
    first, second = tmp_path / "a", tmp_path / "b"
    first.mkdir()
    second.mkdir()
    assert main([*argv, "-o", str(first)]) == 0
    assert main([*argv, "-o", str(second)]) == 0
    rows = list(csv.DictReader((first / "table1.csv").open()))
    assert [(r["robots"], r["operators"]) for r in rows] == [("2", "1"), ("2", "2")]
    assert rows[0]["paper_savings"] == "1.126"
    for row in rows:
        assert float(row["success_exact"]) == 1.0
        # Re-planning never makes the scheduler's plans worse.
        assert float(row["savings_joint_over_exact"]) >= -1e-6 and float(row["savings_sipp_over_exact"]) >= -1e-6
        assert float(row["makespan_joint"]) <= float(row["makespan_exact"]) + 1e-6
    assert (first / "table1.csv").read_text() == (second / "table1.csv").read_text()
    assert "| 2 | 1 | 1.126 |" in (first / "table1.md").read_text()
    from PIL import Image

    with Image.open(first / "table1.png") as figure:
        assert figure.size == (1100, 450)


def test_table1_needs_an_existing_folder(tmp_path, capsys):
    assert main(["experiment", "table1", "-o", str(tmp_path / "missing"), "-q"]) == 2
    assert "folder does not exist" in capsys.readouterr().err
