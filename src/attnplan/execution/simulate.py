"""Running a plan through the controller and simulated robots on a discrete-event clock.

Nothing sleeps: the next event (a message arriving, a robot finishing a step, a controller
timeout) is taken from a heap and the clock jumps to it, so a thousand faulty runs of a
mission take seconds. The controller's timer is not in the heap: its next deadline changes
only with the controller's own events, so it is asked once after each and fires only when
something is due. Messages go through an in-process transport that loses each one with
the fault model's probability and delivers the others after its latency, in order.

Every run is judged twice: by what the arbiter granted (``max_supervised``) and,
independently, by the plan checker on the realised run (true robot motion as policies,
grants as attention): its capacity, attention and skill violations are the run's
``violations``. With confirmations, the realised motion is also compared with the attention
log: a robot inside a segment before its operators confirmed is an ``unconfirmed`` entry.
Simulated operators confirm after a drawn delay (:class:`Confirmations`), or miss an offer.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..check import check_collisions, check_plan, min_separation
from ..model import Attention, Distribution, Plan, Policy, Problem
from .controller import Controller, ControllerOptions, ExecutionResult
from ..waypoints import route_for
from .robot import FaultModel, LineSensorFSM, Pose, RobotAgent, SimulatedDrive
from .track import RobotFailure


class InProcessLink:
    """Messages inside one process (simulation): each lost with ``loss``, else delivered after
    ``latency`` plan seconds, in order per channel."""

    def __init__(self, loss: float, latency: float, rng: np.random.Generator) -> None:
        self.loss, self.latency, self.rng = loss, latency, rng
        self.last: dict[Any, float] = {}
        self.sent = 0
        self.lost = 0

    def transmit(self, now: float, channel: Any) -> float | None:
        """Arrival time of a message sent now on ``channel``, or None when it is lost."""
        self.sent += 1
        if self.loss > 0 and self.rng.random() < self.loss:
            self.lost += 1
            return None
        arrival = max(now + self.latency, self.last.get(channel, 0.0))
        self.last[channel] = arrival
        return arrival


@dataclass(frozen=True)
class Confirmations:
    """How simulated operators answer offers: after a ``delay`` drawn from its distribution
    (``simulate --confirm-delay``), missing an offer altogether with probability ``miss``."""

    delay: Distribution = Distribution("constant")
    miss: float = 0.0

    def draw(self, rng: np.random.Generator) -> float | None:
        """One operator's delay (None: it never answers)."""
        if self.miss > 0 and rng.random() < self.miss:
            return None
        return self.delay.draw(rng)


@dataclass(frozen=True)
class RunResult:
    """One simulated execution: the controller's result and the realised motion."""

    execution: ExecutionResult
    policies: tuple[Policy, ...]
    attention: tuple[Attention, ...]
    makespan: float | None  # when the last robot reached its goal (None: not all did)
    violations: tuple[str, ...]
    messages: int
    lost: int
    collisions: tuple[str, ...] = ()  # robots sharing a map that came closer than 2r
    min_separation: float | None = None  # the closest two robots came (None: no bodies, or none near)
    unconfirmed: tuple[str, ...] = ()  # robots inside a segment before their operators confirmed
    overtime: tuple[str, ...] = ()  # operators kept past their shift by a late robot

    @property
    def overtime_seconds(self) -> float:
        """The longest an operator was kept past the end of a shift (0: never)."""
        return shift_overrun(self.execution.attention, self.team)

    team: tuple = ()  # the plan's named operators (for overtime_seconds)
    timed_out: bool = False  # stopped at the wall-clock limit of a run (judged as far as it got)

    @property
    def completed(self) -> bool:
        return self.execution.completed and self.makespan is not None

    @property
    def max_supervised(self) -> int:
        return self.execution.max_supervised

    @property
    def failures(self) -> tuple[RobotFailure, ...]:
        return self.execution.failures


