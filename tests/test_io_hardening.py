"""Issue 11, sections 2-4 and 7: legal inputs are solved, malformed ones refused in one line.

Every bad input must give exit 2, one line on stderr naming the file and the field, no
traceback, and nothing written; every accepted input is solved and checked.
"""

from __future__ import annotations

import errno
import json
import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest

import attnplan
from attnplan import cli
from attnplan.cli import main
from attnplan.errors import EXIT_CODES, InputError
from attnplan.files import read_bytes, write_atomic
from attnplan.io import load_plan, load_problem

ROOT = Path(__file__).parent.parent
SRC = Path(attnplan.__file__).parent.parent  # the code under test, also in subprocesses
FIGURE4 = ROOT / "examples" / "figure4.yaml"


def write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(text)
    return path


def one_line_error(capsys) -> str:
    """The single stderr line of a refused command (and nothing on stdout)."""
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("attnplan: "), captured.err
    assert "Traceback" not in captured.err
    return lines[0]


def run(*argv: str, timeout: float = 60) -> subprocess.CompletedProcess:
    """The CLI in its own process (for what in-process calls cannot show: hangs, imports)."""
    env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "attnplan", *argv], capture_output=True, text=True, timeout=timeout, env=env)


def leftovers(folder: Path) -> list[str]:
    """Temporary files a failed write would leave behind."""
    return [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]


# -- 2. legal inputs the solvers could not handle --------------------------------------------

SHORT_SEGMENT = """operators: 1
robots:
  - {name: a, length: 5000, critical: [[4000, 4000.004]]}
  - {name: b, length: 5000, critical: [[4000, 4000.004]]}
"""


@pytest.mark.parametrize("solver", ["exact", "greedy"])
def test_three_decimals_at_5000_are_solved_exactly(tmp_path, capsys, solver):
    problem = write(tmp_path, "p.yaml", SHORT_SEGMENT)
    out = tmp_path / "plan.json"
    assert main(["solve", str(problem), "--solver", solver, "-o", str(out), "-q"]) == 0, capsys.readouterr().err
    plan = load_plan(out)
    assert plan.makespan == pytest.approx(5000.004, abs=1e-9) and plan.status == "optimal"
    stays = sorted(x for a in plan.attention for x in (a.start, a.end))
    assert stays == pytest.approx([4000.0, 4000.004, 4000.004, 4000.008], abs=1e-9)
    assert main(["check", str(problem), str(out)]) == 0


def test_microsecond_data_are_solved_exactly_by_cp_sat():
    from attnplan.io import problem_from_data
    from attnplan.planning.planner import solve

    # Rounded up to milliseconds these stays would each take 1 ms: CP-SAT must use finer units.
    problem = problem_from_data({"operators": 1, "robots": [
        {"name": "a", "length": 3e-6, "critical": [[1e-6, 2e-6]]},
        {"name": "b", "length": 5e-6, "critical": [[1e-6, 2.5e-6]]},
    ]})
    plan = solve(problem, "exact", time_limit=5)
    assert plan.makespan == pytest.approx(5e-6, rel=1e-9) and plan.status == "optimal"


def test_zero_length_robots_round_trip_through_every_solver(tmp_path, capsys):
    problem = write(tmp_path, "p.yaml", "operators: 1\nrobots:\n  - {name: still, length: 0}\n"
                    "  - {name: a, length: 5, critical: [[1, 2]]}\n  - {name: b, length: 5, critical: [[1, 2]]}\n")
    for solver in ("exact", "greedy", "auto", "lattice", "rrt"):
        out = tmp_path / f"{solver}.json"
        assert main(["solve", str(problem), "--solver", solver, "-o", str(out), "-q", "--time-limit", "5"]) == 0, solver
        plan = load_plan(out)
        assert plan.robots[0].length == 0 and plan.policies[0].breakpoints == ((0.0, 0.0),)
        assert plan.makespan == 6.0
        assert main(["check", str(problem), str(out)]) == 0, capsys.readouterr().out


