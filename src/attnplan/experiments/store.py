"""The results store of experiment sweeps: one embedded SQLite file, one row per finished run.

Only the process that drives a sweep writes here; runs come back from the workers and each
is inserted in its own transaction the moment it arrives, so a crash, a ``kill -9`` or a
Ctrl-C loses at most the runs still computing, never a stored one. A run's key is the hash
of its canonical inputs and solver settings (``sweep.run_key``) and is the table's primary
key: storing the same run twice is a no-op, which is what makes re-running a sweep resume it.

The file identifies itself with ``PRAGMA application_id`` and a ``meta`` table; a file that
is not SQLite, is damaged (``PRAGMA quick_check`` runs on every open, before anything is
written), or is some other program's database is refused with one line and left unchanged.
"""

from __future__ import annotations

import json
import os
import sqlite3
import time
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import InputError

# "attn" in ASCII: how `sqlite3 file 'PRAGMA application_id'` and file(1) tell our files apart.
APPLICATION_ID = 0x6174746E
FORMAT = "attnplan.results"
FORMAT_VERSION = 1
SQLITE_HEADER = b"SQLite format 3\x00"
# Seconds a connection waits for another one's lock (another driver, a report) before failing.
BUSY_TIMEOUT = 30.0

# Columns of a stored run, in order; the store and the report share this list.
RUN_COLUMNS = (
    "key", "sweep", "scenario", "size", "scenario_file", "robots", "operators", "seed",
    "solver", "replan", "time_limit", "settings", "inputs_hash", "status", "makespan",
    "lower_bound", "makespan_without_replanning", "time_saved", "solver_seconds", "seconds",
    "error", "plan_hash", "plan", "attnplan_version", "host", "finished_at",
)