def run_plan(
    plan: Plan,
    faults: FaultModel = FaultModel(),
    *,
    rng: np.random.Generator,
    options: ControllerOptions = ControllerOptions(),
    robot_faults: Mapping[str, FaultModel] | None = None,
    on_event: Callable[[float, str], None] | None = None,
    confirmations: Confirmations | None = None,
    time_limit: float | None = None,
) -> RunResult:
    """Execute ``plan`` once with simulated robots; see the module docstring.

    ``robot_faults`` gives some robots a drive of their own (the others use ``faults``);
    message loss and latency are always ``faults``'s. ``on_event`` receives the
    controller's progress lines. A run still going after ``time_limit`` wall seconds is
    stopped where it is (``RunResult.timed_out``) and judged as far as it got.
    """
    mission = SimulatedMission(plan, faults, rng=rng, options=options, robot_faults=robot_faults, on_event=on_event, confirmations=confirmations)
    mission.run(time_limit)
    return mission.finish()


class SimulatedMission:
    """One simulated execution as a queue of events (messages, robot wake-ups, controller
    timers, simulated confirmations): :func:`run_plan` takes them as fast as it can, the
    live console's driver (execution/live.py) at the wall clock's pace.

    With ``confirmations`` None and confirmation on, nobody confirms by simulation: people
    do, through :meth:`confirm` (the console)."""

    def __init__(
        self,
        plan: Plan,
        faults: FaultModel = FaultModel(),
        *,
        rng: np.random.Generator,
        options: ControllerOptions = ControllerOptions(),
        robot_faults: Mapping[str, FaultModel] | None = None,
        on_event: Callable[[float, str], None] | None = None,
        confirmations: Confirmations | None = None,
    ) -> None:
        self.plan, self.rng, self.confirmations = plan, rng, confirmations
        self.heap: list[tuple[float, int, str, Any]] = []
        self.counter = itertools.count()
        simulated = options.confirm_timeout is not None and confirmations is not None
        # Each check takes its own drawn time (the plan reserved its high end or 95% quantile).
        self.controller = Controller(
            plan, options, on_event=on_event, check_time=lambda name, check: check.supervision.draw(rng),
            on_offer=self._offered if simulated else None,
        )
        self.link = InProcessLink(faults.message_loss, faults.latency, rng)
        self.agents: dict[str, RobotAgent] = {}
        for robot in plan.robots:
            route = route_for(robot)
            self.agents[robot.name] = RobotAgent(
                robot.name, robot.speed, SimulatedDrive((robot_faults or {}).get(robot.name, faults), rng),
                pose=Pose(0, route.cells[0], route.headings[0], 0.0), sensor=LineSensorFSM(),
            )
        self.robot_wake: dict[str, float] = {}
        self.channels = {r.name: (("robot", r.name), ("controller", r.name)) for r in plan.robots}  # each in order
        self.now = 0.0
        self.timed_out = False
        self._to_robots(0.0, self.controller.start(0.0))
        self.timer_at = self._deadline()

    @property
    def done(self) -> bool:
        return self.controller.done

    def next_time(self) -> float | None:
        """When the next event is due (None: nothing left to happen)."""
        due = min(self.heap[0][0], self.timer_at) if self.heap else self.timer_at
        return None if due == math.inf else max(due, self.now)

    def _deadline(self) -> float:
        """The controller's next timer (inf: none): asked after each of its events only."""
        deadline = self.controller.next_deadline()
        return math.inf if deadline is None else deadline

    def _offered(self, now: float, robot: str, segment: int, operator: int) -> None:
        delay = self.confirmations.draw(self.rng)
        if delay is not None:
            self._post(now + delay, "confirm", (operator, robot, segment))

    def _post(self, time: float, kind: str, payload: Any) -> None:
        heapq.heappush(self.heap, (time, next(self.counter), kind, payload))

    def _to_robots(self, now: float, outgoing) -> None:
        for name, message in outgoing:
            arrival = self.link.transmit(now, self.channels[name][0])
            if arrival is not None:
                heapq.heappush(self.heap, (arrival, next(self.counter), "to_robot", (name, message)))

    def _to_controller(self, now: float, name: str, messages) -> None:
        for message in messages:
            arrival = self.link.transmit(now, self.channels[name][1])
            if arrival is not None:
                heapq.heappush(self.heap, (arrival, next(self.counter), "to_controller", (name, message)))

    def _wake(self, name: str) -> None:
        """Post robot ``name``'s next wake-up (when its action completes)."""
        wake = self.agents[name].next_time()
        if wake is not None and self.robot_wake.get(name) != wake:
            self.robot_wake[name] = wake
            self._post(wake, "robot_wake", name)

    def run(self, time_limit: float | None = None) -> None:
        """Take every event as fast as possible, to the end of the run; after ``time_limit``
        wall seconds (None: none), stop the run where it is (the controller aborts it)."""
        heap, controller = self.heap, self.controller
        deadline = math.inf if time_limit is None else time.monotonic() + time_limit
        count = 0
        while not controller.done and (heap or self.timer_at < math.inf):
            self.step()
            count += 1
            if count % 1024 == 0 and time.monotonic() > deadline:
                self.timed_out = True
                limit = f"time limit: the run was stopped after {time_limit:g} wall seconds, at t={self.now:.3f}"
                self._to_robots(self.now, controller.abort(self.now, limit, limit))
                return

    def step(self) -> None:
        """Take the next event."""
        if not self.heap or self.timer_at < self.heap[0][0]:
            self.timer(self.timer_at)
            return
        now, _, kind, payload = heapq.heappop(self.heap)
        self.now = now
        if kind == "to_robot":
            name, message = payload
            self._to_controller(now, name, self.agents[name].handle(message, now))
            self._wake(name)
        elif kind == "robot_wake":
            if self.robot_wake.get(payload) == now:
                del self.robot_wake[payload]
                self._to_controller(now, payload, self.agents[payload].advance(now))
            self._wake(payload)
        elif kind == "to_controller":
            name, message = payload
            self._to_robots(now, self.controller.on_message(name, message, now))
            self.timer_at = self._deadline()
        else:  # confirm
            self.confirm(*payload, now)

    def confirm(self, operator: int | str, robot: str, segment: int, now: float) -> str | None:
        """An operator confirms (a simulated one, or a person at the console); why not, or None."""
        self.now = max(self.now, now)
        reason, outgoing = self.controller.confirm(operator, robot, segment, self.now)
        self._to_robots(self.now, outgoing)
        self.timer_at = self._deadline()
        return reason

    def timer(self, now: float) -> None:
        """Run the controller's timer at ``now`` (the live driver's clock)."""
        self.now = max(self.now, now)
        self._to_robots(self.now, self.controller.on_timer(self.now))
        self.timer_at = self._deadline()

    def finish(self) -> RunResult:
        """End the run (the watchdog when nothing can happen any more) and judge it."""
        controller, plan = self.controller, self.plan
        if not controller.done:  # nothing left to happen: the controller waits for ever
            controller.on_timer(max(self.now, controller.watchdog))
        execution = controller.result()
        end = execution.end_time
        policies = tuple(
            true_motion(planned, self.agents[r.name].realised_breakpoints(end)) for r, planned in zip(plan.robots, plan.policies, strict=True)
        )
        makespan = None
        if execution.completed:
            makespan = max((p.finish_time for p in policies), default=0.0)
        violations, overtime = realised_violations(plan, policies, execution.attention)
        collisions, separation = realised_collisions(plan, policies)
        unconfirmed = unconfirmed_entries(plan, policies, execution.log)
        return RunResult(
            execution, policies, execution.attention, makespan, violations, self.link.sent, self.link.lost, collisions, separation, unconfirmed, overtime,
            plan.team, self.timed_out,
        )