@pytest.mark.filterwarnings("error")
def test_zero_length_robots_are_drawn(tmp_path):
    problem = write(tmp_path, "p.yaml", "operators: 1\nrobots: [{name: a, length: 0}, {name: b, length: 0}, {name: c, length: 0}]\n")
    plan = tmp_path / "plan.json"
    assert main(["solve", str(problem), "-o", str(plan), "-q"]) == 0
    for name in ("plan.png", "plan.gif"):
        assert main(["show", str(plan), "-o", str(tmp_path / name), "-q"]) == 0
        assert (tmp_path / name).stat().st_size > 1000


def test_start_equal_to_goal_on_a_safe_cell_round_trips(tmp_path, capsys):
    scenario = write(tmp_path, "s.yaml", "operators: 1\nworkspace: {width: 4, height: 3, dangerous: [[2, 0, 2, 2]]}\n"
                     "robots:\n  - {name: a, start: [0, 0], goal: [0, 0]}\n  - {name: b, start: [0, 1], goal: [3, 1]}\n")
    out = tmp_path / "plan.json"
    assert main(["solve", str(scenario), "-o", str(out), "-q"]) == 0
    assert load_plan(out).robots[0].length == 0
    assert main(["check", str(scenario), str(out)]) == 0, capsys.readouterr()


def test_start_equal_to_goal_on_a_dangerous_cell_is_solved(tmp_path, capsys):
    scenario = write(tmp_path, "s.yaml", "operators: 1\nworkspace: {width: 4, height: 3, dangerous: [[2, 0, 2, 2]]}\n"
                     "robots:\n  - {name: a, start: [2, 1], goal: [2, 1]}\n  - {name: b, start: [0, 1], goal: [3, 1]}\n")
    out = tmp_path / "plan.json"
    assert main(["solve", str(scenario), "-o", str(out), "-q"]) == 0, capsys.readouterr().err
    assert main(["check", str(scenario), str(out)]) == 0


OUT_OF_RANGE = {
    "length 1e308": ("robots: [{name: a, length: 1.0e+308}]", "robots[0] (a): length: 1e+308 is outside the supported range"),
    "length 1e-300": ("robots: [{name: a, length: 1.0e-300}]", "robots[0] (a): length: 1e-300 is outside the supported range"),
    "speed 1e-12": ("robots: [{name: a, length: 10, speed: 1.0e-12}]", "robots[0] (a): speed: 1e-12 is outside the supported range"),
    "slow travel": ("robots: [{name: a, length: 2000, speed: 1.0e-6}]", "length / speed (its travel time): 2e+09"),
    "switch 1e300": ("switch_time: 1.0e+300\nrobots: [{name: a, length: 10}]", "switch_time: 1e+300 is outside the supported range"),
    "tiny stay": ("robots: [{name: a, length: 10, critical: [[1, 1.0000001]]}]", "critical[0]: segment [1, 1] takes 1e-07 s"),
    "stay lost in the mission": (
        "robots: [{name: a, length: 1.0e+9, critical: [[1, 2]]}, {name: b, length: 1.0e+9}]",
        "robots[0] (a): critical[0]: a stay of 1 s is outside the supported range",
    ),
}


@pytest.mark.parametrize("case", sorted(OUT_OF_RANGE))
def test_numbers_outside_the_supported_range_are_refused(tmp_path, capsys, case):
    body, expected = OUT_OF_RANGE[case]
    problem = write(tmp_path, "p.yaml", f"operators: 1\n{body}\n")
    out = tmp_path / "plan.json"
    assert main(["solve", str(problem), "-o", str(out)]) == 2
    line = one_line_error(capsys)
    assert f"{problem}: " in line and expected in line, line
    assert "supported range" in line and not out.exists()


def test_grid_speeds_keep_every_route_in_the_supported_range(tmp_path, capsys):
    body = "operators: 1\nworkspace: {width: 6, height: 3, dangerous: [[2, 0, 3, 2]]}\nrobots:\n  - {name: a, start: [0, 0], goal: [5, 0], speed: %s}\n"
    # The old code solved this and wrote a plan with stays of 5e-10 s that nothing could load.
    assert main(["solve", str(write(tmp_path, "fast.yaml", body % "1.0e+9")), "-q"]) == 2
    assert "robots[0] (a): speed: 1e+09 is outside the supported range on this 6 x 3 grid" in one_line_error(capsys)
    scenario = write(tmp_path, "ok.yaml", body % "5.0e+5")
    out = tmp_path / "plan.json"
    assert main(["solve", str(scenario), "-o", str(out), "-q"]) == 0
    assert main(["check", str(scenario), str(out)]) == 0


