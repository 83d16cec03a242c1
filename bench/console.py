"""The live operator console under load: ten operator pages in headless Chromium follow a
50-robot simulated mission (random, 10 identical operators, lognormal confirmations of
median 2 s, speed noise 0.1), run in real time (time scale 1) and compressed 8x and 15x.

Each page records, for every update it receives, the time since the controller's event that
caused it (the snapshot's ``wall``: the first event not yet published; same machine clock).
Reported: updates per page, median, 95th percentile and maximum latency over all pages.
Writes bench/results/console.md.

    python bench/console.py [--scales 1,8,15]
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import threading
import time
from pathlib import Path

import numpy as np

from results_file import header, table, write

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "support"))


def run_case(browser, plan, speedup: float):
    from attnplan.execution.console import Console
    from attnplan.execution.controller import ControllerOptions
    from attnplan.execution.live import operator_names, run_live
    from attnplan.execution.robot import FaultModel
    from attnplan.execution.simulate import Confirmations
    from attnplan.model import Distribution

    console = Console(operator_names(plan))
    go, ready, out = threading.Event(), threading.Event(), {}

    async def main():
        await console.start("127.0.0.1", 0)
        ready.set()
        while not go.is_set():
            await asyncio.sleep(0.01)
        try:
            out["result"] = await run_live(
                plan, console, time_scale=1.0 / speedup, faults=FaultModel(speed_noise=0.1), options=ControllerOptions(confirm_timeout=10.0),
                confirmations=Confirmations(Distribution.lognormal(2.0, 0.5)), linger=2.0,
            )
        finally:
            await console.stop()

    thread = threading.Thread(target=lambda: asyncio.run(main()), daemon=True)
    thread.start()
    ready.wait(10)
    contexts, pages = [], []
    for name in console.operators:
        context = browser.new_context(viewport={"width": 1200, "height": 800})
        contexts.append(context)
        page = context.new_page()
        page.goto(console.url(name))
        pages.append(page)
    for page in pages:
        page.wait_for_selector("#status.live", timeout=15_000)
    started = time.perf_counter()
    go.set()
    for page in pages:
        page.wait_for_function("() => window.consoleSnapshot && window.consoleSnapshot.done", timeout=600_000)
    wall = time.perf_counter() - started
    latencies = [x for page in pages for x in page.evaluate("window.consoleLatencies")]
    counts = [page.evaluate("window.consoleEvents") for page in pages]
    thread.join(30)
    for context in contexts:
        context.close()
    return out["result"], np.array(latencies), counts, wall


def main() -> int:
    from playwright.sync_api import sync_playwright

    from attnplan.instances import random_problem
    from attnplan.planning.planner import solve
    from browser import CHROMIUM_ARGS, find_or_install_chromium

    parser = argparse.ArgumentParser()
    parser.add_argument("--scales", default="1,8,15", help="speed-ups of the mission clock over the wall clock")
    args = parser.parse_args()
    path, why = find_or_install_chromium()
    if path is None:
        print(f"no chromium: {why}")
        return 1
    plan = solve(random_problem(50, 10, rng=np.random.default_rng(3)), "greedy", time_limit=2)
    began = time.perf_counter()
    rows = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=path, args=CHROMIUM_ARGS)
        for speedup in (float(x) for x in args.scales.split(",")):
            result, latencies, counts, wall = run_case(browser, plan, speedup)
            rows.append((speedup, result, latencies, counts, wall))
            print(speedup, np.median(latencies), np.percentile(latencies, 95), latencies.max(), flush=True)
        browser.close()
    lines = header(
        "The live console: ten pages, fifty robots",
        f"Mission: 50 random robots, 10 identical operators, planned makespan {plan.makespan:.1f} s; confirmations lognormal "
        "(median 2 s) by simulated operators, speed noise 0.1. Updates are published at most every 50 ms (and always after the last event).",
        libraries=("playwright",), note="shared by the simulated mission, the console server and ten Chromium pages",
    )
    lines += [""] + table(
        ["mission clock", "wall seconds", "updates per page (min)", "median latency (ms)", "p95 (ms)", "max (ms)", "completed", "inside unconfirmed"],
        [("real time" if speedup == 1 else f"{speedup:g}x faster", wall, min(counts), 1000 * float(np.median(latencies)),
          1000 * float(np.percentile(latencies, 95)), 1000 * float(latencies.max()), str(result.completed), len(result.unconfirmed))
         for speedup, result, latencies, counts, wall in rows],
        align="lrrrrrlr", digits=0,
    )
    lines += [
        "",
        "Latency: from the controller's event (the earliest one an update carries) to the page receiving the update, on one "
        "machine clock; it includes the publishing interval. A compressed clock puts more events and updates into each wall "
        "second than a real mission has.",
        "",
        f"{time.perf_counter() - began:.0f} s in all.",
        "",
    ]
    write("console", lines)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