def true_motion(planned: Policy, points: tuple[tuple[float, float], ...]) -> Policy:
    """A simulated robot's motion from its step ends ``points``: the simulated drive moves each
    step at one speed. For a robot whose plan gives speeds (format 2) the motion is written in
    that form too, speeds and all: where its speed changes at a step's end the change is
    instant (two breakpoints at one time), which ``check`` reports for a robot with
    acceleration limits; a realised run is recorded as it was, not as the plan wished."""
    if planned.velocities is None:
        return Policy(points)
    times: list[tuple[float, float]] = [points[0]]
    speeds = [0.0]
    for (ta, xa), (tb, xb) in zip(points, points[1:]):
        if tb <= ta:
            continue
        pace = max(0.0, (xb - xa) / (tb - ta))
        if pace != speeds[-1]:
            times.append((ta, xa))
            speeds.append(pace)
        times.append((tb, xb))
        speeds.append(pace)
    if speeds[-1] != 0.0:
        times.append(times[-1])
        speeds.append(0.0)
    return Policy(tuple(times), tuple(speeds))


def reported_policy(positions: tuple[float, ...], arrivals: list[tuple[float, int]], releases: list[tuple[float, int]], end: float) -> Policy:
    """A robot's motion as it reported it, for links that see no true motion (TCP, serial,
    VDA 5050): at a waypoint from its first report there until the controller released the
    way beyond it (it cannot have left before: the first release past the waypoint), then
    straight on to the next waypoint it reported; held to ``end``. ``arrivals`` and
    ``releases`` are (plan time, waypoint) in time order. Each stay it gives holds the true
    one (left no earlier, reported no later), so supervision judged on it is judged on the
    safe side; the realised order of moves is the controller's."""
    points = [(0.0, 0.0)]
    for t, k in arrivals:
        x = positions[k]
        t_prev, x_prev = points[-1]
        leave = next((r for r, w in releases if positions[w] > x_prev + 1e-12), t_prev)
        leave = min(max(leave, t_prev), t)
        if leave > t_prev:
            points.append((leave, x_prev))
        points.append((max(t, points[-1][0]), x))
    if points[-1][0] < end:
        points.append((end, points[-1][1]))
    out: list[tuple[float, float]] = []
    for t, x in points:
        if out and t <= out[-1][0] + 1e-12 and abs(x - out[-1][1]) <= 1e-12:
            continue
        out.append((t, x))
    return Policy(tuple(out))