@pytest.mark.parametrize("value", [str(10**41), "1.0e+20"])
def test_huge_operator_counts_are_refused(tmp_path, capsys, value):
    problem = write(tmp_path, "p.yaml", f"operators: {value}\nrobots: [{{name: a, length: 10, critical: [[1, 2]]}}]\n")
    assert main(["solve", str(problem), "-q"]) == 2
    assert "operators: must be at most 1,000,000" in one_line_error(capsys)


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
@pytest.mark.parametrize("digits, expected", [(400, "length: must be a finite number, not 1e+400"), (5000, "Exceeds the limit (4300 digits)")])
def test_whole_numbers_of_hundreds_of_digits_are_refused(tmp_path, capsys, suffix, digits, expected):
    data = '{"operators": 1, "robots": [{"name": "a", "length": 1%s}]}' % ("0" * digits)
    problem = write(tmp_path, f"p{suffix}", data)
    assert main(["solve", str(problem), "-q"]) == 2
    line = one_line_error(capsys)
    assert f"{problem}: " in line and expected in line, line


def test_a_tree_with_a_huge_number_is_refused(tmp_path, capsys):
    from attnplan.io import load_tree

    tree = write(tmp_path, "tree.json", '{"format": "attnplan.tree/1", "robots": ["a"], "nodes": [[1%s]], "parents": [-1]}' % ("0" * 400))
    with pytest.raises(InputError, match="nodes: must be lists of 1 numbers"):
        load_tree(tree)


def test_exponents_without_a_dot_or_sign_are_numbers(tmp_path):
    problem = load_problem(write(tmp_path, "p.yaml", "operators: 1\nrobots: [{name: a, length: 1e3, critical: [[2.5e2, 5E2]]}]\n"))
    assert problem.robots[0].length == 1000.0 and problem.robots[0].critical == ((250.0, 500.0),)


# -- 3. malformed inputs ----------------------------------------------------------------------


def _nested(kind: str) -> str:
    deep = "[" * 5000 + "]" * 5000
    return f'{{"operators": 1, "robots": {deep}}}' if kind == "json" else f"operators: 1\nrobots: {deep}\n"


@pytest.mark.parametrize("kind", ["yaml", "json"])
def test_deep_nesting_is_bad_input_for_solve_and_check(tmp_path, capsys, kind):
    deep = write(tmp_path, f"deep.{kind}", _nested(kind))
    assert main(["solve", str(deep), "-q"]) == 2
    assert f"{deep}: invalid {kind.upper()}: nested" in one_line_error(capsys)
    # For check, exit 1 would mean "invalid plan": a file that cannot be read is exit 2.
    assert main(["check", str(FIGURE4), str(deep)]) == 2
    assert "nested" in one_line_error(capsys)


def test_complex_mapping_keys_are_refused(tmp_path, capsys):
    problem = write(tmp_path, "p.yaml", "operators: 1\nrobots: [{name: a, length: 10}]\n? [a, b]\n: 1\n")
    assert main(["solve", str(problem), "-q"]) == 2
    assert "a key must be a name, not a list (line 3" in one_line_error(capsys)


def test_merge_keys_are_supported_and_duplicates_still_refused(tmp_path, capsys):
    problem = load_problem(write(tmp_path, "p.yaml", "operators: 1\nrobots:\n"
                                 "  - &base {name: a, length: 10, critical: [[1, 2]]}\n"
                                 "  - <<: *base\n    name: b\n"
                                 "  - {<<: *base, name: c, length: 12}\n"))
    assert [(r.name, r.length, r.critical) for r in problem.robots] == [
        ("a", 10.0, ((1.0, 2.0),)), ("b", 10.0, ((1.0, 2.0),)), ("c", 12.0, ((1.0, 2.0),))
    ]
    twice = write(tmp_path, "twice.yaml", "operators: 1\nrobots:\n  - &base {name: a, length: 10}\n"
                  "  - <<: *base\n    name: b\n    name: c\n")
    assert main(["solve", str(twice), "-q"]) == 2
    assert "duplicate key 'name'" in one_line_error(capsys)


