"""A results store with a damaged page is refused, untouched, by report and sweep (issue 11, section 5)."""

from __future__ import annotations

import hashlib
import shutil
import sqlite3
from pathlib import Path

import pytest
import yaml

from attnplan.cli import main

CONFIG = {"name": "small", "generator": {"size": "12x12", "collisions": False}, "robots": [2, 3], "operators": [1], "solvers": ["greedy"],
          "replan": ["none"], "seeds": [1, 2, 3], "time_limit": 2}


@pytest.fixture(scope="module")
def damaged(tmp_path_factory) -> tuple[Path, Path]:
    """A real store of 6 runs with one page scrambled: the index of the ``meta`` table, which
    neither a report nor a sweep reads (they would carry on as if nothing were wrong)."""
    folder = tmp_path_factory.mktemp("store")
    config = folder / "sweep.yaml"
    config.write_text(yaml.safe_dump(CONFIG))
    db = folder / "r.sqlite"
    assert main(["experiment", "sweep", str(config), "--db", str(db), "--workers", "1", "-q"]) == 0
    with sqlite3.connect(db) as connection:
        connection.execute("PRAGMA wal_checkpoint(TRUNCATE)")  # every page in the main file
        page_size = connection.execute("PRAGMA page_size").fetchone()[0]
        pages = connection.execute("PRAGMA page_count").fetchone()[0]
        assert connection.execute("PRAGMA quick_check").fetchone()[0] == "ok"
        [(page,)] = connection.execute("SELECT rootpage FROM sqlite_master WHERE name = 'sqlite_autoindex_meta_1'")
    connection.close()
    raw = bytearray(db.read_bytes())
    assert len(raw) == page_size * pages and 1 < page < pages
    start = (page - 1) * page_size
    raw[start:start + page_size] = bytes((37 * k + 11) % 256 for k in range(page_size))  # a fixed pattern: reproducible
    db.write_bytes(bytes(raw))
    return config, db


@pytest.mark.parametrize("command", ["report", "sweep"])
def test_a_damaged_page_is_refused_and_the_file_left_as_it_is(tmp_path, capsys, damaged, command):
    config, original = damaged
    db = tmp_path / "r.sqlite"
    shutil.copyfile(original, db)
    before = hashlib.sha256(db.read_bytes()).hexdigest()
    argv = ["experiment", "report", "--db", str(db)] if command == "report" else \
        ["experiment", "sweep", str(config), "--db", str(db), "--workers", "1", "--retry-failed", "-q"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    assert err.startswith(f"attnplan: {db}: results database is damaged (quick_check: ") and "left as it is" in err, err
    assert hashlib.sha256(db.read_bytes()).hexdigest() == before, "the damaged store was modified"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.sqlite"]  # no journal or WAL left beside it
