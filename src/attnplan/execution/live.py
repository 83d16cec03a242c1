"""Missions in real time with the live operator console (execution/console.py).

:class:`ConsoleBridge` joins a controller to a console in one asyncio loop: it publishes the
controller's snapshot after its events (at most every ``interval`` seconds, and always once
after the last), and passes an operator's confirmation to the controller, whose answer
(messages to robots) goes out through the driver's ``send``. :func:`run_live` runs a
simulated mission at the wall clock's pace (``attnplan simulate --console``); the TCP
controller (``attnplan controller --console``) uses the bridge in its own loop.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ..model import Plan
from .arbiter import AttentionArbiter
from .console import Console
from .controller import Controller, ControllerOptions
from .protocol import Outgoing
from .robot import FaultModel
from .simulate import Confirmations, RunResult, SimulatedMission


class ConsoleBridge:
    """A controller's snapshots to the console; the console's confirmations to the controller.

    ``clock()`` gives the mission's time now; ``send(outgoing)`` delivers the controller's
    messages (the driver's transport). Call :meth:`changed` after every controller event.
    """

    def __init__(
        self, console: Console, controller: Controller, clock: Callable[[], float], send: Callable[[Outgoing], None], *,
        interval: float = 0.05, rate: float = 1.0,
    ) -> None:
        self.console, self.controller, self.clock, self.send = console, controller, clock, send
        self.interval, self.rate = interval, rate  # rate: mission seconds per wall second (the pages' countdowns)
        self.pending_since: float | None = None  # wall time of the first event not yet published
        self.last_published = -float("inf")
        self.handle: asyncio.TimerHandle | None = None
        self.published = 0
        console.on_confirm = self.confirm

    def confirm(self, operator: str, robot: str, segment: int) -> str | None:
        """An operator's click: the controller decides; its messages go out at once."""
        reason, outgoing = self.controller.confirm(operator, robot, segment, self.clock())
        self.send(outgoing)
        self.changed()
        return reason

    def changed(self) -> None:
        """Something happened: publish now, or at the end of the current interval."""
        now = time.time()
        if self.pending_since is None:
            self.pending_since = now
        if self.handle is not None:
            return
        wait = self.last_published + self.interval - time.monotonic()
        if wait <= 0:
            self.publish()
        else:
            self.handle = asyncio.get_running_loop().call_later(wait, self.publish)

    def publish(self) -> None:
        self.handle = None
        snapshot = self.controller.snapshot(self.clock())
        # When the earliest event not yet shown happened: the pages measure their lag from it.
        snapshot["wall"] = self.pending_since if self.pending_since is not None else time.time()
        snapshot["rate"] = self.rate
        self.pending_since = None
        self.last_published = time.monotonic()
        self.console.publish(snapshot)
        self.published += 1


async def run_live(
    plan: Plan,
    console: Console,
    *,
    time_scale: float = 1.0,
    faults: FaultModel = FaultModel(),
    seed: int = 0,
    options: ControllerOptions = ControllerOptions(),
    confirmations: Confirmations | None = None,
    on_event: Callable[[float, str], None] | None = None,
    linger: float = 0.0,
) -> RunResult:
    """Simulate one run of ``plan`` in real time (``time_scale`` wall seconds per plan
    second), its snapshots published to the (started) ``console``, whose operators'
    confirmations let robots in; ``linger`` wall seconds after the end keep the final page."""
    mission = SimulatedMission(plan, faults, rng=np.random.default_rng(seed), options=options, on_event=on_event, confirmations=confirmations)
    loop = asyncio.get_running_loop()
    started = loop.time()

    def clock() -> float:
        return max(mission.now, (loop.time() - started) / time_scale)

    wake = asyncio.Event()
    bridge = ConsoleBridge(console, mission.controller, clock, lambda outgoing: None, rate=1.0 / time_scale)

    def confirm(operator: str, robot: str, segment: int) -> str | None:
        # Through the mission, which queues the controller's answer for the simulated robots.
        reason = mission.confirm(operator, robot, segment, clock())
        bridge.changed()
        wake.set()
        return reason

    console.on_confirm = confirm
    bridge.changed()
    while not mission.done:
        due = mission.next_time()
        if due is None:
            break
        delay = started + due * time_scale - loop.time()
        if delay > 0:
            wake.clear()
            try:
                await asyncio.wait_for(wake.wait(), delay)
            except asyncio.TimeoutError:
                pass
            continue
        mission.step()
        bridge.changed()
        # Behind the clock, events come back to back: let the pages' streams have the loop.
        await asyncio.sleep(0)
    result = mission.finish()
    bridge.publish()
    if linger > 0:
        await asyncio.sleep(linger)
    return result


def run_live_blocking(plan: Plan, host: str, port: int, *, on_listening: Callable[[Console], None] | None = None,
                      console_options: Mapping[str, Any] | None = None, **options: Any) -> RunResult:
    """:func:`run_live` with its own console and loop (the command line).

    ``console_options`` go to :class:`Console` (``max_connections``, ``idle_timeout``,
    ``streams_per_operator``); the other options to :func:`run_live`.
    """
    names = operator_names(plan)
    console_options = dict(console_options or {})

    async def main() -> RunResult:
        console = Console(names, **console_options)
        await console.start(host, port)
        try:
            if on_listening is not None:
                on_listening(console)
            return await run_live(plan, console, **options)
        finally:
            await console.stop()

    return asyncio.run(main())


def operator_names(plan: Plan) -> list[str]:
    """The console's pages: the named operators, or the identical ones as the arbiter names them."""
    return [o.name for o in AttentionArbiter(plan.operators, team=plan.team).team]