@pytest.mark.parametrize("name", ["a\\nb", "tab\\there", "bidi\\u202eflip", "bell\\a"])
def test_control_characters_in_names_are_refused(tmp_path, capsys, name):
    problem = write(tmp_path, "p.yaml", f'operators: 1\nrobots: [{{name: "{name}", length: 10}}]\n')
    assert main(["solve", str(problem), "-q"]) == 2
    line = one_line_error(capsys)
    assert "robots[0]: name:" in line and "control character" in line


def test_a_map_larger_than_the_cell_limit_is_refused_from_its_header(tmp_path, capsys):
    (tmp_path / "huge.map").write_text("type octile\nheight 100000\nwidth 100000\nmap\n" + "." * 100 + "\n")
    scenario = write(tmp_path, "s.yaml", "operators: 1\nworkspace: {map: huge.map}\nrobots: [{name: a, start: [0, 0], goal: [1, 0]}]\n")
    assert main(["solve", str(scenario), "-q"]) == 2
    assert "huge.map: header says 100000 x 100000 cells, which is too large (at most 67,108,864)" in one_line_error(capsys)


@pytest.mark.slow
def test_special_files_are_refused_before_reading(tmp_path):
    fifo = tmp_path / "pipe.map"
    os.mkfifo(fifo)
    for target, kind in ((fifo, "a named pipe (FIFO)"), ("/dev/zero", "a character device")):
        scenario = write(tmp_path, "s.yaml", f"operators: 1\nworkspace: {{map: {target}}}\nrobots: [{{name: a, start: [0, 0], goal: [1, 0]}}]\n")
        result = run("solve", str(scenario), "-q", timeout=60)  # the old code hung or ran out of memory here
        assert result.returncode == 2 and result.stderr.strip() == f"attnplan: {target}: is {kind}, not a map file"
    problem_fifo = tmp_path / "problem.yaml"
    os.mkfifo(problem_fifo)
    result = run("check", str(problem_fifo), str(FIGURE4), timeout=60)
    assert result.returncode == 2 and "is a named pipe (FIFO), not a file" in result.stderr


def test_reads_are_bounded(tmp_path):
    big = tmp_path / "big.yaml"
    big.write_text("x" * 100)
    with pytest.raises(InputError, match="is 100 bytes; at most 99 are read"):
        read_bytes(big, limit=99)
    assert read_bytes(big, limit=100) == b"x" * 100


def test_pipes_are_read_only_when_asked(tmp_path):
    read_end, write_end = os.pipe()
    os.write(write_end, b"s3cret\n")
    os.close(write_end)
    try:
        path = f"/proc/self/fd/{read_end}"
        with pytest.raises(InputError, match="is a named pipe"):
            read_bytes(path)
        assert read_bytes(path, "secret file", pipes=True) == b"s3cret\n"  # as from --secret-file <(...)
    finally:
        os.close(read_end)


def test_show_draws_names_as_written(tmp_path, capsys):
    problem = write(tmp_path, "p.yaml", 'operators: 1\nrobots:\n  - {name: "$\\\\frac$", length: 10, critical: [[2, 4]]}\n'
                    '  - {name: "b$", length: 10, critical: [[2, 4]]}\n')
    plan = tmp_path / "plan.json"
    assert main(["solve", str(problem), "-o", str(plan), "-q"]) == 0
    assert load_plan(plan).robots[0].name == "$\\frac$"
    figure = tmp_path / "plan.png"
    assert main(["show", str(plan), "-o", str(figure), "-q"]) == 0, capsys.readouterr().err
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("stats, field", [
    ({"time_saved": "a lot"}, "stats: time_saved: must be a number"),
    ({"makespan_without_replanning": [1]}, "stats: makespan_without_replanning: must be a number"),
    ({"replan": 3}, "stats: replan: must be a text"),
    ({"robots": [1, 2]}, "stats: robots: must map robot names"),
    ({"before": {"format": "attnplan.plan/1"}}, "stats.before: missing key"),
])
def test_show_refuses_malformed_stats_items(tmp_path, capsys, stats, field):
    plan = tmp_path / "plan.json"
    assert main(["solve", str(FIGURE4), "-o", str(plan), "-q"]) == 0
    data = json.loads(plan.read_text())
    data["stats"].update(stats)
    plan.write_text(json.dumps(data))
    figure = tmp_path / "plan.png"
    assert main(["show", str(plan), "-o", str(figure)]) == 2
    line = one_line_error(capsys)
    assert f"{plan}" in line and field in line, line
    assert not figure.exists()