_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE runs (
    key TEXT PRIMARY KEY,               -- sha256 of canonical inputs + solver settings
    sweep TEXT NOT NULL,                -- the sweep that computed it
    scenario TEXT NOT NULL,             -- a label: generator parameters or the file name
    size TEXT,                          -- WxH of generated environments
    scenario_file TEXT,
    robots INTEGER NOT NULL,
    operators INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    solver TEXT NOT NULL,
    replan TEXT NOT NULL,
    time_limit REAL NOT NULL,
    settings TEXT NOT NULL,             -- JSON: every setting that went into the key
    inputs_hash TEXT,                   -- sha256 of the scenario data actually solved
    status TEXT NOT NULL,               -- optimal, feasible, or failed
    makespan REAL,
    lower_bound REAL,
    makespan_without_replanning REAL,
    time_saved REAL,
    solver_seconds REAL,                -- the plan's own seconds
    seconds REAL NOT NULL,              -- the whole run: generate, route, plan, check
    error TEXT,                         -- failed runs: the one-line message
    plan_hash TEXT,                     -- sha256 of the plan without its timing stats
    plan TEXT,                          -- JSON, attnplan.plan/1
    attnplan_version TEXT,
    host TEXT,
    finished_at TEXT NOT NULL
);
CREATE TABLE sweeps (name TEXT PRIMARY KEY, config TEXT NOT NULL, updated_at TEXT NOT NULL);
CREATE TABLE sweep_runs (sweep TEXT NOT NULL, key TEXT NOT NULL, PRIMARY KEY (sweep, key)) WITHOUT ROWID;
"""


@dataclass(frozen=True)
class StoredRun:
    """One row of the ``runs`` table (the plan stays JSON text; ``json.loads`` it when needed)."""

    key: str
    sweep: str
    scenario: str
    size: str | None
    scenario_file: str | None
    robots: int
    operators: int
    seed: int
    solver: str
    replan: str
    time_limit: float
    settings: str
    inputs_hash: str | None
    status: str
    makespan: float | None
    lower_bound: float | None
    makespan_without_replanning: float | None
    time_saved: float | None
    solver_seconds: float | None
    seconds: float
    error: str | None
    plan_hash: str | None
    plan: str | None
    attnplan_version: str | None
    host: str | None
    finished_at: str

    @property
    def solved(self) -> bool:
        return self.status != "failed"

    @property
    def gap(self) -> float | None:
        if self.makespan is None or self.lower_bound is None or self.makespan <= 0:
            return None
        return max(0.0, (self.makespan - self.lower_bound) / self.makespan)


class ResultStore:
    """An open results database; use :func:`open_store` to get one."""

    def __init__(self, path: Path, connection: sqlite3.Connection) -> None:
        self.path = path
        self._db = connection

    # -- writing ---------------------------------------------------------------------------
    def register_sweep(self, name: str, config: Mapping[str, Any], keys: Iterable[str]) -> None:
        """Record the sweep's configuration and which run keys belong to it.

        The membership is replaced, not added to: a sweep whose configuration was edited
        under the same name reports the current configuration's runs only. Runs of the old
        configuration stay in ``runs`` (and in any other sweep that lists them)."""
        with self._guard(), self._db:
            self._db.execute("DELETE FROM sweep_runs WHERE sweep = ?", (name,))
            self._db.execute(
                "INSERT INTO sweeps (name, config, updated_at) VALUES (?, ?, ?) "
                "ON CONFLICT(name) DO UPDATE SET config = excluded.config, updated_at = excluded.updated_at",
                (name, json.dumps(config, sort_keys=True), _now()),
            )
            self._db.executemany("INSERT OR IGNORE INTO sweep_runs (sweep, key) VALUES (?, ?)", ((name, k) for k in keys))

    def add_run(self, row: Mapping[str, Any]) -> bool:
        """Store one finished run in its own transaction. A key already stored keeps its row,
        unless that row is a failed run (``--retry-failed``); False when nothing changed."""
        values = [row.get(c) for c in RUN_COLUMNS]
        updates = ", ".join(f"{c} = excluded.{c}" for c in RUN_COLUMNS if c != "key")
        with self._guard(), self._db:
            cursor = self._db.execute(
                f"INSERT INTO runs ({', '.join(RUN_COLUMNS)}) VALUES ({', '.join('?' * len(RUN_COLUMNS))}) "
                f"ON CONFLICT(key) DO UPDATE SET {updates} WHERE runs.status = 'failed'",
                values,
            )
        return cursor.rowcount == 1

    def failed_keys(self, keys: Iterable[str] | None = None) -> set[str]:
        """The keys stored as failed runs (of ``keys``, or all)."""
        with self._guard():
            failed = {k for (k,) in self._db.execute("SELECT key FROM runs WHERE status = 'failed'")}
        return failed if keys is None else failed & set(keys)

    # -- reading ---------------------------------------------------------------------------
    def stored_keys(self, keys: Iterable[str] | None = None) -> set[str]:
        """The keys already stored (of ``keys``, or all)."""
        with self._guard():
            stored = {k for (k,) in self._db.execute("SELECT key FROM runs")}
        return stored if keys is None else stored & set(keys)

    def sweeps(self) -> list[str]:
        with self._guard():
            return [name for (name,) in self._db.execute("SELECT name FROM sweeps ORDER BY name")]

    def runs(self, sweep: str | None = None) -> list[StoredRun]:
        """Stored runs, of one sweep or all, in a stable order."""
        order = " ORDER BY r.robots, r.operators, r.solver, r.replan, r.scenario, r.seed, r.key"
        columns = ", ".join(f"r.{c}" for c in RUN_COLUMNS)
        with self._guard():
            if sweep is None:
                rows = self._db.execute(f"SELECT {columns} FROM runs r" + order)
            else:
                rows = self._db.execute(
                    f"SELECT {columns} FROM runs r JOIN sweep_runs s ON s.key = r.key WHERE s.sweep = ?" + order, (sweep,)
                )
            return [StoredRun(*row) for row in rows]

    def count(self) -> int:
        with self._guard():
            return self._db.execute("SELECT COUNT(*) FROM runs").fetchone()[0]

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _guard(self) -> Iterator[None]:
        try:
            yield
        except sqlite3.OperationalError as exc:
            raise _operational_error(self.path, exc) from None
        except sqlite3.DatabaseError as exc:
            raise InputError(f"{self.path}: results database is damaged ({exc}); restore it or use another results database") from None


def _operational_error(path: Path, exc: sqlite3.OperationalError) -> InputError:
    """Locked, read-only, disk full...: the file is fine, using it is not possible right now."""
    text = str(exc)
    if "locked" in text or "busy" in text:
        return InputError(f"{path}: results database is locked by another program (waited {BUSY_TIMEOUT:.0f} s); try again when it is done")
    if "readonly" in text or "read-only" in text:
        return InputError(f"{path}: cannot write the results database (read-only file or folder): {text}")
    return InputError(f"{path}: cannot use the results database: {text}")


def open_store(path: str | os.PathLike[str], *, create: bool = True) -> ResultStore:
    """Open the results database at ``path``, creating it when ``create`` and it is new.

    Raises
    ------
    InputError
        One line: the file is missing (``create=False``), a folder, not SQLite, damaged,
        another program's database, or written by a newer attnplan.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a directory, not a results database")
    exists = path.exists() and path.stat().st_size > 0
    if not exists and not create:
        raise InputError(f"{path}: no such results database")
    if exists:
        try:
            with open(path, "rb") as handle:
                header = handle.read(len(SQLITE_HEADER))
        except OSError as exc:
            raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
        if header != SQLITE_HEADER:
            raise InputError(f"{path}: not a results database (not an SQLite file: corrupt, or another kind of file)")
    elif not path.parent.is_dir() and str(path.parent):
        raise InputError(f"{path}: folder {path.parent} does not exist")
    try:
        db = sqlite3.connect(path, timeout=BUSY_TIMEOUT, isolation_level="DEFERRED")
    except sqlite3.Error as exc:
        raise InputError(f"{path}: cannot open results database: {exc}") from None
    try:
        _prepare(db, path, create=create)
    except sqlite3.OperationalError as exc:
        db.close()
        raise _operational_error(path, exc) from None
    except sqlite3.DatabaseError as exc:
        db.close()
        raise InputError(f"{path}: not a usable results database (corrupt: {exc})") from None
    except BaseException:
        db.close()
        raise
    return ResultStore(path, db)


