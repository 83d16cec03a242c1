"""The grid robot: the line-sensor state machine, a simulated drive, the agent.

A line-following robot of the paper's test-bed knows only its own pose (the cell it stands on
and its heading) and moves between grid intersections on the controller's command, along the
waypoints of its :class:`attnplan.waypoints.Route`.

The agent (:class:`RobotAgent`) is sans-IO: it takes messages and the time, returns the
messages to send, and says when its current action completes. The same agent runs inside the
discrete-event simulation and inside the ``attnplan robot`` process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..model import TOLERANCE, Cell
from ..noise import DriveNoise

# The five line-sensor states of the paper's robots.
CENTRED, LEFT, RIGHT, INTERSECTION, UNKNOWN = "centred", "left_of_line", "right_of_line", "intersection", "unknown"
SENSOR_STATES: tuple[str, ...] = (CENTRED, LEFT, RIGHT, INTERSECTION, UNKNOWN)

# The transition model between sensor states. While a robot moves between two waypoints it
# stays in the first three states (the paper's "transition-state machine" keeps it on the
# line); it reaches an intersection only from centred, and turns in place at an intersection.
# Any other reading means the robot has lost the line: it goes to unknown and stops there.
SENSOR_TRANSITIONS: dict[str, frozenset[str]] = {
    INTERSECTION: frozenset({INTERSECTION, CENTRED}),
    CENTRED: frozenset({CENTRED, LEFT, RIGHT, INTERSECTION}),
    LEFT: frozenset({LEFT, CENTRED}),
    RIGHT: frozenset({RIGHT, CENTRED}),
    UNKNOWN: frozenset({UNKNOWN}),
}


class LineSensorFSM:
    """The robot's line-sensor state machine: one of :data:`SENSOR_STATES`.

    ``sense(reading)`` moves to the reading when the transition model allows it; any other
    reading (and anything from unknown) leaves the robot in unknown: it has lost the line.
    """

    def __init__(self, state: str = INTERSECTION) -> None:
        if state not in SENSOR_STATES:
            raise ValueError(f"unknown sensor state {state!r}")
        self.state = state

    def sense(self, reading: str) -> str:
        allowed = SENSOR_TRANSITIONS[self.state]
        self.state = reading if reading in allowed else UNKNOWN
        return self.state

    @property
    def lost(self) -> bool:
        return self.state == UNKNOWN


@dataclass(frozen=True)
class FaultModel(DriveNoise):
    """What goes wrong in a simulated run: the drive's noise (:class:`~attnplan.noise.DriveNoise`:
    ``speed_noise``, ``speed_factor``, stalls with ``stall_prob`` of ``stall_min`` to ``stall_max``
    plan seconds), and beyond the drive: ``failure_prob``, the chance per step that the robot
    loses the line and stops for good; ``message_loss``, the chance that any one message is
    lost; ``latency``, the plan seconds a message takes.
    """

    message_loss: float = 0.0
    failure_prob: float = 0.0
    latency: float = 0.01


@dataclass
class StepOutcome:
    """How one step goes: when the robot really starts moving, how long it moves, what it senses."""

    stall: float
    duration: float
    readings: tuple[str, ...]
    fails: bool


class SimulatedDrive:
    """The robot's wheels and sensors in simulation: seeded drive noise, and failures."""

    def __init__(self, faults: FaultModel, rng: np.random.Generator) -> None:
        self.faults, self.rng = faults, rng

    def step(self, distance: float, speed: float, ends_at_intersection: bool, planned: float | None = None) -> StepOutcome:
        """One step; ``planned`` is its time on the plan's speed profile (robots with
        acceleration limits: speeding up, cruising, braking), else distance / speed."""
        f = self.faults
        factor, stall = f.draw_step(self.rng)
        fails = f.failure_prob > 0 and bool(self.rng.random() < f.failure_prob)
        readings = [CENTRED]
        # A noisy drive wanders off the line and corrects back onto it.
        if f.speed_noise > 0 and self.rng.random() < min(0.5, 2 * f.speed_noise):
            readings += [LEFT if self.rng.random() < 0.5 else RIGHT, CENTRED]
        readings.append(INTERSECTION if ends_at_intersection else CENTRED)
        if fails:
            readings = [CENTRED, "no line"]  # an impossible reading: the FSM goes to unknown
        nominal = planned if planned is not None and planned > 0 else distance / speed
        return StepOutcome(stall, nominal / factor, tuple(readings), fails)


@dataclass
class Pose:
    """All a robot knows of the world: its waypoint index, cell, heading and arc length."""

    waypoint: int = 0
    cell: Cell | None = None
    heading: int = 0
    position: float = 0.0


@dataclass
class _Action:
    kind: str  # "step" or "turn"
    target: int
    finish: float  # time the action completes (inf: never, the robot failed)
    start_moving: float
    outcome: StepOutcome | None
    cell: Cell | None
    heading: int
    distance: float