def test_the_robot_radius_of_a_plan_round_trips(tmp_path, capsys):
    import dataclasses

    from attnplan.io import write_plan

    plan_file = tmp_path / "plan.json"
    assert main(["solve", str(FIGURE4), "-o", str(plan_file), "-q"]) == 0
    assert "robot_radius" not in json.loads(plan_file.read_text())  # plans without bodies unchanged
    write_plan(dataclasses.replace(load_plan(plan_file), robot_radius=0.35), plan_file)
    assert load_plan(plan_file).robot_radius == 0.35
    data = json.loads(plan_file.read_text())
    data["robot_radius"] = -1
    plan_file.write_text(json.dumps(data))
    assert main(["check", str(FIGURE4), str(plan_file)]) == 2
    assert "robot_radius: must be > 0, not -1" in one_line_error(capsys)


def test_plan_cells_and_operators_beyond_any_grid_are_refused(tmp_path, capsys):
    scenario = write(tmp_path, "s.yaml", "operators: 1\nworkspace: {width: 3, height: 1}\nrobots: [{name: a, start: [0, 0], goal: [2, 0]}]\n")
    plan = tmp_path / "plan.json"
    assert main(["solve", str(scenario), "-o", str(plan), "-q"]) == 0
    data = json.loads(plan.read_text())
    data["robots"][0]["path"][0] = [10**400, 0]  # the old code drew this: OverflowError
    plan.write_text(json.dumps(data))
    assert main(["show", str(plan), "-o", str(tmp_path / "plan.png")]) == 2
    assert "robots[0] (a): path[0]: must be at most 67,108,864" in one_line_error(capsys)


# -- 4. output files --------------------------------------------------------------------------


def test_output_refuses_a_fifo_without_opening_it(tmp_path, capsys):
    fifo = tmp_path / "plan.json"
    os.mkfifo(fifo)
    assert main(["solve", str(FIGURE4), "-o", str(fifo), "-q"]) == 2
    assert "is a named pipe (FIFO); refusing to replace it" in one_line_error(capsys)
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and leftovers(tmp_path) == []
    link = tmp_path / "link.json"  # a link is followed, and what it names is judged
    link.symlink_to(fifo)
    assert main(["solve", str(FIGURE4), "-o", str(link), "-q"]) == 2
    assert f"{link}: is a named pipe (FIFO)" in one_line_error(capsys)
    assert link.is_symlink() and stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_output_refuses_a_device_node(tmp_path, capsys):
    node = tmp_path / "null"
    try:
        os.mknod(node, stat.S_IFCHR | 0o666, os.makedev(1, 3))  # /dev/null's numbers, in tmp only
    except (PermissionError, OSError) as exc:
        pytest.skip(f"cannot create a device node here: {exc}")
    assert main(["generate", "--robots", "2", "--operators", "1", "--size", "8x8", "-o", str(node), "-q"]) == 2
    assert "is a character device; refusing to replace it" in one_line_error(capsys)
    assert stat.S_ISCHR(os.lstat(node).st_mode) and leftovers(tmp_path) == []


def test_output_refuses_read_only_files_and_folders(tmp_path, capsys):
    kept = tmp_path / "plan.json"
    kept.write_text("mine")
    kept.chmod(0o444)
    assert main(["solve", str(FIGURE4), "-o", str(kept), "-q"]) == 2
    assert "is read-only; refusing to replace it" in one_line_error(capsys)
    assert kept.read_text() == "mine"
    folder = tmp_path / "folder"
    folder.mkdir()
    assert main(["solve", str(FIGURE4), "-o", str(folder), "-q"]) == 2
    assert "is a directory" in one_line_error(capsys)
    assert leftovers(tmp_path) == []