def _prepare(db: sqlite3.Connection, path: Path, *, create: bool) -> None:
    # Inspect (and, for a new file, create) inside one write transaction: two sweeps that
    # create the same new file at once serialise here, and the second sees the first's schema.
    # A report (create=False) never writes, so it only reads.
    if create:
        db.execute("BEGIN IMMEDIATE")
    try:
        application_id = db.execute("PRAGMA application_id").fetchone()[0]
        user_version = db.execute("PRAGMA user_version").fetchone()[0]
        tables = [name for (name,) in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
        if application_id != APPLICATION_ID:
            if tables:
                shown = ", ".join(sorted(tables)[:5]) + (", ..." if len(tables) > 5 else "")
                raise InputError(f"{path}: an SQLite database of another program (tables {shown}), not an attnplan results database")
            if application_id != 0 or user_version != 0:
                raise InputError(
                    f"{path}: an SQLite database of another program (application_id {application_id:#x}, "
                    f"user_version {user_version}), not an attnplan results database"
                )
            if not create:
                raise InputError(f"{path}: an empty SQLite database, not an attnplan results database (no runs stored)")
            _create(db)
            user_version = FORMAT_VERSION
            tables = [name for (name,) in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
        if user_version > FORMAT_VERSION:
            raise InputError(f"{path}: results database format {user_version} is newer than this attnplan reads ({FORMAT_VERSION}); upgrade attnplan")
        meta = dict(db.execute("SELECT key, value FROM meta")) if "meta" in tables else {}
        if meta.get("format") != FORMAT or not {"runs", "sweeps", "sweep_runs"} <= set(tables):
            raise InputError(f"{path}: claims to be an attnplan results database but its tables are missing or wrong")
        _check_pages(db, path)
        if db.in_transaction:
            db.commit()
    except BaseException:
        if db.in_transaction:
            db.rollback()
        raise
    # WAL: readers (a report during a sweep) never block the writer, and a killed writer
    # leaves a log that the next open replays. FULL: a committed run survives power loss too.
    if create:
        # Switching to WAL needs the file to itself; SQLite may answer "locked" at once
        # (without its busy handler) while another process is opening the same new file.
        deadline = time.monotonic() + BUSY_TIMEOUT
        while True:
            try:
                db.execute("PRAGMA journal_mode = WAL")
                break
            except sqlite3.OperationalError as exc:
                if "locked" not in str(exc) or time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
    db.execute("PRAGMA synchronous = FULL")


def _check_pages(db: sqlite3.Connection, path: Path) -> None:
    """``PRAGMA quick_check`` before anything is read or written: a damaged page elsewhere
    than the schema would otherwise be read by a report, or written around by a sweep."""
    problems = [text for (text,) in db.execute("PRAGMA quick_check(1)")]
    if problems != ["ok"]:
        shown = " ".join(" ".join(problems).split())[:200]
        raise InputError(f"{path}: results database is damaged (quick_check: {shown}); it was left as it is: restore it or use another results database")


def _create(db: sqlite3.Connection) -> None:
    """The schema, in the caller's open transaction (no executescript: it would commit first)."""
    for statement in _SCHEMA.split(";"):
        if statement.strip():
            db.execute(statement)
    db.execute("INSERT INTO meta (key, value) VALUES ('format', ?), ('created_at', ?)", (FORMAT, _now()))
    db.execute(f"PRAGMA application_id = {APPLICATION_ID}")
    db.execute(f"PRAGMA user_version = {FORMAT_VERSION}")


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
