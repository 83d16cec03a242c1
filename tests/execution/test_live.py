"""The live console on real missions: a simulated mission in real time (execution/live.py)
followed in headless Chromium, a confirmation click letting a robot in, a stall alarm, and
ten pages following fifty robots."""

from __future__ import annotations

import asyncio
import os
import shutil
import statistics
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml

from attnplan.execution.console import Console
from attnplan.execution.controller import ControllerOptions
from attnplan.execution.live import operator_names, run_live
from attnplan.execution.robot import FaultModel
from attnplan.execution.simulate import Confirmations
from attnplan.instances import random_problem
from attnplan.io import parse_distribution, problem_from_data
from attnplan.planning.planner import solve
from .test_console import open_page

pytestmark = pytest.mark.slow  # real processes, sockets or a browser (pyproject.toml: markers)

FIGURE = Path(__file__).resolve().parents[2] / "docs" / "figures" / "console.png"
EXAMPLE = Path(__file__).parents[2] / "examples" / "team12.yaml"


class LiveRun:
    """``run_live`` in a thread of its own (its own loop, its own console on a free port)."""

    def __init__(self, plan, *, wait=False, **options):
        self.console = Console(operator_names(plan))
        self.result, self.error = None, None
        self.ready, self.go = threading.Event(), threading.Event()
        if not wait:
            self.go.set()
        self.loop = asyncio.new_event_loop()

        async def main():
            await self.console.start("127.0.0.1", 0)
            self.ready.set()
            while not self.go.is_set():  # the pages open first
                await asyncio.sleep(0.01)
            try:
                self.task = asyncio.ensure_future(run_live(plan, self.console, **options))
                self.result = await self.task
            finally:
                await self.console.stop()

        def target():
            try:
                self.loop.run_until_complete(main())
            except asyncio.CancelledError:
                pass  # stopped by the test
            except BaseException as exc:  # reported by join
                self.error = exc
                self.ready.set()

        self.thread = threading.Thread(target=target, daemon=True)
        self.thread.start()
        assert self.ready.wait(10)

    def stop(self):
        """End the mission where it is (the test has seen what it needs)."""
        self.loop.call_soon_threadsafe(self.task.cancel)
        self.thread.join(10)

    def join(self, timeout=60):
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "the live mission did not end"
        if self.error is not None:
            raise self.error
        return self.result


def _one_operator_plan():
    problem = problem_from_data({
        "operators": [{"name": "ana", "skills": ["arm"]}],
        "robots": [{"name": "r1", "type": "arm", "length": 6, "critical": [[2, 4]]}, {"name": "r2", "length": 3}],
    })
    return solve(problem, "exact", time_limit=5)


def test_a_click_on_confirm_lets_the_robot_in(browser):
    plan = _one_operator_plan()
    live = LiveRun(plan, time_scale=0.1, options=ControllerOptions(confirm_timeout=60.0), linger=1.0)
    refused = browser.new_page()
    try:  # the page without its token, and with another's: 401
        assert refused.goto(live.console.url("ana").split("?")[0]).status == 401
        assert refused.goto(live.console.url("ana").split("?")[0] + "?token=nope").status == 401
    finally:
        refused.close()
    context, page, foreign, errors = open_page(browser, live.console.url("ana"))
    try:
        page.wait_for_selector("#confirm-panel:not([hidden])", timeout=20_000)
        held = page.evaluate("() => window.consoleSnapshot.robots.find((r) => r.name === 'r1')")
        page.wait_for_timeout(500)  # 5 plan seconds: r1 still waits outside for the click
        still = page.evaluate("() => window.consoleSnapshot.robots.find((r) => r.name === 'r1')")
        page.click("#confirm")
        result = live.join()
    finally:
        context.close()
    assert foreign == [] and errors == []
    assert held["state"] == "confirming" and held["position"] == 2.0
    assert still["state"] == "confirming" and still["position"] == 2.0
    assert result.completed and result.unconfirmed == () and result.violations == ()
    (record,) = result.execution.log
    assert record.robot == "r1" and record.confirmed is not None
    # The click came after more than 5 plan seconds of waiting, and r1 entered only then.
    assert record.confirmed - record.offered > 5.0 and record.entered >= record.confirmed
    assert result.policies[0].departure(2.0) >= record.confirmed - 1e-9