def test_plan_and_tree_cannot_share_a_file(tmp_path, capsys):
    out = tmp_path / "out.json"
    assert main(["solve", str(FIGURE4), "--solver", "rrt", "--samples", "200", "-o", str(out), "--save-tree", str(out), "-q"]) == 2
    assert "is also the plan file (-o)" in one_line_error(capsys) and not out.exists()


def test_output_keeps_the_mode_of_a_replaced_file(tmp_path):
    secret = tmp_path / "plan.json"
    secret.write_text("old")
    secret.chmod(0o600)
    assert main(["solve", str(FIGURE4), "-o", str(secret), "-q"]) == 0
    assert stat.S_IMODE(os.stat(secret).st_mode) == 0o600 and load_plan(secret).makespan == 69.0
    fresh = tmp_path / "fresh.json"
    old_mask = os.umask(0o027)
    try:
        write_atomic(fresh, lambda handle: handle.write("{}"))
    finally:
        os.umask(old_mask)
    assert stat.S_IMODE(os.stat(fresh).st_mode) == 0o640


def test_output_through_a_symlink_replaces_its_target(tmp_path):
    target = tmp_path / "plans" / "latest-target.json"
    target.parent.mkdir()
    target.write_text("old")
    target.chmod(0o640)
    link = tmp_path / "latest.json"
    link.symlink_to(target)
    assert main(["solve", str(FIGURE4), "-o", str(link), "-q"]) == 0
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert load_plan(target).makespan == 69.0 and stat.S_IMODE(os.stat(target).st_mode) == 0o640
    assert leftovers(tmp_path) == [] and leftovers(target.parent) == []


def test_a_full_disk_is_one_line_and_leaves_no_temporary_file(tmp_path, capsys, monkeypatch):
    existing = tmp_path / "plan.json"
    existing.write_text("previous plan")

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    assert main(["solve", str(FIGURE4), "-o", str(existing), "-q"]) == 2
    assert one_line_error(capsys) == f"attnplan: {existing}: cannot write: no space left on the device; nothing was written"
    assert existing.read_text() == "previous plan" and leftovers(tmp_path) == []


