"""The command line end to end: solve, check, summaries, progress and exit codes."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import pytest

from attnplan.cli import ProgressPrinter, main
from attnplan.model import Progress

ROOT = Path(__file__).parent.parent
FIGURE4 = ROOT / "examples" / "figure4.yaml"


def test_solve_writes_a_plan_that_check_accepts(tmp_path, capsys):
    out = tmp_path / "plan.json"
    assert main(["solve", str(FIGURE4), "-o", str(out), "--solver", "exact", "--seed", "3"]) == 0
    summary = capsys.readouterr().out
    assert "makespan 69.000" in summary and "status optimal" in summary
    assert "r3" in summary and "waiting" in summary
    data = json.loads(out.read_text())
    assert data["format"] == "attnplan.plan/1" and data["status"] == "optimal" and data["makespan"] == 69.0
    assert {a["robot"] for a in data["attention"]} == {"r1", "r2", "r3"}
    assert main(["check", str(FIGURE4), str(out)]) == 0
    said = capsys.readouterr().out
    # check can refute an optimality claim, never prove one, and says so.
    assert "valid plan" in said and "claimed optimal by exact: check cannot verify that" in said
    data["status"], data["lower_bound"] = "feasible", 60.0
    out.write_text(json.dumps(data))
    assert main(["check", str(FIGURE4), str(out)]) == 0
    assert "claimed lower bound 60.000 from exact, not verified by check" in capsys.readouterr().out


def test_check_lists_violations_with_exit_1(tmp_path, capsys):
    out = tmp_path / "plan.json"
    assert main(["solve", str(FIGURE4), "-o", str(out), "-q"]) == 0
    data = json.loads(out.read_text())
    # Everybody at full speed: more than one robot needs the single operator at once.
    for robot in data["robots"]:
        robot["policy"] = [[0, 0], [robot["length"], robot["length"]]]
    data["makespan"] = 60.0
    out.write_text(json.dumps(data))
    assert main(["check", str(FIGURE4), str(out)]) == 1
    listing = capsys.readouterr().out
    assert "invalid plan" in listing and "capacity:" in listing


def test_quiet_prints_nothing(tmp_path, capsys):
    assert main(["solve", str(FIGURE4), "-q"]) == 0
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""


def test_bad_options_are_usage_errors(capsys):
    for argv in (["solve", str(FIGURE4), "--time-limit", "-1"], ["solve", str(FIGURE4), "--solver", "magic"]):
        try:
            main(argv)
        except SystemExit as exc:
            assert exc.code == 2
        assert "usage:" in capsys.readouterr().err


def test_progress_printer_waits_then_reports_the_best():
    stream = io.StringIO()
    printer = ProgressPrinter(stream, after=0.0, every=0.0)
    printer(Progress("exact", 0.1, 80.0, 60.0))
    printer(Progress("exact", 0.2, 70.0, 65.0))
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2 and "makespan 70.000" in lines[-1] and "bound 65.000" in lines[-1]
    silent = io.StringIO()
    ProgressPrinter(silent, after=60.0)(Progress("exact", 0.1, 80.0, 60.0))
    assert silent.getvalue() == ""


@pytest.mark.slow
def test_console_script_runs_as_a_process_without_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("operators: 1\nrobots: [{name: a, length: -1}]\n")
    result = subprocess.run([sys.executable, "-m", "attnplan", "solve", str(bad)], capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr.strip() == f"attnplan: {bad}: robots[0] (a): length: must be > 0 (or 0 for a robot that does not move), not -1"


def test_planning_errors_get_the_flag_that_gives_what_they_ask_for(monkeypatch, capsys):
    from attnplan.errors import NoPlanFoundError, PlanCheckError
    from attnplan.planning import application

    def no_plan(request):
        raise NoPlanFoundError("no plan found within 1 s: give it more time (a longer time limit)")

    monkeypatch.setattr(application, "checked_plan", no_plan)
    assert main(["solve", str(FIGURE4), "-q"]) == 3
    assert capsys.readouterr().err.strip() == "attnplan: no plan found within 1 s: give it more time (a longer time limit) (--time-limit)"

    def bug(request):  # no flag fixes a bug: none is named
        raise PlanCheckError("internal error: the greedy solver produced a plan that the checker rejects; please report this bug")

    monkeypatch.setattr(application, "checked_plan", bug)
    assert main(["solve", str(FIGURE4), "-q"]) == 4
    assert "(--" not in capsys.readouterr().err


def test_every_solver_flag_is_an_option_of_the_application_layer():
    from attnplan.cli import SOLVER_FLAGS, build_parser
    from attnplan.planning.application import SOLVER_OPTIONS

    assert set(SOLVER_FLAGS.values()) == set(SOLVER_OPTIONS)
    solve = build_parser().parse_args(["solve", str(FIGURE4)])
    assert all(hasattr(solve, dest) for dest in SOLVER_FLAGS)


# The library's messages in these modules speak of the problem; the command line names flags.
PROBLEM_WORDS = [
    "scheduling/exact.py", "scheduling/lattice.py", "scheduling/rrt.py", "planning/application.py",
    *(f"experiments/{p.name}" for p in (ROOT / "src" / "attnplan" / "experiments").glob("*.py")),
    *(f"execution/{p.name}" for p in (ROOT / "src" / "attnplan" / "execution").glob("*.py")),
]


def test_library_messages_name_no_command_line_flags():
    import ast
    import re

    flag = re.compile(r"(?<![\w-])--[a-z][a-z-]+|(?<![\w-])-o\b")
    found = []
    for name in PROBLEM_WORDS:
        tree = ast.parse((ROOT / "src" / "attnplan" / name).read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Raise) and node.exc is not None:
                for part in ast.walk(node.exc):
                    if isinstance(part, ast.Constant) and isinstance(part.value, str) and flag.search(part.value):
                        found.append(f"{name}:{node.lineno}: {part.value}")
    assert not found, found


def test_console_beside_the_serial_controller_is_refused_with_the_reason(tmp_path, capsys):
    plan, secret = tmp_path / "plan.json", tmp_path / "secret"
    secret.write_text("s3cret\n")
    assert main(["solve", str(FIGURE4), "-o", str(plan), "-q"]) == 0
    assert main(["controller", str(plan), "--serial", str(tmp_path / "no-such-port"), "--console", "127.0.0.1:0",
                 "--secret-file", str(secret), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "the serial link runs a blocking loop over the port" in err and "yet" not in err, err