def shift_overrun(attention, team) -> float:
    """The longest any attention entry runs past the end of the shift it started in."""
    worst = 0.0
    for a in attention:
        if not team or team[a.operator].available is None:
            continue
        for start, end in team[a.operator].available:
            if start - 1e-9 <= a.start <= end + 1e-9:
                worst = max(worst, a.end - end)
                break
    return worst


def unconfirmed_entries(plan: Plan, policies: tuple[Policy, ...], log) -> tuple[str, ...]:
    """Stays the realised motion began before as many operators as the segment needs had
    confirmed (per the attention log): independent of the controller's own gate."""
    confirmed: dict[tuple[str, int], list[float]] = {}
    for record in log:
        if record.confirmed is not None and not record.dropped:
            confirmed.setdefault((record.robot, record.segment), []).append(record.confirmed)
    out = []
    for robot, policy in zip(plan.robots, policies, strict=True):
        reached = policy.breakpoints[-1][1]
        for k, (s, f) in enumerate(robot.critical):
            if reached <= s + 1e-9:
                break  # never got inside
            # The last moment at the segment's start; a robot parked in its first segment
            # (a dangerous start cell) is inside from the start.
            entry = policy.breakpoints[0][0] if robot.inside_from_start(k) else policy.departure(s)
            times = sorted(confirmed.get((robot.name, k), []))
            count = robot.need(k).operators
            if len(times) < count or times[count - 1] > entry + 1e-9:
                out.append(f"robot {robot.name} entered critical segment {k + 1} at t={entry:.3f} with {sum(t <= entry + 1e-9 for t in times)} of {count} operator(s) confirmed")
    return tuple(out)