@dataclass
class RobotAgent:
    """A robot executing step/turn/wait commands and reporting its state (sans-IO).

    Commands (dicts): ``{"type": "step", "seq", "target", "distance", "cell"[, "time"]}``
    (``time``: the step's time on the plan's speed profile, for robots with acceleration limits),
    ``{"type": "turn", "seq", "heading"}``, ``{"type": "wait", "seq"}``, ``{"type": "query",
    "seq"}``. Every command is answered by a ``state`` message carrying ``ack`` = its seq;
    a finished action sends a spontaneous ``state``. A step is idempotent: it moves the robot
    only when it stands on waypoint ``target - 1``, so a retransmitted command is harmless.
    """

    name: str
    speed: float
    drive: SimulatedDrive
    pose: Pose = field(default_factory=Pose)
    turn_time: float = 0.0  # plan seconds per 45 degrees; the plans assume turning is free
    sensor: LineSensorFSM = field(default_factory=LineSensorFSM)
    action: _Action | None = None
    activity: str = "idle"
    trace: list[tuple[float, float]] = field(default_factory=list)
    seq: int = 0

    def __post_init__(self) -> None:
        if not self.trace:
            self.trace.append((0.0, self.pose.position))

    # -- messages -------------------------------------------------------------------------
    def handle(self, message: dict[str, Any], now: float) -> list[dict[str, Any]]:
        out = self.advance(now)
        kind = message.get("type")
        if self.sensor.lost:
            pass  # a robot that lost the line only answers with its state
        elif kind == "step" and self.action is None:
            target = int(message["target"])
            if target == self.pose.waypoint + 1:
                planned = message.get("time")
                planned = float(planned) if isinstance(planned, (int, float)) and math.isfinite(planned) and planned > 0 else None
                self._start_step(target, float(message["distance"]), message.get("cell"), now, planned)
        elif kind == "turn" and self.action is None:
            heading = int(message["heading"]) % 8
            turns = min((heading - self.pose.heading) % 8, (self.pose.heading - heading) % 8)
            if turns:
                self.sensor.sense(INTERSECTION)
                self.action = _Action("turn", self.pose.waypoint, now + turns * self.turn_time, now, None, self.pose.cell, heading, 0.0)
                self.activity = "turning"
        elif kind == "wait" and self.action is None:
            self.activity = "waiting"
        out += self.advance(now)
        out.append(self.state(ack=message.get("seq")))
        return out

    def _start_step(self, target: int, distance: float, cell: Any, now: float, planned: float | None = None) -> None:
        outcome = self.drive.step(distance, self.speed, cell is not None, planned)
        finish = math.inf if outcome.fails else now + outcome.stall + outcome.duration
        self.action = _Action("step", target, finish, now + outcome.stall, outcome, None if cell is None else tuple(cell), self.pose.heading, distance)
        self.activity = "moving"
        for reading in outcome.readings[:-1]:
            self.sensor.sense(reading)
        if outcome.fails:
            self.sensor.sense(outcome.readings[-1])
            self.activity = "failed"
            self._record(now)

    def next_time(self) -> float | None:
        """When the current action completes (None when idle or failed for good)."""
        if self.action is None or math.isinf(self.action.finish):
            return None
        return self.action.finish

    def advance(self, now: float) -> list[dict[str, Any]]:
        """Complete the action due by ``now``; returns the state report it causes."""
        action = self.action
        if action is None or action.finish > now + TOLERANCE:
            return []
        self.action = None
        if action.kind == "turn":
            self.pose.heading = action.heading
        else:
            assert action.outcome is not None
            self._record(action.start_moving)
            self.sensor.sense(action.outcome.readings[-1])
            self.pose.waypoint = action.target
            self.pose.position += action.distance
            self.pose.cell = action.cell
            self._record(action.finish)
        self.activity = "idle"
        return [self.state()]

    def _record(self, time: float) -> None:
        if time > self.trace[-1][0] + TOLERANCE or abs(self.pose.position - self.trace[-1][1]) > TOLERANCE:
            self.trace.append((max(time, self.trace[-1][0]), self.pose.position))

    def state(self, *, ack: Any = None) -> dict[str, Any]:
        self.seq += 1
        return {
            "type": "state",
            "seq": self.seq,
            "robot": self.name,
            "ack": ack,
            "waypoint": self.pose.waypoint,
            "cell": None if self.pose.cell is None else list(self.pose.cell),
            "heading": self.pose.heading,
            "position": self.pose.position,
            "sensor": self.sensor.state,
            "busy": self.action is not None,
            "activity": self.activity,
        }

    def realised_breakpoints(self, end: float) -> tuple[tuple[float, float], ...]:
        """The robot's true (time, arc length) motion, held to ``end``."""
        points = list(self.trace)
        if self.action is not None and self.action.kind == "step" and not math.isinf(self.action.finish):
            # Moving when the run stopped: part of the way along the current step.
            a = self.action
            if end > a.start_moving:
                frac = min(1.0, (end - a.start_moving) / max(a.finish - a.start_moving, TOLERANCE))
                points.append((a.start_moving, self.pose.position))
                points.append((end, self.pose.position + frac * a.distance))
        if points[-1][0] < end:
            points.append((end, points[-1][1]))
        return tuple(_compress(points))


def _compress(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Drop repeated points and interior points of straight pieces."""
    out: list[tuple[float, float]] = []
    for t, x in points:
        if out and abs(t - out[-1][0]) <= TOLERANCE and abs(x - out[-1][1]) <= TOLERANCE:
            continue
        if out and t < out[-1][0]:
            t = out[-1][0]
        if len(out) >= 2:
            (t0, x0), (t1, x1) = out[-2], out[-1]
            if t1 > t0 and t > t1 and abs((x1 - x0) / (t1 - t0) - (x - x1) / (t - t1)) <= 1e-9:
                out[-1] = (t, x)
                continue
        out.append((t, x))
    return out