@pytest.mark.slow
def test_a_really_full_disk(tmp_path):
    """The same on a 64 KiB tmpfs filled to the brim (root only; skipped elsewhere)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        filler = disk / "filler"
        with open(filler, "wb", buffering=0) as handle:
            try:
                while True:
                    handle.write(b"\0" * 4096)
            except OSError:
                pass
        result = run("solve", str(FIGURE4), "-o", str(disk / "plan.json"), "-q")
        assert result.returncode == 2, result.stderr
        assert result.stderr.strip() == f"attnplan: {disk / 'plan.json'}: cannot write: no space left on the device; nothing was written"
        assert sorted(p.name for p in disk.iterdir()) == ["filler"]
    finally:
        subprocess.run(["umount", str(disk)], check=True)


# -- 7. house-keeping: imports and exit codes -------------------------------------------------


@pytest.mark.slow
def test_the_cli_and_check_import_no_solver_and_no_plotting(tmp_path):
    plan = tmp_path / "plan.json"
    assert main(["solve", str(FIGURE4), "-o", str(plan), "-q"]) == 0
    # numpy too: a plain problem needs none of it (about half of the start-up time otherwise)
    heavy = "{'ortools', 'numba', 'matplotlib', 'plotly', 'numpy'}"
    code = (
        "import sys, attnplan.cli\n"
        f"print(sorted({{m.split('.')[0] for m in sys.modules}} & {heavy}))\n"
        f"attnplan.cli.main(['check', {str(FIGURE4)!r}, {str(plan)!r}])\n"
        f"print(sorted({{m.split('.')[0] for m in sys.modules}} & {heavy}))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(SRC))
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    lines = result.stdout.strip().splitlines()
    assert lines[0] == "[]" and "valid plan" in lines[1] and lines[2] == "[]", result.stdout


def test_cli_names_match_the_registries():
    from attnplan.planning.planner import SOLVERS
    from attnplan.planning.replan import REPLAN_MODES

    assert sorted(cli.SOLVER_NAMES) == sorted(SOLVERS) and cli.REPLAN_MODES == REPLAN_MODES


def test_readme_lists_every_exit_code():
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("| exit code | meaning |"):].split("\n\n", 1)[0]
    table = {int(code) for code in re.findall(r"^\| *(\d+) *\|", section, flags=re.MULTILINE)}
    assert table == set(EXIT_CODES)
    used = {int(code) for code in re.findall(r"\b(?:return|exit_code =) (\d+)\b", (SRC / "attnplan" / "cli.py").read_text())}
    assert used <= set(EXIT_CODES)


@pytest.mark.slow
def test_a_reader_that_stops_early_is_no_error(tmp_path):
    many = write(tmp_path, "many.yaml", "operators: 1\nrobots:\n" + "".join(f"  - {{name: r{i}, length: 10}}\n" for i in range(5000)))
    env = dict(os.environ, PYTHONPATH=str(SRC))
    # `attnplan solve ... --table | head -1`: the table (300 kB) outgrows the pipe, the reader is gone.
    with subprocess.Popen([sys.executable, "-m", "attnplan", "solve", str(many), "--solver", "greedy", "--table"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env) as process:
        assert process.stdout.readline().startswith(b"robot")
        process.stdout.close()
        assert process.wait(timeout=120) == 0
        assert process.stderr.read() == b""


def test_an_unexpected_error_is_one_line_with_exit_4(tmp_path, capsys, monkeypatch):
    def broken(path):
        raise TypeError("something nobody expected")

    monkeypatch.setattr(cli, "load_problem", broken)
    monkeypatch.delenv("ATTNPLAN_DEBUG", raising=False)
    assert main(["check", str(FIGURE4), str(FIGURE4)]) == 4
    assert "internal error: TypeError: something nobody expected; please report this bug" in one_line_error(capsys)


# -- every malformed file is an InputError ----------------------------------------------------

_ODD_VALUES = [None, True, -1, 0, 1, 2**70, 10**400, 1.5, -0.0, 1e300, "x", "", "a\nb", [], {}, [1], [1, 2], [[1, 2]],
               {"a": 1}, [[0, 0]], [1, 2, 3], "r1"]


def _mutated(data, rng):
    """``data`` with one to three values replaced by odd ones, or removed."""
    import copy

    data = copy.deepcopy(data)
    for _ in range(rng.randint(1, 3)):
        container, key = None, None
        node = data
        while isinstance(node, (dict, list)) and node and (container is None or rng.random() < 0.7):
            container = node
            key = rng.choice(list(node)) if isinstance(node, dict) else rng.randrange(len(node))
            node = node[key]
        if container is None:
            continue
        if rng.random() < 0.8:
            container[key] = copy.deepcopy(rng.choice(_ODD_VALUES))
        else:
            del container[key]
    return data


def test_mutated_problems_and_plans_give_one_line_input_errors(tmp_path):
    import random

    from attnplan.check import check_plan
    from attnplan.io import plan_from_data, plan_to_data, problem_from_data

    problem = load_problem(FIGURE4)
    plan_file = tmp_path / "plan.json"
    assert main(["solve", str(FIGURE4), "-o", str(plan_file), "-q"]) == 0
    plan = json.loads(plan_file.read_text())
    problems = [
        {"operators": 1, "switch_time": 0.5, "robots": [{"name": "r1", "length": 60, "speed": 1, "critical": [[10, 15], [40, 48]]}]},
        {"operators": 1, "workspace": {"width": 8, "height": 4, "obstacles": [[3, 0, 3, 2]], "dangerous": [[5, 0, 6, 3]]},
         "robots": [{"name": "a", "start": [0, 0], "goal": [7, 3]}, {"name": "b", "length": 10, "critical": [[1, 2]]}]},
    ]
    rng = random.Random(11)
    for _ in range(1500):
        kind = rng.randrange(3)
        data = _mutated(plan if kind == 0 else problems[kind - 1], rng)
        try:
            if kind == 0:
                check_plan(problem, plan_from_data(data, "plan.json"))  # the checker must cope with any loaded plan
            else:
                problem_from_data(data, "p.yaml")
        except InputError as exc:
            assert "\n" not in str(exc) and str(exc).startswith(("plan.json", "p.yaml")), str(exc)
    assert plan_to_data(load_plan(plan_file))["makespan"] == 69.0
