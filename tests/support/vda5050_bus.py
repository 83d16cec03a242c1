"""An in-process MQTT stand-in for VDA 5050 tests: the master and simulated AGVs, one clock.

Messages go through topics as JSON bytes (as over a broker), each QoS 0 one lost with
``drop``, delivered after ``latency`` seconds in the order sent; what goes to an AGV's order
and instantActions topics reaches the master too (it subscribes to them), unless ``echo`` is
False. An AGV can be killed (the
broker then publishes its last will) and restarted (a new process with the same state file).
Every message published is kept, for schema checks.
"""

from __future__ import annotations

import json
import random

import numpy as np

from attnplan.execution.robot import FaultModel
from attnplan.execution.vda5050.agv import SimulatedAgv
from attnplan.execution.vda5050.master import Vda5050Master
from attnplan.execution.vda5050.messages import Topics

EPOCH = 1.9e9  # unix time of the bus's time 0 (timestamps)


class Bus:
    def __init__(self, plan, *, drop: float = 0.0, seed: int = 0, latency: float = 0.002, time_scale: float = 0.1,
                 faults: FaultModel = FaultModel(), state_dir=None, options=None, on_event=None, echo: bool = True) -> None:
        self.now = 0.0
        self.rng = random.Random(seed)
        self.drop, self.latency, self.state_dir, self.faults, self.time_scale = drop, latency, state_dir, faults, time_scale
        self.topics = Topics()
        kwargs = {} if options is None else {"options": options}
        if on_event is not None:
            kwargs["on_event"] = on_event
        self.master = Vda5050Master(plan, self.topics, time_scale=time_scale, clock=self.clock, **kwargs)
        self.queue: list[tuple[float, int, str, str, bytes]] = []
        self.count = 0
        self.sent: list[tuple[str, dict]] = []  # (topic, message) of everything published
        self.wills: dict[str, tuple] = {}
        self.agvs: dict[str, SimulatedAgv] = {}
        self.taps: list = []  # functions (topic, message) -> message or None: tamper with AGV messages
        # Like a broker: what goes to the AGVs on a topic the master subscribes to goes to it too
        # (echo False: a broker whose ACL does not let it read them).
        self.echo = {pattern.rsplit("/", 1)[1] for pattern, _ in self.master.subscriptions()} & {"order", "instantActions"} if echo else set()
        for k, robot in enumerate(plan.robots):
            self.start_agv(robot.name, seed=k)

    def clock(self) -> float:
        return EPOCH + self.now

    def start_agv(self, name: str, seed: int = 0) -> SimulatedAgv:
        state_file = None if self.state_dir is None else str(self.state_dir / f"{name}.json")
        agv = SimulatedAgv(name, self.topics, self.faults, np.random.default_rng(seed), state_file=state_file, clock=self.clock,
                           time_scale=self.time_scale)
        self.agvs[name] = agv
        self.wills[name] = agv.will()
        self.post("master", agv.online(self.now))
        return agv

    def kill(self, name: str) -> None:
        """The AGV's process dies: the broker publishes its last will."""
        del self.agvs[name]
        self.post("master", [self.wills.pop(name)])

    def post(self, to: str, publishes) -> None:
        for topic, message, qos, retain in publishes:
            self.sent.append((topic, message))
            if qos == 0 and self.drop > 0 and self.rng.random() < self.drop:
                continue
            self.count += 1
            self.queue.append((self.now + self.latency, self.count, to, topic, json.dumps(message).encode()))
            if to == "agv" and topic.rsplit("/", 1)[1] in self.echo:
                self.count += 1
                self.queue.append((self.now + self.latency, self.count, "master", topic, json.dumps(message).encode()))

    def inject(self, to: str, topic: str, payload: bytes, at: float | None = None) -> None:
        """A raw message (of anybody) into the bus, delivered now or at time ``at``."""
        for whom in [to, "master"] if to == "agv" and topic.rsplit("/", 1)[1] in self.echo else [to]:
            self.count += 1
            self.queue.append((self.now if at is None else at, self.count, whom, topic, payload))

    def step(self) -> None:
        dues = [q[0] for q in self.queue] + [a.wake_at() for a in self.agvs.values()]
        due = self.master.deadline()
        if due is not None:
            dues.append(due)
        self.now = max(self.now, min(dues))
        self.queue.sort()
        while self.queue and self.queue[0][0] <= self.now:
            _, _, to, topic, payload = self.queue.pop(0)
            if to == "master":
                self.post("agv", self.master.receive(topic, payload, self.now))
            else:
                agv = self.agvs.get(topic.split("/")[3])
                if agv is not None:  # a dead AGV hears nothing
                    self.post("master", self._tap(agv.receive(topic, payload, self.now)))
        for agv in list(self.agvs.values()):
            if agv.wake_at() <= self.now + 1e-9:
                self.post("master", self._tap(agv.advance(self.now)))
        due = self.master.deadline()
        if due is not None and due <= self.now + 1e-9:
            self.post("agv", self.master.timer(self.now))

    def _tap(self, publishes):
        for tap in self.taps:
            publishes = [(t, m2, q, r) for t, m, q, r in publishes if (m2 := tap(t, m)) is not None]
        return publishes

    def run(self, until: float = 1e4, stop=None) -> None:
        while self.now < until and not self.master.done and not (stop and stop()):
            self.step()
