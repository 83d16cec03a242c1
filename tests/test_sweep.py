"""Experiment sweeps: configuration, the results store, engines, resuming, reports.

Tiny grids and instant solvers, so the whole module runs in well under a minute; the dask
tests start one LocalCluster for the module.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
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

EXAMPLES = Path(__file__).parent.parent / "examples"

# Exact with one CP-SAT worker and greedy are reproducible on runs that end before their time
# limit, which these tiny ones do; sipp's loop runs to the end whatever the clock says.
SMALL = {
    "name": "small",
    "generator": {"size": "12x12"},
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
        ({"robotz": [2]}, "robotz: unknown key (did you mean 'robots'?)"),
        ({"robots": "two"}, "robots: must be a non-empty list of whole numbers"),
        ({"robots": [2, "x"]}, "robots[1]: must be a whole number"),
        ({"operators": []}, "operators: must be a non-empty list"),
        ({"solvers": ["exact", "simplex"]}, "solvers[1]: unknown 'simplex'"),
        ({"replan": ["teleport"]}, "replan[0]: unknown 'teleport'"),
        ({"time_limit": -1}, "time_limit: must be a positive number"),
        ({"generator": {"size": "big"}}, "generator.size: must be WIDTHxHEIGHT"),
        ({"generator": {"size": "12x12", "holes": 3}}, "generator.holes: unknown key"),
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
    tiny = sweep_from_data({**SMALL, "generator": {"size": "3x3", "dangerous": 0}, "robots": [2], "operators": [1],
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
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                      scheduler_kwargs={"dashboard_address": ":0"})
    yield cluster
    cluster.close()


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


def test_dask_starts_its_own_local_cluster(tmp_path):
    pytest.importorskip("distributed")
    config = sweep_from_data({**SMALL, "robots": [2], "operators": [1], "replan": ["none"]}, tmp_path / "c.yaml")
    rows = []
    run_dask(expand_runs(config), rows.append, workers=2)
    serial = [execute_run(spec) for spec in expand_runs(config)]
    assert sorted((r["key"], r["plan_hash"]) for r in rows) == sorted((r["key"], r["plan_hash"]) for r in serial)


def test_engines_reject_options_of_the_other_engine(tmp_path):
    with pytest.raises(InputError, match="--scheduler applies to --engine dask only"):
        run_local([], print, scheduler="tcp://localhost:8786")
    with pytest.raises(InputError, match="--workers sets the size of a local dask cluster"):
        run_dask([], print, workers=2, scheduler="tcp://localhost:8786")


def test_unreachable_scheduler_is_a_one_line_error(tmp_path, capsys):
    pytest.importorskip("distributed")
    path = write_config(tmp_path, {**SMALL, "robots": [2], "operators": [1], "solvers": ["greedy"], "replan": ["none"], "seeds": [1]})
    code = main(["experiment", "sweep", str(path), "--db", str(tmp_path / "r.sqlite"), "--engine", "dask",
                 "--scheduler", "tcp://127.0.0.1:9", "-q"])
    assert code == 1
    assert "cannot reach the dask scheduler tcp://127.0.0.1:9" in one_error_line(capsys)


# -- resuming --------------------------------------------------------------------------------
# 300 runs of a few milliseconds: long enough (seconds) to stop the sweep midway reliably.
MANY = {**SMALL, "robots": [2, 3], "operators": [1, 2, 3], "replan": ["none"], "seeds": {"start": 0, "count": 25}, "time_limit": 2}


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
    for name in ("summary.md", "summary.csv", "savings.csv", "makespans.png", "savings.png"):
        assert (out_folder / name).stat().st_size > 0, name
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
