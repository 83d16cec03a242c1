"""Small builders shared by the tests."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable

from attnplan.check import check_plan
from attnplan.model import Plan, Problem, Robot, merge_segments


def problem(operators: int, *robots: tuple, switch_time: float = 0.0) -> Problem:
    """Problem from (length, [(s, f), ...]) or (length, speed, [(s, f), ...]) tuples."""
    built = []
    for k, spec in enumerate(robots):
        length, speed, segments = (spec[0], 1.0, spec[1]) if len(spec) == 2 else spec
        built.append(Robot(f"r{k + 1}", float(length), float(speed), merge_segments(segments)))
    return Problem(operators, tuple(built), switch_time)


def as_reference(p: Problem) -> list:
    """The problem in the brute-force reference's format."""
    return [(r.length, r.speed, list(r.critical)) for r in p.robots]


def assert_valid(p: Problem, plan: Plan) -> None:
    violations = check_plan(p, plan)
    assert violations == [], [str(v) for v in violations]


def console_operator(url: str, confirmed: list, seen: Callable[[dict], None] | None = None) -> threading.Thread:
    """An operator at its console page ``url`` (with its token), in a thread: reads the pushed
    snapshots (each to ``seen``) and confirms every offer once, appending (robot, segment) to
    ``confirmed`` before it posts, until the mission is done."""
    base, token = url.split("?token=")
    stream = urllib.request.urlopen(f"{base}/events?token={token}", timeout=60)

    def operator() -> None:
        for raw in stream:
            line = raw.decode().strip()
            if not line.startswith("data: "):
                continue
            snapshot = json.loads(line[6:])
            if seen is not None:
                seen(snapshot)
            pending = snapshot["operators"][0]["pending"]
            if pending and (pending["robot"], pending["segment"]) not in confirmed:
                confirmed.append((pending["robot"], pending["segment"]))
                body = json.dumps({"robot": pending["robot"], "segment": pending["segment"]}).encode()
                request = urllib.request.Request(f"{base}/confirm?token={token}", data=body, headers={"Content-Type": "application/json"})
                assert json.loads(urllib.request.urlopen(request, timeout=10).read())["ok"]
            if snapshot["done"]:
                return

    thread = threading.Thread(target=operator, daemon=True)
    thread.start()
    return thread


class Processes:
    """``attnplan`` subprocesses of one test; every one is killed at the end, whatever happened.
    ``descriptors`` starts one with that soft limit on open files."""

    def __init__(self) -> None:
        self.running: list[subprocess.Popen] = []

    def start(self, *args: str, env: dict | None = None, descriptors: int | None = None) -> subprocess.Popen:
        def limit() -> None:
            resource.setrlimit(resource.RLIMIT_NOFILE, (descriptors, resource.getrlimit(resource.RLIMIT_NOFILE)[1]))

        process = subprocess.Popen(
            [sys.executable, "-m", "attnplan", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, **(env or {})}, preexec_fn=limit if descriptors is not None else None,
        )
        self.running.append(process)
        return process

    def close(self) -> None:
        for process in self.running:
            if process.poll() is None:
                process.kill()
            process.communicate(timeout=10)


def wait_for(condition: Callable[[], bool], timeout: float = 5.0) -> bool:
    """Whether ``condition()`` holds within ``timeout`` seconds (polled every 20 ms)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.02)
    return condition()
