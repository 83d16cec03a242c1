"""Experiment sweeps: configuration, the results store, engines, resuming, reports.

Tiny grids and instant solvers, so the whole module runs in well under a minute; the dask
tests start one LocalCluster for the module.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from PIL import Image
import yaml

from attnplan.cli import main
from attnplan.errors import InputError
from attnplan.experiments.engines import run_dask, run_local
from attnplan.experiments.report import savings_table, summarize
from attnplan.experiments.store import APPLICATION_ID, open_store
from attnplan.experiments.sweep import (
    execute_run, expand_runs, load_sweep, resolve_config, run_sweep, sweep_from_data,
)
from attnplan.io import load_problem, plan_from_data
from attnplan.check import check_plan

EXAMPLES = Path(__file__).parents[2] / "examples"

# Exact with one CP-SAT worker and greedy are reproducible on runs that end before their time
# limit, which these tiny ones do; sipp's loop runs to the end whatever the clock says. The
# machinery is tested with the paper's robots, without bodies (quicker; test_sweep_bodies.py
# has sweeps with bodies, the default).
SMALL = {
    "name": "small",
    "generator": {"size": "12x12", "collisions": False},
    "robots": [2, 3],
    "operators": [1, 2],
    "solvers": ["exact", "greedy"],
    "replan": ["none", "sipp"],
    "seeds": [1, 2],
    "time_limit": 2,
}


def write_config(folder: Path, data: dict, name: str = "sweep.yaml") -> Path:
    path = folder / name
    path.write_text(yaml.safe_dump(data))
    return path


def stored_rows(db: Path) -> list[tuple]:
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as connection:
        return connection.execute("SELECT key, status, makespan, lower_bound, plan_hash, finished_at FROM runs ORDER BY key").fetchall()


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    return err


# -- configuration -------------------------------------------------------------------------
def test_the_issue_example_expands_to_16_runs_with_distinct_stable_keys(tmp_path):
    config = {"name": "mini", "generator": {"size": "30x30"}, "robots": [2, 4], "operators": [1, 2],
              "solvers": ["exact", "greedy"], "seeds": [1, 2], "time_limit": 5}
    runs = expand_runs(load_sweep(write_config(tmp_path, config)))
    assert len(runs) == 16
    assert len({r.key for r in runs}) == 16
    assert [r.key for r in runs] == [r.key for r in expand_runs(load_sweep(write_config(tmp_path, config)))]
    # Settings are part of the key, the sweep's name is not (sweeps share finished runs).
    longer = expand_runs(load_sweep(write_config(tmp_path, {**config, "time_limit": 6})))
    renamed = expand_runs(load_sweep(write_config(tmp_path, {**config, "name": "other"})))
    assert not {r.key for r in runs} & {r.key for r in longer}
    assert {r.key for r in runs} == {r.key for r in renamed}


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"robotz": [2]}, "unknown key 'robotz' (did you mean 'robots'?)"),
        ({"robots": "two"}, "robots: must be a non-empty list of whole numbers"),
        ({"robots": [2, "x"]}, "robots[1]: must be a whole number"),
        ({"operators": []}, "operators: must be a non-empty list"),
        ({"solvers": ["exact", "simplex"]}, "solvers[1]: unknown 'simplex'"),
        ({"replan": ["teleport"]}, "replan[0]: unknown 'teleport'"),
        ({"time_limit": -1}, "time_limit: must be > 0, not -1"),
        ({"time_limit": "fast"}, "time_limit: must be a number, not the text 'fast'"),
        ({"exact_workers": 0}, "exact_workers: must be >= 1, not 0"),
        ({"robots": [2.5]}, "robots[0]: must be a whole number, not the number 2.5"),
        ({"generator": {"size": "big"}}, "generator.size: must be WIDTHxHEIGHT"),
        ({"generator": {"size": "12x12", "holes": 3}}, "generator: unknown key 'holes'"),
        ({"generator": {"size": "12x12", "dangerous": -1}}, "generator.dangerous: must be >= 0, not -1"),
        ({"replan": ["paper"]}, "replan: replan 'paper' always schedules with Attention RRT*"),
        ({"seeds": {"start": 0}}, "seeds: a mapping must be {start: S, count: N}"),
    ],
)
def test_config_errors_exit_2_with_one_line_naming_file_and_key(tmp_path, capsys, change, named):
    path = write_config(tmp_path, {**SMALL, **change})
    assert main(["experiment", "sweep", str(path), "--db", str(tmp_path / "r.sqlite")]) == 2
    err = one_error_line(capsys)
    assert str(path) in err and named in err, err
    assert not (tmp_path / "r.sqlite").exists()


def test_missing_name_and_both_sources_are_errors(tmp_path):
    with pytest.raises(InputError, match="name: required"):
        sweep_from_data({k: v for k, v in SMALL.items() if k != "name"}, tmp_path / "c.yaml")
    with pytest.raises(InputError, match="exactly one of 'generator'"):
        sweep_from_data({**SMALL, "scenarios": ["a.yaml"]}, tmp_path / "c.yaml")


def test_shipped_table1_config_expresses_the_papers_protocol():
    config = load_sweep(resolve_config("table1"))
    runs = expand_runs(config)
    assert config.robots == (2, 4, 8) and config.operators == (1, 2, 4, 8) and config.size == (40, 40)
    assert len(config.seeds) == 10
    assert {(m.solver, m.replan) for m in config.methods} == {
        ("rrt", "none"), ("exact", "none"), ("rrt", "paper"), ("exact", "sipp"), ("exact", "joint")}
    assert len(runs) == 3 * 4 * 10 * 5


def test_scenario_files_with_an_operator_override(tmp_path):
    config = sweep_from_data(
        {"name": "files", "scenarios": [str(EXAMPLES / "figure4.yaml")], "operators": [1, 2], "solvers": ["greedy", "exact"]},
        tmp_path / "c.yaml",
    )
    runs = expand_runs(config)
    assert len(runs) == 4 and {r.scenario["operators"] for r in runs} == {1, 2}
    for spec in runs:
        row = execute_run(spec)
        assert row["status"] in ("optimal", "feasible"), row.get("error")
        problem = load_problem(EXAMPLES / "figure4.yaml")
        plan = plan_from_data(json.loads(row["plan"]))
        assert plan.operators == spec.scenario["operators"]
        if plan.operators == problem.operators:
            assert check_plan(problem, plan) == []


def test_scenario_files_without_workspace_refuse_replanning(tmp_path):
    config = sweep_from_data(
        {"name": "files", "scenarios": [str(EXAMPLES / "figure4.yaml")], "solvers": ["greedy"], "replan": ["joint"]},
        tmp_path / "c.yaml",
    )
    with pytest.raises(InputError, match="has no workspace, so only replan 'none'"):
        expand_runs(config)


# -- runs, failures -------------------------------------------------------------------------
def test_a_failing_run_is_stored_as_failed_with_its_message(tmp_path):
    # No operator for robots whose routes cross danger: infeasible. A 3x3 grid cannot hold
    # robots whose routes cross a dangerous region: the generator gives up.
    config = sweep_from_data({**SMALL, "operators": [0], "solvers": ["greedy"], "replan": ["none"], "seeds": [1]}, tmp_path / "c.yaml")
    tiny = sweep_from_data({**SMALL, "generator": {"size": "3x3", "dangerous": 0, "collisions": False}, "robots": [2], "operators": [1],
                            "solvers": ["greedy"], "replan": ["none"], "seeds": [1]}, tmp_path / "c.yaml")
    with open_store(tmp_path / "r.sqlite") as store:
        outcome = run_sweep(config, store, workers=1)
        outcome_tiny = run_sweep(tiny, store, workers=1)
        runs = store.runs()
    assert outcome.failed == 2 and outcome_tiny.failed == 1
    messages = sorted(r.error for r in runs)
    assert all(r.status == "failed" and r.plan is None for r in runs)
    assert messages[0].startswith("InfeasibleError") and messages[-1].startswith("InputError: generate: could not place 2 robots")
    # Failures are results: not retried unless asked, and a retry replaces the failed row.
    with open_store(tmp_path / "r.sqlite") as store:
        assert run_sweep(config, store, workers=1).skipped == 2
        again = run_sweep(config, store, workers=1, retry_failed=True)
        assert (again.skipped, again.stored, again.failed) == (0, 2, 2)
        assert store.count() == 3


# -- engines agree -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def dask_cluster():
    import distributed  # dask[distributed], a dependency of attnplan

    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                      scheduler_kwargs={"dashboard_address": ":0"})
    yield cluster
    cluster.close()


@pytest.mark.slow
def test_local_and_dask_store_the_same_results(tmp_path, dask_cluster):
    config = sweep_from_data(SMALL, tmp_path / "c.yaml")
    results = {}
    for engine, options in (("local", {"workers": 2}), ("dask", {"scheduler": dask_cluster.scheduler_address})):
        with open_store(tmp_path / f"{engine}.sqlite") as store:
            outcome = run_sweep(config, store, engine=engine, **options)
            assert outcome.total == outcome.stored == 32 and outcome.failed == 0
        results[engine] = [row[:5] for row in stored_rows(tmp_path / f"{engine}.sqlite")]
    assert results["local"] == results["dask"]
    assert len(results["local"]) == 32


@pytest.mark.slow
def test_dask_starts_its_own_local_cluster(tmp_path):
    config = sweep_from_data({**SMALL, "robots": [2], "operators": [1], "replan": ["none"]}, tmp_path / "c.yaml")
    rows = []
    run_dask(execute_run, expand_runs(config), rows.append, workers=2)
    serial = [execute_run(spec) for spec in expand_runs(config)]
    assert sorted((r["key"], r["plan_hash"]) for r in rows) == sorted((r["key"], r["plan_hash"]) for r in serial)


def test_engines_reject_options_of_the_other_engine(tmp_path):
    with pytest.raises(InputError, match="a scheduler address applies to the dask engine only"):
        run_local(execute_run, [], print, scheduler="tcp://localhost:8786")
    with pytest.raises(InputError, match="a number of worker processes sets the size of a local dask cluster"):
        run_dask(execute_run, [], print, workers=2, scheduler="tcp://localhost:8786")


@pytest.mark.slow
def test_unreachable_scheduler_is_a_one_line_error(tmp_path, capsys):
    path = write_config(tmp_path, {**SMALL, "robots": [2], "operators": [1], "solvers": ["greedy"], "replan": ["none"], "seeds": [1]})
    code = main(["experiment", "sweep", str(path), "--db", str(tmp_path / "r.sqlite"), "--engine", "dask",
                 "--scheduler", "tcp://127.0.0.1:9", "-q"])
    assert code == 1
    assert "cannot reach the dask scheduler tcp://127.0.0.1:9" in one_error_line(capsys)


# -- resuming --------------------------------------------------------------------------------
# 300 runs of a few milliseconds: long enough (seconds) to stop the sweep midway reliably.
MANY = {**SMALL, "robots": [2, 3], "operators": [1, 2, 3], "replan": ["none"], "seeds": {"start": 0, "count": 10}, "time_limit": 2}


def start_sweep(config: Path, db: Path) -> subprocess.Popen:
    # A session of its own, so the signal reaches the sweep and its workers as a terminal's would.
    return subprocess.Popen(
        [sys.executable, "-m", "attnplan", "experiment", "sweep", str(config), "--db", str(db), "--workers", "2", "-q"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )


def wait_until_stored(db: Path, process: subprocess.Popen, at_least: int, timeout: float = 60.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and process.poll() is None:
        try:
            count = len(stored_rows(db))
        except sqlite3.Error:  # not created yet, or mid-creation
            count = 0
        if count >= at_least:
            return count
        time.sleep(0.005)
    raise AssertionError(f"the sweep stored fewer than {at_least} runs (exit {process.poll()})")


@pytest.mark.slow
@pytest.mark.parametrize("stop", [signal.SIGKILL, signal.SIGINT])
def test_a_stopped_sweep_resumes_and_stores_every_run_exactly_once(tmp_path, capsys, stop):
    config = write_config(tmp_path, MANY)
    total = len(expand_runs(load_sweep(config)))
    db = tmp_path / "r.sqlite"
    process = start_sweep(config, db)
    try:
        wait_until_stored(db, process, at_least=10)
        os.killpg(process.pid, stop)
        _, err = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    before = stored_rows(db)
    assert 10 <= len(before) < total, "the sweep finished before it could be stopped; make MANY larger"
    if stop == signal.SIGINT:
        assert process.returncode == 130
        line = err.strip().splitlines()[-1]
        assert line == f"attnplan: interrupted; {len(before)} of {total} runs are stored in {db}; run the same command again to resume"
    else:
        assert process.returncode == -signal.SIGKILL
    assert main(["experiment", "sweep", str(config), "--db", str(db), "--workers", "2", "-q"]) == 0
    after = stored_rows(db)
    keys = [row[0] for row in after]
    assert len(after) == total and len(set(keys)) == total
    assert set(keys) == {r.key for r in expand_runs(load_sweep(config))}
    assert set(before) <= set(after), "a run stored before the stop changed or vanished"
    # A third run has nothing left to do.
    assert main(["experiment", "sweep", str(config), "--db", str(db), "--workers", "2"]) == 0
    assert f"{total} already stored, 0 new" in capsys.readouterr().out
    assert stored_rows(db) == after


# -- the database file ------------------------------------------------------------------------
def test_corrupt_and_foreign_databases_are_refused_with_one_line(tmp_path, capsys):
    config = write_config(tmp_path, {**SMALL, "robots": [2], "operators": [1], "solvers": ["greedy"], "replan": ["none"], "seeds": [1]})
    noise = tmp_path / "noise.sqlite"
    noise.write_bytes(os.urandom(4096))
    foreign = tmp_path / "foreign.sqlite"
    with sqlite3.connect(foreign) as connection:
        connection.execute("CREATE TABLE customers (id INTEGER PRIMARY KEY, name TEXT)")
    damaged = tmp_path / "damaged.sqlite"
    with open_store(damaged) as store:
        run_sweep(load_sweep(config), store, workers=1)
    with sqlite3.connect(damaged) as connection:
        connection.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    raw = bytearray(damaged.read_bytes())
    raw[100:] = os.urandom(len(raw) - 100)  # keep the header, scramble the pages
    damaged.write_bytes(bytes(raw))
    expected = {noise: "not an SQLite file", foreign: "an SQLite database of another program (tables customers)", damaged: "corrupt"}
    for path, message in expected.items():
        for argv in (["experiment", "sweep", str(config), "--db", str(path)], ["experiment", "report", "--db", str(path)]):
            assert main(argv) == 2
            err = one_error_line(capsys)
            assert err.startswith(f"attnplan: {path}: ") and message in err, err
    assert foreign.read_bytes()[:16] == b"SQLite format 3\x00"
    with sqlite3.connect(foreign) as connection:  # untouched
        assert connection.execute("PRAGMA application_id").fetchone()[0] == 0


def test_a_new_store_marks_itself(tmp_path):
    with open_store(tmp_path / "r.sqlite") as store:
        assert store.count() == 0
    with sqlite3.connect(tmp_path / "r.sqlite") as connection:
        assert connection.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
        assert connection.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    with pytest.raises(InputError, match="no such results database"):
        open_store(tmp_path / "missing.sqlite", create=False)


# -- report ------------------------------------------------------------------------------------
@pytest.mark.slow
def test_report_prints_tables_and_writes_files(tmp_path, capsys):
    config = write_config(tmp_path, {**SMALL, "robots": [2], "seeds": [1], "solvers": ["greedy"]})
    db = tmp_path / "r.sqlite"
    assert main(["experiment", "sweep", str(config), "--db", str(db), "-q", "--workers", "1"]) == 0
    capsys.readouterr()
    out_folder = tmp_path / "report"
    out_folder.mkdir()
    assert main(["experiment", "report", "--db", str(db), "--sweep", "small", "-o", str(out_folder)]) == 0
    out = capsys.readouterr().out
    assert "| 2 | 1 | greedy | 1 | 1 |" in out and "| 2 | 2 | greedy+sipp | 1 | 1 |" in out
    assert "## Time saved by re-planning" in out and "sipp over greedy" in out
    # The files hold what was printed: the same rows, as CSV too; the figures are real PNGs.
    summary = (out_folder / "summary.md").read_text()
    assert "| 2 | 1 | greedy | 1 | 1 |" in summary and "| 2 | 2 | greedy+sipp | 1 | 1 |" in summary
    rows = list(csv.DictReader((out_folder / "summary.csv").open()))
    assert {(r["robots"], r["operators"], r["solver"], r["replan"]) for r in rows} >= {("2", "1", "greedy", "none"), ("2", "2", "greedy", "sipp")}
    assert all(int(r["runs"]) == 1 and int(r["solved"]) == 1 for r in rows)
    savings = list(csv.DictReader((out_folder / "savings.csv").open()))
    assert [(r["robots"], r["operators"], r["runs_sipp_over_greedy"]) for r in savings] == [("2", "1", "1"), ("2", "2", "1")]
    assert all(float(r["savings_sipp_over_greedy"]) >= 0 for r in savings)
    for name in ("makespans.png", "savings.png"):
        with Image.open(out_folder / name) as image:
            assert image.format == "PNG" and image.size[0] > 300 and image.size[1] > 200, name
            assert len(image.convert("RGB").getcolors(1 << 20)) > 10, name  # drawn, not blank
    assert main(["experiment", "report", "--db", str(db), "--format", "csv"]) == 0
    assert capsys.readouterr().out.startswith("robots,operators,solver,replan,runs,solved")
    assert main(["experiment", "report", "--db", str(db), "--sweep", "nope"]) == 2
    assert "no sweep named 'nope'; stored: small" in one_error_line(capsys)
    assert main(["experiment", "report", "--db", str(tmp_path / "none.sqlite")]) == 2
    assert "no such results database" in one_error_line(capsys)


def test_summaries_count_failures_and_pair_savings(tmp_path):
    config = sweep_from_data({**SMALL, "robots": [2], "operators": [0, 1], "solvers": ["greedy"], "seeds": [1]}, tmp_path / "c.yaml")
    with open_store(tmp_path / "r.sqlite") as store:
        run_sweep(config, store, workers=1)
        runs = store.runs("small")
    groups = {(g.operators, g.replan): g for g in summarize(runs)}
    assert groups[(0, "none")].runs == 1 and groups[(0, "none")].solved == 0
    assert groups[(1, "none")].solved == 1
    rows = {(r.robots, r.operators): r for r in savings_table(runs)}
    mean, count = rows[(2, 1)].savings["sipp over greedy"]
    sipp = next(r for r in runs if r.operators == 1 and r.replan == "sipp")
    none = next(r for r in runs if r.operators == 1 and r.replan == "none")
    assert count == 1 and mean == pytest.approx(none.makespan - sipp.makespan, abs=1e-6)
    assert rows[(2, 0)].savings["sipp over greedy"][1] == 0


def test_samples_reach_rrt_runs(tmp_path):
    config = sweep_from_data({**SMALL, "robots": [2], "operators": [1], "solvers": ["rrt"], "replan": ["none"], "seeds": [1],
                              "samples": 300}, tmp_path / "c.yaml")
    row = execute_run(expand_runs(config)[0])
    assert row["status"] != "failed", row.get("error")
    assert json.loads(row["plan"])["stats"]["samples"] <= 300


# -- review fixes ------------------------------------------------------------------------------
TINY = {**SMALL, "robots": [2], "operators": [1], "solvers": ["greedy"], "replan": ["none"], "seeds": [1, 2], "time_limit": 1}


@pytest.mark.slow
def test_an_edited_config_under_the_same_name_reports_only_its_current_runs(tmp_path, capsys):
    db = tmp_path / "r.sqlite"
    first = write_config(tmp_path, {**TINY, "name": "mix", "generator": {"size": "12x12", "collisions": False}}, "a.yaml")
    second = write_config(tmp_path, {**TINY, "name": "mix", "generator": {"size": "16x16", "collisions": False}}, "b.yaml")
    for config in (first, second):
        assert main(["experiment", "sweep", str(config), "--db", str(db), "-q", "--workers", "1"]) == 0
    with open_store(db) as store:
        assert store.count() == 4  # the old configuration's runs stay stored
        current = store.runs("mix")
        everything = store.runs()
    assert {r.size for r in current} == {"16x16"} and len(current) == 2
    (group,) = summarize(current)
    assert group.runs == 2 and group.variant == ()
    # All runs: the two sizes are two groups, with the size as a column.
    groups = summarize(everything)
    assert [(g.variant, g.runs) for g in groups] == [((("environment", "12x12"),), 2), ((("environment", "16x16"),), 2)]
    capsys.readouterr()
    assert main(["experiment", "report", "--db", str(db)]) == 0
    out = capsys.readouterr().out
    assert "| robots | operators | method | environment | runs |" in out
    assert "| 2 | 1 | greedy | 12x12 | 2 |" in out and "| 2 | 1 | greedy | 16x16 | 2 |" in out


def test_groups_split_by_time_limit_and_samples_only_when_they_vary(tmp_path):
    with open_store(tmp_path / "r.sqlite") as store:
        for i, (limit, samples) in enumerate([(1, 300), (1, 300), (2, 300), (2, 400)]):
            store.add_run(fake_row(f"k{i}", makespan=10.0 + i, solver="rrt", time_limit=limit, samples=samples))
        runs = store.runs()
    groups = summarize(runs)
    assert [(g.variant, g.runs) for g in groups] == [
        ((("time_limit", "1"), ("samples", "300")), 2),
        ((("time_limit", "2"), ("samples", "300")), 1),
        ((("time_limit", "2"), ("samples", "400")), 1),
    ]
    assert [g.variant for g in summarize(runs[:2])] == [()]


def fake_row(key: str, *, makespan: float | None, lower_bound: float | None = None, status: str = "feasible",
             solver: str = "greedy", replan: str = "none", robots: int = 2, operators: int = 1, seconds: float = 1.0,
             time_saved: float | None = None, time_limit: float = 1.0, samples: int | None = None, sweep: str = "hand") -> dict:
    settings = {"solver": solver, "replan": replan, "time_limit": time_limit, "seed": 0}
    if samples is not None:
        settings["samples"] = samples
    return {
        "key": key, "sweep": sweep, "scenario": f"hand {key}", "size": "12x12", "robots": robots, "operators": operators,
        "seed": 0, "solver": solver, "replan": replan, "time_limit": time_limit, "settings": json.dumps(settings),
        "status": status, "makespan": makespan, "lower_bound": lower_bound, "time_saved": time_saved,
        "seconds": seconds, "error": "InfeasibleError: no" if status == "failed" else None, "finished_at": "2026-01-01T00:00:00Z",
    }


def test_report_values_are_exact_on_a_hand_made_store(tmp_path, capsys):
    from attnplan.experiments.report import summary_markdown

    db = tmp_path / "r.sqlite"
    rows = [
        fake_row("a", makespan=10.0, lower_bound=10.0, status="optimal", seconds=1.0),
        fake_row("b", makespan=20.0, lower_bound=10.0, seconds=2.0),
        fake_row("c", makespan=60.0, lower_bound=30.0, seconds=3.0),
        fake_row("d", makespan=None, status="failed", seconds=4.0),
        fake_row("e", makespan=8.0, lower_bound=8.0, status="optimal", replan="sipp", time_saved=1.0),
        fake_row("f", makespan=16.0, lower_bound=8.0, replan="sipp", time_saved=3.0),
    ]
    with open_store(db) as store:
        for row in rows:
            assert store.add_run(row)
        store.register_sweep("hand", {"name": "hand"}, [r["key"] for r in rows])
        runs = store.runs("hand")
    none, sipp = summarize(runs)
    assert (none.runs, none.solved, none.optimal) == (4, 3, 1)
    assert none.mean_makespan == 30.0 and none.median_makespan == 20.0
    assert none.mean_gap == pytest.approx(1 / 3, abs=1e-12) and none.mean_seconds == 2.5
    assert (sipp.mean_makespan, sipp.median_makespan, sipp.mean_gap) == (12.0, 12.0, 0.25)
    (cell,) = savings_table(runs)
    assert cell.savings == {"sipp over greedy": (2.0, 2)}
    text = summary_markdown(summarize(runs), savings_table(runs), title="t")
    assert "| 2 | 1 | greedy | 4 | 3 | 1 | 30.00 | 20.00 | 33.33% | 2.50 |" in text
    assert "| 2 | 1 | greedy+sipp | 2 | 2 | 1 | 12.00 | 12.00 | 25.00% | 1.00 |" in text
    assert "| 2 | 1 | 2.000 (2) |" in text
    assert main(["experiment", "report", "--db", str(db), "--sweep", "hand", "--format", "csv"]) == 0
    assert "2,1,greedy,none,4,3,1,30.0,20.0,0.333333,2.5" in capsys.readouterr().out


def _open_at_barrier(paths: list[str], barrier, results) -> None:
    from attnplan.experiments.store import open_store as open_

    for path in paths:
        barrier.wait()
        try:
            open_(path).close()
            results.put("ok")
        except Exception as exc:  # noqa: BLE001 - reported to the test
            results.put(f"{type(exc).__name__}: {exc}")


@pytest.mark.slow
def test_two_processes_creating_the_same_new_store_both_succeed(tmp_path):
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    paths = [str(tmp_path / f"race{i}.sqlite") for i in range(8)]
    barrier, results = context.Barrier(2), context.Queue()
    processes = [context.Process(target=_open_at_barrier, args=(paths, barrier, results)) for _ in range(2)]
    for process in processes:
        process.start()
    outcomes = [results.get(timeout=120) for _ in range(2 * len(paths))]
    for process in processes:
        process.join(timeout=60)
    assert outcomes == ["ok"] * len(outcomes)
    for path in paths:
        with sqlite3.connect(path) as connection:
            assert connection.execute("SELECT value FROM meta WHERE key = 'format'").fetchall() == [("attnplan.results",)]


def test_a_locked_store_is_reported_as_locked_not_damaged(tmp_path, monkeypatch):
    from attnplan.experiments import store as store_module

    db = tmp_path / "r.sqlite"
    open_store(db).close()
    monkeypatch.setattr(store_module, "BUSY_TIMEOUT", 0.05)
    holder = sqlite3.connect(db, isolation_level=None)
    try:
        holder.execute("BEGIN EXCLUSIVE")
        with pytest.raises(InputError, match="locked by another program") as caught:
            open_store(db)
        assert "damaged" not in str(caught.value) and "corrupt" not in str(caught.value)
    finally:
        holder.close()


@pytest.mark.parametrize("kind", ["user_version", "application_id", "plain"])
def test_an_empty_sqlite_file_of_another_program_is_left_untouched(tmp_path, capsys, kind):
    path = tmp_path / "other.sqlite"
    with sqlite3.connect(path) as connection:
        if kind == "plain":
            connection.execute("CREATE TABLE t (x)")
            connection.execute("DROP TABLE t")
        else:
            connection.execute(f"PRAGMA {kind} = 7")
    connection.close()
    before = path.read_bytes()
    config = write_config(tmp_path, TINY)
    assert main(["experiment", "report", "--db", str(path)]) == 2
    assert str(path) in one_error_line(capsys)
    if kind != "plain":  # a plain empty SQLite file is a fine place for a new store
        assert main(["experiment", "sweep", str(config), "--db", str(path), "-q", "--workers", "1"]) == 2
        assert "another program" in one_error_line(capsys)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.sqlite", "sweep.yaml"]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"seeds": {"start": 0, "count": 1_000_000_000_000}}, "seeds: start + count must be at most 2147483648"),
        ({"seeds": {"start": 2**31 - 1, "count": 2}}, "seeds: start + count must be at most 2147483648"),
        ({"seeds": {"start": 0, "count": 2_000_000}}, "seeds: count 2000000 is more than a sweep may run (1000000 runs)"),
        ({"robots": list(range(1, 101)), "operators": list(range(100)), "seeds": list(range(101))},
         "the grid has 1010000 runs, more than a sweep may run (1000000)"),
    ],
)
def test_huge_grids_are_refused_before_they_are_built(tmp_path, capsys, change, message):
    path = write_config(tmp_path, {**TINY, **change})
    assert main(["experiment", "sweep", str(path), "--db", str(tmp_path / "r.sqlite")]) == 2
    err = one_error_line(capsys)
    assert err.startswith(f"attnplan: {path}: ") and message in err, err
    assert not (tmp_path / "r.sqlite").exists()


def test_failed_sweeps_leave_no_database_behind(tmp_path, capsys):
    db = tmp_path / "r.sqlite"
    files = {"name": "files", "solvers": ["greedy"]}
    missing = write_config(tmp_path, {**files, "scenarios": ["nowhere.yaml"]}, "missing.yaml")
    assert main(["experiment", "sweep", str(missing), "--db", str(db)]) == 2
    assert f"{missing}: scenarios[0]: {tmp_path / 'nowhere.yaml'}: no such file" in one_error_line(capsys)
    (tmp_path / "one.yaml").write_bytes((EXAMPLES / "figure4.yaml").read_bytes())
    (tmp_path / "two.yaml").write_bytes((EXAMPLES / "figure4.yaml").read_bytes())
    duplicate = write_config(tmp_path, {**files, "scenarios": ["one.yaml", "two.yaml"]}, "dup.yaml")
    assert main(["experiment", "sweep", str(duplicate), "--db", str(db)]) == 2
    err = one_error_line(capsys)
    assert f"{duplicate}: scenarios[1]: {tmp_path / 'two.yaml'} has the same contents as scenarios[0] {tmp_path / 'one.yaml'}" in err
    config = write_config(tmp_path, TINY)
    assert main(["experiment", "sweep", str(config), "--db", str(db), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    # The library speaks of the problem; the command line names the flags.
    err = one_error_line(capsys)
    assert "a scheduler address applies to the dask engine only" in err and err.endswith("(--scheduler, --engine)"), err
    assert not db.exists()


@pytest.mark.parametrize("address", ["http://127.0.0.1:8786", "tls://127.0.0.1:8786", "inproc://127.0.0.1/1/2", "ucx://127.0.0.1:8786",
                                     "tcp://127.0.0.1", "tcp://:8786", "tcp://127.0.0.1:99999"])
@pytest.mark.slow
def test_only_tcp_scheduler_addresses_are_accepted(tmp_path, capsys, address):
    config = write_config(tmp_path, TINY)
    db = tmp_path / "r.sqlite"
    assert main(["experiment", "sweep", str(config), "--db", str(db), "--engine", "dask", "--scheduler", address, "-q"]) == 2
    err = one_error_line(capsys)
    assert err.startswith(f"attnplan: dask scheduler {address}: ") and ("only tcp://HOST:PORT" in err or "expected tcp://HOST:PORT" in err), err
    assert err.endswith(" (--scheduler)"), err
    assert not db.exists()


@pytest.mark.slow
def test_a_port_that_is_not_a_dask_scheduler_fails_within_the_handshake_deadline(tmp_path, capsys, monkeypatch):
    import socket
    import threading

    from attnplan.experiments import engines

    monkeypatch.setattr(engines, "HANDSHAKE_TIMEOUT", 0.5)
    server = socket.create_server(("127.0.0.1", 0))
    held: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:  # accept and say nothing, as a non-dask service would
        server.settimeout(0.1)
        while not stop.is_set():
            try:
                held.append(server.accept()[0])
            except OSError:
                continue

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    try:
        address = f"tcp://127.0.0.1:{server.getsockname()[1]}"
        config = write_config(tmp_path, TINY)
        db = tmp_path / "r.sqlite"
        assert main(["experiment", "sweep", str(config), "--db", str(db), "--engine", "dask", "--scheduler", address, "-q"]) == 1
        assert one_error_line(capsys) == f"attnplan: {address}: is not a dask scheduler (no handshake within 0.5 s) (--scheduler)"
        assert not db.exists()
    finally:
        stop.set()
        thread.join(timeout=10)
        for connection in held:
            connection.close()
        server.close()


class _LostFuture:
    status = "cancelled"

    def exception(self):
        return None


class _LostClient:
    status = "closed"

    def scheduler_info(self):
        return {"workers": {"w": {"nthreads": 1}}}

    def submit(self, *args, **kwargs):
        return _LostFuture()

    def cancel(self, futures):
        pass


def test_a_cancelled_future_means_the_scheduler_was_lost(tmp_path):
    from attnplan.experiments.engines import SchedulerLost, _run_on_client

    runs = expand_runs(sweep_from_data(TINY, tmp_path / "c.yaml"))
    with pytest.raises(SchedulerLost, match=r"^lost the dask scheduler at tcp://head:8786; the finished runs are stored"):
        _run_on_client(_LostClient(), execute_run, runs, print, lambda futures: iter(list(futures)), address="tcp://head:8786")


@pytest.mark.slow
def test_losing_the_scheduler_is_one_line_with_the_stored_count(tmp_path, capsys, monkeypatch):
    from attnplan.experiments import engines

    def lose_after_one(work, runs, on_result, *, workers=None, scheduler=None):
        on_result(execute_run(runs[0]))
        raise engines.SchedulerLost("tcp://head:8786")

    monkeypatch.setitem(engines.ENGINES, "dask", lose_after_one)
    config = write_config(tmp_path, TINY)
    db = tmp_path / "r.sqlite"
    assert main(["experiment", "sweep", str(config), "--db", str(db), "--engine", "dask", "-q"]) == 1
    assert one_error_line(capsys) == (
        "attnplan: lost the dask scheduler at tcp://head:8786; 1 of 2 runs are stored; run the same command again to resume")


def test_stored_counts_only_the_runs_this_driver_stored(tmp_path, monkeypatch):
    from attnplan.experiments import engines

    db = tmp_path / "r.sqlite"

    def another_driver_first(work, runs, on_result, *, workers=None, scheduler=None):
        with open_store(db) as other:
            for spec in runs:
                row = execute_run(spec)
                if spec is runs[0]:
                    other.add_run(row)  # another driver of the same sweep stored this one first
                on_result(row)

    monkeypatch.setitem(engines.ENGINES, "local", another_driver_first)
    with open_store(db) as store:
        outcome = run_sweep(sweep_from_data(TINY, tmp_path / "c.yaml"), store)
    assert (outcome.total, outcome.stored, outcome.stored_elsewhere) == (2, 1, 1)


def test_report_output_folder_checks(tmp_path, capsys):
    db = tmp_path / "r.sqlite"
    with open_store(db) as store:
        rows = [fake_row("a", makespan=10.0, lower_bound=10.0), fake_row("b", makespan=8.0, replan="sipp", time_saved=2.0)]
        for row in rows:
            store.add_run(row)
        store.register_sweep("both", {}, ["a", "b"])
        store.register_sweep("plain", {}, ["a"])
    report = ["experiment", "report", "--db", str(db), "--no-figures"]
    a_file = tmp_path / "file.txt"
    a_file.write_text("mine")
    assert main([*report, "-o", str(a_file)]) == 2
    assert one_error_line(capsys) == f"attnplan: {a_file}: is not a folder"
    folder = tmp_path / "out"
    folder.mkdir()
    (folder / "summary.md").write_text("my own notes\n")
    assert main([*report, "-o", str(folder)]) == 2
    assert "not written by attnplan experiment report; refusing to overwrite it" in one_error_line(capsys)
    assert (folder / "summary.md").read_text() == "my own notes\n"
    assert main([*report, "-o", str(folder), "--force", "--sweep", "both"]) == 0
    assert (folder / "savings.csv").exists()
    capsys.readouterr()
    # The next report into the folder is ours to replace, and removes what it does not write.
    assert main([*report, "-o", str(folder), "--sweep", "plain"]) == 0
    assert sorted(p.name for p in folder.iterdir()) == ["summary.csv", "summary.md"]
    assert (folder / "summary.md").read_text().startswith("<!-- written by attnplan experiment report")
    capsys.readouterr()
    other = tmp_path / "other"
    other.mkdir()
    (other / "savings.csv").write_text("a,b\n")
    assert main([*report, "-o", str(other)]) == 2
    assert "savings.csv: not written by attnplan experiment report" in one_error_line(capsys)
    assert (other / "savings.csv").read_text() == "a,b\n"


def test_the_sweep_validator_is_the_problem_files_validator(tmp_path):
    """One set of field checks: whole numbers written 2.0 pass in both, and the messages match."""
    from attnplan import io as problem_io
    from attnplan.experiments import sweep as sweep_module

    assert sweep_module._Fields is problem_io._Fields and not hasattr(sweep_module, "_closest")
    config = sweep_from_data({**SMALL, "robots": [2.0, 3], "exact_workers": 1.0}, tmp_path / "c.yaml")
    assert config.robots == (2, 3) and config.exact_workers == 1
    with pytest.raises(InputError) as sweep_error:
        sweep_from_data({**SMALL, "time_limit": float("inf")}, tmp_path / "c.yaml")
    with pytest.raises(InputError) as problem_error:
        problem_io.problem_from_data({"operators": 1, "robots": [{"name": "a", "length": float("inf")}]}, tmp_path / "p.yaml")
    assert str(sweep_error.value).split(": ")[-1] == str(problem_error.value).split(": ")[-1] == "must be a finite number, not inf"