def realised_collisions(plan: Plan, policies: tuple[Policy, ...]) -> tuple[tuple[str, ...], float | None]:
    """Collisions of a realised run of robots sharing a map, by the checker's exact test,
    and the closest the robots came; nothing for robots without a body."""
    if plan.robot_radius is None:
        return (), None
    robots = list(plan.robots)
    found = tuple(str(v) for v in check_collisions(robots, list(policies), plan.robot_radius))
    closest = min_separation(robots, list(policies), reach=2 * plan.robot_radius)
    return found, None if closest is None else closest[0]


def realised_plan(plan: Plan, run: RunResult, *, stats: dict[str, Any] | None = None) -> Plan:
    """The realised run as a plan (policies = true motion, attention = grants), for files."""
    return executed_plan(plan, run.policies, run.execution, run.makespan,
                         stats={"completed": run.completed, "messages": run.messages, "lost_messages": run.lost, **(stats or {})})


def executed_plan(plan: Plan, policies: tuple[Policy, ...], execution: ExecutionResult, makespan: float | None = None, *,
                  stats: dict[str, Any] | None = None) -> Plan:
    """A mission as it went, as a plan file (``show --compare``, ``check``): ``policies`` the
    robots' motion (simulated, or as real robots reported it), attention the controller's
    grants; ``makespan`` None: when the last robot stopped."""
    finish = max((p.finish_time for p in policies), default=0.0)
    makespan = makespan if makespan is not None else finish
    return Plan(
        operators=plan.operators,
        switch_time=plan.switch_time,
        robots=plan.robots,
        policies=policies,
        attention=execution.attention,
        makespan=makespan,
        lower_bound=min(plan.lower_bound, makespan),
        status="feasible",
        solver="realised",
        robot_radius=plan.robot_radius,
        team=plan.team,
        stats={
            "planned_makespan": plan.makespan,
            "planned_solver": plan.solver,
            "completed": execution.completed,
            "replans": execution.replans,
            "max_supervised": execution.max_supervised,
            "waiting": dict(execution.waiting),
            "failures": [str(f) for f in execution.failures] + list(execution.blocked),
            **(stats or {}),
        },
    )


