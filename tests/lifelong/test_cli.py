"""`attnplan lifelong`, and `check` and `show` of its run records, as a user runs them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from attnplan.cli import LIFELONG_KEYS, main

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "lifelong"
DANGER = EXAMPLES / "aisles-danger.yaml"


def test_a_run_prints_its_metrics_writes_a_record_that_check_verifies_and_show_draws(tmp_path, capsys):
    run = tmp_path / "run.json"
    assert main(["lifelong", str(DANGER), "--duration", "300", "--json", "-q", "-o", str(run)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(LIFELONG_KEYS) <= set(out) and out["collisions"] == 0 and out["violations"] == 0 and out["tasks_finished"] > 20
    assert out["throughput_per_hour"] == out["tasks_finished"] * 12  # 300 s is 1/12 h
    assert main(["check", str(DANGER), str(run)]) == 0
    assert "valid run of 6 robots and 1 operator(s) over 300 s" in capsys.readouterr().out
    for name in ("run.png", "run.gif"):
        assert main(["show", str(run), "--problem", str(DANGER), "-o", str(tmp_path / name), "-q"]) == 0
        assert (tmp_path / name).stat().st_size > 10_000


def test_check_finds_a_robot_left_unwatched_in_the_zone(tmp_path, capsys):
    run = tmp_path / "run.json"
    assert main(["lifelong", str(DANGER), "--duration", "200", "-q", "-o", str(run)]) == 0
    capsys.readouterr()
    record = json.loads(run.read_text())
    assert record["attention"]
    record["attention"] = record["attention"][1:]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(record))
    assert main(["check", str(DANGER), str(bad)]) == 1
    assert "supervision: robot" in capsys.readouterr().out


def test_baselines_run_beside_it_on_the_same_seeds(capsys):
    assert main(["lifelong", str(DANGER), "--duration", "200", "--json", "-q", "--baselines", "--runs", "2"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["baselines"]) == {"unlimited", "unaware", "pibt"} and len(out["per_run"]) == 2
    assert out["baselines"]["unlimited"]["waiting_for_operator"] == 0


def test_bad_flags_and_a_run_drawn_without_its_problem_are_one_line_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as usage:  # argparse's own exit
        main(["lifelong", str(DANGER), "--duration", "0"])
    assert usage.value.code == 2 and "--duration: must be >= 1, not '0'" in capsys.readouterr().err
    run = tmp_path / "run.json"
    assert main(["lifelong", str(DANGER), "--duration", "50", "-q", "-o", str(run)]) == 0
    capsys.readouterr()
    assert main(["show", str(run), "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "give its problem with --problem" in err
    assert not (tmp_path / "x.png").exists()
