"""Compile attnplan's numba kernels into their on-disk cache before the test workers start.

Each xdist worker would otherwise compile every kernel itself (RRT*'s alone takes about 20 s),
inside whichever test first runs a solver, and inside that test's time limit. Two processes
compile the two families side by side, one per core; the workers then load the cache.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"

# Each family: the commands whose solvers call every kernel of it.
FAMILIES = {
    "coordination space": [["solve", str(EXAMPLES / "figure4.yaml"), "--solver", "rrt", "--samples", "300", "-q"]],
    "maps": [
        ["solve", str(EXAMPLES / "corridor.yaml"), "--replan", "joint", "--time-limit", "10", "-q"],
        ["generate", "--robots", "4", "--operators", "1", "--size", "12x12", "--seed", "1", "--no-collisions", "-o", "{tmp}/workspace.yaml"],
        ["solve", "{tmp}/workspace.yaml", "--replan", "joint", "--time-limit", "10", "-q"],
    ],
}


def _script(commands: list[list[str]], tmp: str) -> list[list[str]]:
    return [[sys.executable, "-m", "attnplan", *(word.format(tmp=tmp) for word in command), *(["-o", f"{tmp}/{k}.plan.json"] if command[0] == "solve" else [])]
            for k, command in enumerate(commands)]


def compile_kernels(timeout: float = 300.0) -> None:
    """Run every family's commands, the families in parallel; a failure here is left for the
    tests themselves to report."""
    with tempfile.TemporaryDirectory() as tmp:
        chains = [" && ".join(subprocess.list2cmdline(c) for c in _script(commands, f"{tmp}/{k}")) for k, commands in enumerate(FAMILIES.values())]
        for k in range(len(chains)):
            Path(tmp, str(k)).mkdir()
        running = [subprocess.Popen(["sh", "-c", chain], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for chain in chains]
        for process in running:
            try:
                process.wait(timeout)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