def realised_violations(plan: Plan, policies: tuple[Policy, ...], attention: tuple[Attention, ...]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Capacity, attention and skill violations of a realised run, by the independent
    checker; and, apart, supervision past an operator's shift (a late robot is not left
    alone in a dangerous segment: overtime, not a danger).

    Realised robots may drive faster than planned and may stop short of their goal, so the
    checker sees each robot with the speed it really reached and the trajectory it really
    drove; only what concerns supervision is kept: more robots inside critical segments
    than operators, a stay that no operator covers, an operator on two robots at once or
    without the switch time. Supervision without a stay is no danger (a robot that failed
    at a segment's start keeps its operator) and is not counted.
    """
    robots = []
    for robot, policy in zip(plan.robots, policies, strict=True):
        reached = policy.breakpoints[-1][1]
        fastest = robot.speed
        for (ta, xa), (tb, xb) in zip(policy.breakpoints, policy.breakpoints[1:]):
            if tb > ta:
                fastest = max(fastest, (xb - xa) / (tb - ta))
        critical = tuple((s, min(f, reached)) for s, f in robot.critical if s < reached - 1e-9)
        # Checks took their drawn time, not the reserved one: the grants show how long.
        robots.append(replace(
            robot, length=max(reached, 0.0), speed=fastest * (1 + 1e-6), critical=critical, checks=(), needs=robot.needs[: len(critical)],
            acceleration=None, deceleration=None,  # judged on supervision only, not on its drive
        ))
    problem = Problem(plan.operators, tuple(robots), plan.switch_time, team=plan.team)
    finish = max((p.finish_time for p in policies), default=0.0)
    realised = Plan(plan.operators, plan.switch_time, tuple(robots), policies, attention, finish, 0.0, "feasible", "realised", team=plan.team)
    found = check_plan(problem, realised)
    violations = tuple(
        str(v) for v in found
        if v.kind in ("capacity", "attention", "skill") and "is not in a critical segment" not in v.message
    )
    return violations, tuple(str(v) for v in found if v.kind == "shift")


@dataclass(frozen=True)
class SimulationReport:
    """N runs of one plan: what ``attnplan simulate`` prints."""

    runs: tuple[RunResult, ...]
    operators: int
    planned_makespan: float

    @property
    def completed(self) -> int:
        return sum(r.completed for r in self.runs)

    @property
    def makespans(self) -> list[float]:
        return [r.makespan for r in self.runs if r.makespan is not None]

    def summary(self) -> dict[str, Any]:
        """The ``--json`` object."""
        spans = self.makespans
        waiting = [sum(r.execution.waiting.values()) for r in self.runs]
        held = [sum(r.execution.held.values()) for r in self.runs]
        return {
            "runs": len(self.runs),
            "completed": self.completed,
            "operators": self.operators,
            "max_supervised": [r.max_supervised for r in self.runs],
            "violations": sum(len(r.violations) for r in self.runs),
            "collisions": sum(len(r.collisions) for r in self.runs),
            "min_separation": min((r.min_separation for r in self.runs if r.min_separation is not None), default=None),
            "planned_makespan": self.planned_makespan,
            "mean_makespan": float(np.mean(spans)) if spans else None,
            "p95_makespan": float(np.percentile(spans, 95)) if spans else None,
            "replans": sum(r.execution.replans for r in self.runs),
            "mean_waiting": float(np.mean(waiting)) if waiting else 0.0,
            # Runs in which the arbiter held a robot for an operator: without it, more robots
            # than operators would have been inside critical segments at once.
            "held_runs": sum(1 for h in held if h > 1e-9),
            "mean_held": float(np.mean(held)) if held else 0.0,
            "unconfirmed_entries": sum(len(r.unconfirmed) for r in self.runs),
            "overtime": sum(len(r.overtime) for r in self.runs),
            "max_overtime": max((r.overtime_seconds for r in self.runs), default=0.0),
            "lapsed_offers": sum(1 for r in self.runs for rec in r.execution.log if rec.dropped),
            "median_confirm_delay": _median([rec.confirmed - rec.offered for r in self.runs for rec in r.execution.log if rec.confirmed is not None and not rec.dropped]),
            "timed_out": sum(r.timed_out for r in self.runs),
            "messages": sum(r.messages for r in self.runs),
            "lost_messages": sum(r.lost for r in self.runs),
            "failures": [
                {"run": k + 1, "report": str(f)}
                for k, r in enumerate(self.runs) for f in ((r.execution.aborted,) if r.timed_out else (*r.failures, *r.execution.blocked))
            ],
        }


def simulate(
    plan: Plan,
    runs: int = 1,
    faults: FaultModel = FaultModel(),
    *,
    seed: int = 0,
    options: ControllerOptions = ControllerOptions(),
    on_event=None,
    confirmations: Confirmations | None = None,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
    time_limit: float | None = None,
) -> SimulationReport:
    """Run ``plan`` ``runs`` times with independent seeded faults.

    Run k draws its faults from ``SeedSequence(seed).spawn(runs)[k]`` and re-plans with seed
    k, so the report is the same whatever ``workers``: the number of processes that share
    the runs (1: this one). ``progress(done, runs)`` is told as runs complete; ``on_event``
    receives run 1's controller lines; ``time_limit`` stops a run after that many wall
    seconds (:func:`run_plan`).

    Examples
    --------
    >>> from attnplan.model import Robot, Problem
    >>> from attnplan.planning.planner import solve
    >>> problem = Problem(1, (Robot("a", 10, 1, ((2, 4),)), Robot("b", 10, 1, ((2, 4),))))
    >>> report = simulate(solve(problem, "greedy"), 5, FaultModel(speed_noise=0.2, message_loss=0.1), seed=1)
    >>> report.completed, max(report.summary()["max_supervised"]), report.summary()["violations"]
    (5, 1, 0)
    """
    job = _Runs(plan, faults, seed, options, confirmations, time_limit)
    results: list[RunResult | None] = [None] * runs
    done = 0

    def finished(k: int, result: RunResult) -> None:
        nonlocal done
        results[k] = result
        done += 1
        if progress is not None:
            progress(done, runs)

    first = 0
    if runs > 0 and (on_event is not None or workers <= 1 or runs == 1):  # run 1's events are told here, in this process
        finished(0, job.run(0, on_event))
        first = 1
    if workers <= 1:
        for k in range(first, runs):
            finished(k, job.run(k))
    elif first < runs:
        for k, result in _in_processes(job, range(first, runs), workers):
            finished(k, result)
    return SimulationReport(tuple(results), plan.operators, plan.makespan)


@dataclass(frozen=True)
class _Runs:
    """Everything a run needs but its number: what a worker process is given once."""

    plan: Plan
    faults: FaultModel
    seed: int
    options: ControllerOptions
    confirmations: Confirmations | None
    time_limit: float | None

    def run(self, k: int, on_event=None) -> RunResult:
        """Run k (0-based), seeded by its number alone."""
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(k,)))  # = SeedSequence(seed).spawn(runs)[k]
        return run_plan(
            self.plan, self.faults, rng=rng, options=replace(self.options, seed=k), on_event=on_event,
            confirmations=self.confirmations, time_limit=self.time_limit,
        )


_WORKER_RUNS: _Runs | None = None


def _worker_start(job: _Runs) -> None:
    import signal

    global _WORKER_RUNS
    _WORKER_RUNS = job
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: no worker tracebacks


def _worker_chunk(ks: list[int]) -> list[tuple[int, RunResult]]:
    assert _WORKER_RUNS is not None
    return [(k, _WORKER_RUNS.run(k)) for k in ks]


def _in_processes(job: _Runs, ks: range, workers: int):
    """(k, result) of every run in ``ks``, from ``workers`` processes, as they complete."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    from ..errors import ExecutionError

    # Chunks small enough to keep both the processes and a progress bar busy, large enough
    # that sending a plan's results back costs little next to running them.
    size = max(1, min(50, len(ks) // (workers * 8)))
    chunks = [list(ks[i : i + size]) for i in range(0, len(ks), size)]
    # Spawned, not forked: a worker owes nothing to the state (threads, locks) of this one.
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(min(workers, len(chunks)), mp_context=context, initializer=_worker_start, initargs=(job,))
    try:
        for future in as_completed([pool.submit(_worker_chunk, chunk) for chunk in chunks]):
            yield from future.result()
    except BrokenProcessPool as exc:
        raise ExecutionError(f"a simulation worker process died ({exc}); run again on fewer worker processes, or in this process alone") from None
    except BaseException:  # Ctrl-C, SIGTERM, a failing run: stop the workers now, not after their chunks
        for process in list(getattr(pool, "_processes", {}).values()):
            process.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


def realised_timelines(report: SimulationReport) -> list[tuple[tuple[Policy, ...], tuple[Attention, ...]]]:
    """Per run, the realised policies and attention (for the planned-vs-realised figure)."""
    return [(r.policies, r.attention) for r in report.runs]


def _median(values: list[float]) -> float | None:
    return float(np.median(values)) if values else None
