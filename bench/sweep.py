"""Sweep engines: runs per second on 2 workers, local process pool against dask, and the
engine's overhead per run against a serial in-process loop.

Two sweeps, each measured serially (in this process, storing every run as `run_sweep` does),
on the local engine (2 worker processes) and on dask (a LocalCluster of 2 single-threaded
worker processes, started by the engine as `--engine dask` does):

* ``solve``: 80 real runs (20x20 random environments, 2 and 4 robots, 1 and 2 operators,
  greedy and exact, 10 seeds), a few milliseconds to a few tenths of a second each;
* ``trivial``: 200 runs that fail at once (a fully blocked 2x2 grid: no robot can be placed),
  so that the wall time is all engine: dispatch, pickling, result transport, the SQLite insert;
* ``rrt``: 16 runs of Attention RRT* (20x20, 4 robots, the paper's 25000 samples), about a second each:
  the regime of real sweeps, where the engine's cost should vanish.

Overhead per run = (wall time x workers - sum of the runs' own seconds) / runs: the
worker-seconds a run costs beyond its own computation (start-up, transport, idling, storing).
Each measurement starts from an empty database and includes the engine's start-up, as a user
sees it; ``steady`` is the rate between the first and the last result. Medians of
REPETITIONS. Writes bench/results/sweep.md.

    python bench/sweep.py
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from attnplan.experiments.engines import ENGINES
from attnplan.experiments.store import open_store
from attnplan.experiments.sweep import execute_run, expand_runs, sweep_from_data

from results_file import header, number, ratio, table, write

WORKERS = 2
REPETITIONS = 3
SWEEPS = {
    "solve": {
        "name": "bench-solve", "generator": {"size": "20x20", "collisions": False}, "robots": [2, 4], "operators": [1, 2],
        "solvers": ["greedy", "exact"], "seeds": {"start": 0, "count": 10}, "time_limit": 2,
    },
    "trivial": {
        # One blocked rectangle covers the whole 2x2 grid: the generator gives up at once.
        "name": "bench-trivial", "generator": {"size": "2x2", "dangerous": 0, "obstacles": 1}, "robots": [1, 2],
        "operators": [1], "solvers": ["greedy"], "seeds": {"start": 0, "count": 100}, "time_limit": 1,
    },
    "rrt": {
        "name": "bench-rrt", "generator": {"size": "20x20", "collisions": False}, "robots": [4], "operators": [1], "solvers": ["rrt"],
        "seeds": {"start": 0, "count": 16}, "time_limit": 30, "samples": 25000,
    },
}


def measure(engine: str, runs, folder: Path) -> dict[str, float]:
    """One sweep from an empty database: wall, steady rate, sum of run seconds."""
    db = folder / f"{engine}-{time.monotonic_ns()}.sqlite"
    stamps: list[float] = []
    seconds: list[float] = []
    with open_store(db) as store:
        def on_result(row) -> None:
            store.add_run(row)
            stamps.append(time.perf_counter())
            seconds.append(row["seconds"])

        started = time.perf_counter()
        if engine == "serial":
            for spec in runs:
                on_result(execute_run(spec))
        else:
            ENGINES[engine](execute_run, runs, on_result, workers=WORKERS)
        wall = time.perf_counter() - started
        assert store.count() == len(runs)
    workers = 1 if engine == "serial" else WORKERS
    steady = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 1 and stamps[-1] > stamps[0] else float("nan")
    return {
        "wall": wall,
        "first": stamps[0] - started,
        "rate": len(runs) / wall,
        "steady": steady,
        "run_seconds": sum(seconds),
        "overhead": (wall * workers - sum(seconds)) / len(runs),
    }


def main() -> int:
    started = time.perf_counter()
    load = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for sweep_name, data in SWEEPS.items():
            runs = expand_runs(sweep_from_data(data, folder / f"{sweep_name}.yaml"))
            execute_run(runs[0])  # compile and cache the numba kernels once, outside the timings
            for engine in ("serial", "local", "dask"):
                samples = [measure(engine, runs, folder) for _ in range(REPETITIONS)]
                median = {k: statistics.median(s[k] for s in samples) for k in samples[0]}
                rows.append((sweep_name, engine, len(runs), median))
                print(f"{sweep_name:8s} {engine:6s} {len(runs)} runs: {median['rate']:.1f} runs/s, wall {median['wall']:.2f} s, "
                      f"overhead {1000 * median['overhead']:.1f} ms/run", file=sys.stderr)
    total = time.perf_counter() - started

    def rate_of(sweep: str, engine: str) -> float:
        return next(m["rate"] for s, e, _, m in rows if s == sweep and e == engine)

    def rates(sweep: str, engine: str, other: str) -> str:
        return number(ratio(rate_of(sweep, engine), rate_of(sweep, other)), 2)

    lines = header(
        "Sweep engines",
        f"{WORKERS} workers for `local` and `dask` (a LocalCluster, single-threaded worker processes); `serial` runs in this process. "
        f"Every measurement starts from an empty database and includes the engine's start-up and storing every run "
        f"(SQLite, WAL, synchronous=FULL); medians of {REPETITIONS}.",
        libraries=("dask", "distributed"), note="shared with other work",
    )
    lines += [""] + table(
        ["sweep", "engine", "runs", "wall s", "first result s", "runs/s", "steady runs/s", "sum of run seconds", "overhead per run (ms)"],
        [(sweep_name, engine, count, m["wall"], m["first"], m["rate"], m["steady"], m["run_seconds"], 1000 * m["overhead"])
         for sweep_name, engine, count, m in rows],
        align="llrrrrrrr", digits={"wall s": 2, "first result s": 2, "runs/s": 1, "steady runs/s": 1, "sum of run seconds": 2, "overhead per run (ms)": 1},
    )
    lines += [
        "",
        f"Ratios (runs/s): solve: local/serial {rates('solve', 'local', 'serial')}, dask/local {rates('solve', 'dask', 'local')}; "
        f"trivial: dask/local {rates('trivial', 'dask', 'local')}; rrt: local/serial {rates('rrt', 'local', 'serial')}, "
        f"dask/local {rates('rrt', 'dask', 'local')}.",
        "",
        "Overhead per run = (wall x workers - sum of the runs' own seconds) / runs: worker-seconds spent outside the runs "
        "(engine start-up, transport, idling while the driver stores, the tail where one worker waits for the other), "
        "spread over the runs. Start-up dominates short sweeps (the `first result` column: the local pool forks "
        "workers from a forkserver that has imported attnplan; dask starts a scheduler and two worker processes that "
        "import it, and each worker loads the cached numba kernels on its first run); over a long sweep only the steady "
        "rate matters. The `sum of run seconds` column is the same work measured inside the runs: where it grows from "
        "`serial` to 2 workers, the two runs in flight compete for the cores (here shared with other work, load average "
        f"{load[0]:.1f} at the start and {os.getloadavg()[0]:.1f} at the end), so no engine can reach 2x on this machine; "
        "on a cluster each worker has its own core and only the overhead column carries over.",
        "",
        f"Total {total / 60:.1f} min.",
    ]
    write("sweep", lines)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
