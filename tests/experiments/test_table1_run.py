"""The Table I experiment: a tiny, seeded run writes both files with the paper's numbers beside ours."""

from __future__ import annotations

import csv

from attnplan.cli import main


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
