"""A sweep driver killed with -9 takes its local pool workers with it (issue 11, section 5)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil  # a dependency of dask.distributed: installed with attnplan, never a skip
import pytest
import yaml

pytestmark = pytest.mark.slow  # real processes, sockets or a browser (pyproject.toml: markers)

# Runs that would each take two minutes: a worker still alive after the driver is gone has
# not noticed (one that finished its run would still be alive too, waiting for the next).
SLOW = {"name": "slow", "generator": {"size": "12x12", "collisions": False}, "robots": [3], "operators": [1], "solvers": ["rrt"],
        "seeds": [1, 2, 3, 4], "time_limit": 120, "samples": 10**9}


def alive(pids: set[int]) -> set[int]:
    """The pids that still run (a zombie has ended: only its exit status is left)."""
    out = set()
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                out.add(pid)
        except psutil.NoSuchProcess:
            pass
    return out


def test_killing_the_driver_ends_its_workers(tmp_path: Path):
    config = tmp_path / "slow.yaml"
    config.write_text(yaml.safe_dump(SLOW))
    driver = subprocess.Popen(
        [sys.executable, "-m", "attnplan", "experiment", "sweep", str(config), "--db", str(tmp_path / "r.sqlite"), "--workers", "2", "-q"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True,  # a group of its own, for the clean-up only
    )
    group = driver.pid
    try:
        # The driver's descendants: the forkserver, and under it the two workers.
        descendants: set[int] = set()
        for _ in range(300):
            assert driver.poll() is None, driver.stderr.read()
            descendants = {p.pid for p in psutil.Process(driver.pid).children(recursive=True)}
            workers = {pid for pid in descendants if psutil.Process(pid).ppid() != driver.pid}
            if len(workers) >= 2:
                break
            time.sleep(0.1)
        else:
            raise AssertionError(f"no workers appeared: {descendants}")
        os.kill(driver.pid, signal.SIGKILL)  # the driver only, as a crash or the OOM killer would
        driver.wait(timeout=10)
        for _ in range(100):  # up to 10 s, against runs of 120 s
            if not alive(descendants):
                break
            time.sleep(0.1)
        assert not alive(descendants), f"left running after the driver was killed: {sorted(alive(descendants))}"
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
        with __import__("contextlib").suppress(ProcessLookupError, PermissionError):
            os.killpg(group, signal.SIGKILL)  # whatever of our own group survived a failed test