def test_a_stalled_robot_raises_an_alarm(browser):
    problem = problem_from_data({"operators": 1, "robots": [{"name": "r1", "length": 8, "critical": [[5, 6]]}]})
    plan = solve(problem, "greedy")
    live = LiveRun(
        plan, time_scale=0.1, faults=FaultModel(stall_prob=1.0), seed=1,
        options=ControllerOptions(stall_timeout=5.0, replan_threshold=None), confirmations=Confirmations(parse_distribution("0", "--confirm-delay")), linger=1.0,
    )
    context, page, foreign, errors = open_page(browser, live.console.url("operator 1"))
    try:
        page.wait_for_selector("#alarms .alarm", timeout=20_000)
        text = page.locator("#alarms .alarm").first.inner_text()
        live.join()
    finally:
        context.close()
    assert "r1" in text and foreign == [] and errors == []


def test_four_pages_follow_a_twenty_robot_mission(browser, tmp_path):
    # bench/console.py runs the full size (ten pages, fifty robots); here the pages' behaviour.
    problem = random_problem(20, 4, rng=np.random.default_rng(3))
    plan = solve(problem, "greedy", time_limit=2)
    names = operator_names(plan)
    assert len(names) == 4
    console_run = LiveRun(
        # No re-plans and no speed noise: the pages, not the controller, are under test here
        # (bench/console.py measures the full mission).
        plan, time_scale=5.0 / plan.makespan, options=ControllerOptions(confirm_timeout=10.0, replan_threshold=None),
        confirmations=Confirmations(parse_distribution("lognormal:2,0.5", "--confirm-delay")), linger=2.0, wait=True,
    )
    pages = [open_page(browser, console_run.console.url(name)) for name in names]
    try:
        for _, page, _, _ in pages:
            page.wait_for_selector("#status.live", timeout=15_000)
        console_run.go.set()
        for _, page, _, _ in pages:
            page.wait_for_function("() => window.consoleSnapshot && window.consoleSnapshot.done", timeout=60_000)
        latencies = [x for _, page, _, _ in pages for x in page.evaluate("window.consoleLatencies")]
        counts = [page.evaluate("window.consoleEvents") for _, page, _, _ in pages]
        lanes = [page.locator("#lanes svg .lane").count() for _, page, _, _ in pages]
        problems = [(foreign, errors) for _, _, foreign, errors in pages if foreign or errors]
        result = console_run.join()
    finally:
        for context, _, _, _ in pages:
            context.close()
    print(f"\nlive console: {len(latencies)} updates on {len(pages)} pages, median {1000 * statistics.median(latencies):.1f} ms, "
          f"max {1000 * max(latencies):.1f} ms after the controller's events")
    assert problems == [] and result.completed and result.unconfirmed == ()
    assert lanes == [20] * 4
    # They followed the mission, not just its end. How fast is a timing, and timings are
    # no test's to judge (a loaded machine makes any bound flaky): bench/console.py measures it.
    assert min(counts) >= 20


def test_screenshot_of_a_live_team_mission(browser, tmp_path):
    plan = solve(problem_from_data(yaml.safe_load(EXAMPLE.read_text())), "greedy", time_limit=1)
    live = LiveRun(
        plan, time_scale=0.5, faults=FaultModel(speed_noise=0.1), seed=2, options=ControllerOptions(confirm_timeout=30.0),
        confirmations=Confirmations(parse_distribution("lognormal:2,0.5", "--confirm-delay")),
    )
    shot = tmp_path / "console.png"
    context, page, foreign, errors = open_page(browser, live.console.url("ana"), viewport=(1200, 800))
    try:
        # Early in the mission: ana watching a robot, her next stay coming, a robot confirming.
        page.wait_for_function(
            "() => { const s = window.consoleSnapshot; if (!s) return false; const o = s.operators.find((x) => x.name === 'ana');"
            " return o && o.watching && o.next && s.robots.some((r) => r.state === 'confirming'); }",
            timeout=30_000,
        )
        page.wait_for_timeout(200)  # the countdowns tick once
        page.screenshot(path=str(shot))
        snapshot = page.evaluate("() => window.consoleSnapshot")
    finally:
        context.close()
        live.stop()
    assert foreign == [] and errors == [] and shot.stat().st_size > 10_000
    assert {o["name"] for o in snapshot["operators"]} == {"ana", "ben", "cleo"}
    if os.environ.get("ATTNPLAN_UPDATE_SCREENSHOTS") == "1":
        shutil.copyfile(shot, FIGURE)
