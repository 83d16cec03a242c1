"""The two ends of a TCP or serial link, sans-IO: :class:`ControllerSession` wraps the
controller, :class:`RobotSession` a robot agent; the links (``links.py``) only move lines
and keep the clock.

A connection starts with a challenge-response handshake (``hello``, ``challenge``, ``auth``,
then ``welcome`` or ``refused``; see ``authentication.py``): the shared secret never
travels, and every later message in either direction carries an HMAC-SHA256 tag (``mac``)
under a key of that session alone, and commands and states a ``seq`` above the last one of
that session, so a recorded session cannot be replayed.
"""

from __future__ import annotations

import hmac
import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import ExecutionError
from ..files import load_state_file, save_state_file
from ..model import Plan, Policy
from .authentication import controller_proof, is_nonce, new_nonce, seal, session_key, tag_ok
from .controller import Controller, ControllerOptions
from .protocol import MessageError, decode, validate_state
from .robot import FaultModel, LineSensorFSM, Pose, RobotAgent, SimulatedDrive
from .simulate import reported_policy

logger = logging.getLogger(__name__)

# Challenges kept per connection (a serial robot repeats hello until answered), and in all.
_CHALLENGES_PER_PEER = 4
_CHALLENGES_IN_ALL = 256


# ---------------------------------------------------------------------------------------
# The controller's side of any link (sans-IO): admission, decoding, routing, clock


class ControllerSession:
    """Wraps a :class:`Controller` for a link: connections are opaque ids.

    A connection must first complete the handshake (``hello``, ``challenge``, ``auth``; see
    authentication.py): an auth whose tag is wrong (a wrong secret, a replayed or recorded
    auth), an unknown name, or a name already connected is refused and the connection
    closed. After that every message must carry a correct tag under the session key, and
    states a ``seq`` above the last one (the controller drops stale ones). Malformed or unknown
    messages are logged and answered with ``error``; they never stop the controller. The
    mission starts once every robot is connected; ``wall`` times (seconds) are turned into
    plan time by ``time_scale``. ``handshake_timeout``: a challenge older than this is no
    longer accepted.
    """

    def __init__(
        self,
        plan: Plan,
        secret: bytes,
        *,
        time_scale: float = 1.0,
        options: ControllerOptions = ControllerOptions(),
        on_event: Callable[[float, str], None] | None = None,
        exclusive_names: bool = True,
        handshake_timeout: float = 10.0,
    ) -> None:
        self.controller = Controller(plan, options, on_event=on_event)
        self.secret, self.time_scale, self.on_event = secret, time_scale, on_event
        self.exclusive_names = exclusive_names
        self.handshake_timeout = handshake_timeout
        self.name_of: dict[Any, str] = {}
        self.conn_of: dict[str, Any] = {}
        self.keys: dict[Any, bytes] = {}  # per admitted connection: its session key
        # Per connection: challenge nonce -> (robot name, robot nonce, wall time issued).
        self.challenges: dict[Any, dict[str, tuple[str, str, float]]] = {}
        self.started_at: float | None = None
        self.rejected = 0
        # The motion as the robots reported it (realised_policies): per robot the (plan time,
        # waypoint) of each new waypoint reported and of each step sent.
        self.arrivals: dict[str, list[tuple[float, int]]] = {name: [] for name in self.controller.tracks}
        self.releases: dict[str, list[tuple[float, int]]] = {name: [] for name in self.controller.tracks}

    @property
    def done(self) -> bool:
        return self.controller.done

    @property
    def waiting_for(self) -> list[str]:
        return [n for n in self.controller.tracks if n not in self.conn_of]

    def plan_time(self, wall: float) -> float:
        return 0.0 if self.started_at is None else (wall - self.started_at) / self.time_scale

    def wall_time(self, plan_time: float) -> float:
        assert self.started_at is not None
        return self.started_at + plan_time * self.time_scale

    def _route(self, outgoing) -> list[tuple[Any, dict[str, Any]]]:
        routed = []
        for name, message in outgoing:
            conn = self.conn_of.get(name)
            if conn is not None:
                routed.append((conn, seal({**message, "robot": name}, self.keys[conn])))
                if message.get("type") == "step":
                    self.releases[name].append((self.controller.now, message["target"]))
        return routed

    def _reported(self, name: str, now: float) -> None:
        """Note robot ``name``'s waypoint if the controller has taken a new one from it."""
        k = self.controller.tracks[name].waypoint
        arrivals = self.arrivals[name]
        if k > (arrivals[-1][1] if arrivals else 0):
            arrivals.append((now, k))

    def realised_policies(self) -> tuple[Policy, ...]:
        """Each robot's motion as it reported it, in the plan's order (simulate.reported_policy):
        what an executed run over TCP or serial is judged on (simulate.realised_violations,
        realised_collisions), as VDA 5050 runs are on their states."""
        end = self.controller.result().end_time
        return tuple(
            reported_policy(track.route.positions, self.arrivals[name], self.releases[name], end)
            for name, track in self.controller.tracks.items()
        )

    def _reject(self, conn: Any, why: str) -> list[tuple[Any, dict[str, Any]]]:
        self.rejected += 1
        name = self.name_of.get(conn)
        logger.warning("rejected a message from %s: %s", name or "unidentified peer", why)
        if name is None:
            return [(conn, {"type": "error", "reason": why})]
        return [(conn, seal({"type": "error", "robot": name, "reason": why}, self.keys[conn]))]

    def receive(self, conn: Any, line: bytes, wall: float) -> tuple[list[tuple[Any, dict[str, Any]]], bool]:
        """Handle one line from ``conn``; returns the messages to send and whether to close it."""
        try:
            message = decode(line)
        except ValueError as exc:
            return self._reject(conn, f"malformed message (not JSON: {exc})"), conn not in self.name_of
        kind = message.get("type") if isinstance(message, dict) else None
        admitted = conn in self.name_of
        # On a shared channel a robot that says hello again may have restarted: it is
        # challenged afresh, and re-admitted only once it has passed every check.
        if kind == "hello" and (not admitted or not self.exclusive_names):
            return self._challenge(conn, message, wall)
        if kind == "auth" and conn in self.challenges:
            return self._auth(conn, message, wall)
        if not admitted:
            return self._refuse(conn, "the first message must be hello")
        name = self.name_of[conn]
        if not tag_ok(message, self.keys[conn]):
            return self._reject(conn, "bad or missing tag"), False
        if kind != "state":
            shown = kind if isinstance(message, dict) else type(message).__name__
            return self._reject(conn, f"unknown message type {shown!r}"), False
        if self.started_at is None:
            try:  # nothing to do yet, but a bad message is still rejected
                state = validate_state(message, self.controller.tracks[name].route)
                if state["robot"] != name:
                    raise MessageError(f"state of robot {state['robot']!r} sent by {name!r}")
            except MessageError as exc:
                return self._reject(conn, str(exc)), False
            return [], False
        now = self.plan_time(wall)
        try:
            out = self.controller.on_message(name, message, now)
        except MessageError as exc:
            return self._reject(conn, str(exc)), False
        self._reported(name, now)
        return self._route(out) + self.farewell(), False

    def _challenge(self, conn: Any, message: dict[str, Any], wall: float) -> tuple[list[tuple[Any, dict[str, Any]]], bool]:
        name, nonce = message.get("robot"), message.get("nonce")
        if not isinstance(name, str) or len(name) > 256 or not is_nonce(nonce):
            return self._refuse(conn, "hello needs a robot name and a nonce")
        pending = self.challenges.setdefault(conn, {})
        if len(pending) >= _CHALLENGES_PER_PEER:
            del pending[next(iter(pending))]  # the oldest: a robot answers its latest hello
        while sum(len(p) for p in self.challenges.values()) >= _CHALLENGES_IN_ALL:
            oldest = min(((c, n) for c, p in self.challenges.items() for n in p), key=lambda cn: self.challenges[cn[0]][cn[1]][2])
            del self.challenges[oldest[0]][oldest[1]]
        ours = new_nonce()
        pending[ours] = (name, nonce, wall)
        challenge = {"type": "challenge", "robot": name, "nonce": nonce, "challenge": ours, "proof": controller_proof(self.secret, name, nonce, ours)}
        return [(conn, challenge)], False

    def _auth(self, conn: Any, message: dict[str, Any], wall: float) -> tuple[list[tuple[Any, dict[str, Any]]], bool]:
        issued = self.challenges[conn].pop(message.get("challenge"), None) if isinstance(message.get("challenge"), str) else None
        if not self.challenges[conn]:
            del self.challenges[conn]
        if issued is None or issued[0] != message.get("robot"):
            return self._refuse(conn, "auth for no challenge of ours")
        name, nonce, when = issued
        key = session_key(self.secret, name, message["challenge"], nonce)
        if not tag_ok(message, key):
            # An unauthenticated peer's refusal names no robot: on a shared channel the
            # robot of that name would hear it (and a welcomed robot ignores refusals anyway).
            return self._refuse(conn, "wrong shared secret (the auth's tag is wrong)", claimed=name)
        if wall - when > self.handshake_timeout:
            return self._refuse(conn, f"handshake not completed within {self.handshake_timeout:g} s")
        return self._admit(conn, name, message.get("state"), key, wall)

    def _admit(self, conn: Any, name: str, state: Any, key: bytes, wall: float) -> tuple[list[tuple[Any, dict[str, Any]]], bool]:
        if name not in self.controller.tracks:
            return self._refuse(conn, f"unknown robot {name!r}", name, key=key)
        if name in self.conn_of and self.exclusive_names:
            return self._refuse(conn, f"robot {name} is already connected", name, key=key)
        track = self.controller.tracks[name]
        if state is not None:
            try:
                validate_state(state, track.route)
            except MessageError as exc:
                return self._refuse(conn, f"bad state in auth: {exc}", name, key=key)
            if state["robot"] != name:
                return self._refuse(conn, f"bad state in auth: state of robot {state['robot']!r} in the auth of {name!r}", name, key=key)
            if self.started_at is None and state["waypoint"] != 0:
                return self._refuse(conn, f"reports waypoint {state['waypoint']} but the mission has not started (a stale state file?)", name, key=key)
        old = self.conn_of.get(name)
        if old is not None:  # only without exclusive names: the robot restarted
            self.lost(old, wall)
        self.name_of[conn], self.conn_of[name], self.keys[conn] = name, conn, key
        now = self.plan_time(wall)
        route = track.route
        pose = {"waypoint": track.waypoint, "cell": None if route.cells[track.waypoint] is None else list(route.cells[track.waypoint]),
                "heading": track.heading, "position": route.positions[track.waypoint]}
        welcome = {"type": "welcome", "robot": name, "time_scale": self.time_scale, "pose": pose, "speed": track.robot.speed}
        out: list[tuple[Any, dict[str, Any]]] = [(conn, seal(welcome, key))]
        if self.on_event:
            self.on_event(now, f"{name} connected" + ("" if state is None else f", reports waypoint {state['waypoint']}"))
        if self.started_at is not None:
            self.controller.on_connect(name, now)
            if state is not None and not self.controller.done:
                try:
                    out += self._route(self.controller.on_message(name, state, now))
                except MessageError as exc:  # pragma: no cover - validated above, its name too
                    logger.warning("%s: %s", name, exc)
                self._reported(name, now)
        elif not self.waiting_for:
            self.started_at = wall
            if self.on_event:
                self.on_event(0.0, f"all {len(self.conn_of)} robots connected: mission starts")
            out += self._route(self.controller.start(0.0))
        return out, False

    def _refuse(self, conn: Any, why: str, name: Any = None, *, claimed: Any = None, key: bytes | None = None) -> tuple[list[tuple[Any, dict[str, Any]]], bool]:
        """Refuse ``conn``; ``name`` (put in the refusal, tagged with ``key``) only for a peer
        that proved it knows the secret."""
        self.rejected += 1
        who = name if isinstance(name, str) else claimed
        logger.warning("refused a connection%s: %s", f" claiming robot {who!r}" if isinstance(who, str) else "", why)
        refusal = {"type": "refused", "reason": why}
        if isinstance(name, str) and key is not None:
            refusal = seal({**refusal, "robot": name}, key)
        return [(conn, refusal)], True

    def lost(self, conn: Any, wall: float) -> list[tuple[Any, dict[str, Any]]]:
        self.challenges.pop(conn, None)
        name = self.name_of.pop(conn, None)
        self.keys.pop(conn, None)
        if name is None or self.conn_of.get(name) != conn:
            return []
        del self.conn_of[name]
        if self.started_at is not None:
            self.controller.on_disconnect(name, self.plan_time(wall))
        return []

    def timer(self, wall: float) -> list[tuple[Any, dict[str, Any]]]:
        if self.started_at is None:
            return []
        return self._route(self.controller.on_timer(self.plan_time(wall))) + self.farewell()

    def deadline(self) -> float | None:
        """Wall time of the next timer, if any."""
        if self.started_at is None:
            return None
        due = self.controller.next_deadline()
        return None if due is None else self.wall_time(due)

    def farewell(self) -> list[tuple[Any, dict[str, Any]]]:
        if not self.controller.done:
            return []
        return [(conn, seal({"type": "finished", "robot": name}, self.keys[conn])) for name, conn in self.conn_of.items()]


# ---------------------------------------------------------------------------------------
# The robot's side of any link (sans-IO)


class NameTaken(ExecutionError):
    """The controller still holds a connection under this robot's name (maybe our own
    previous one, not yet seen to be dead): worth retrying for a while."""


class RobotSession:
    """A robot agent behind a link: the handshake, commands, and its state file.

    The state file (optional) holds the robot's pose after every completed step, so that a
    robot process restarted mid-mission resumes from where it was and reports that. Every
    message from the controller must carry a correct tag under the session key (the welcome
    too), and a command a ``seq`` above the last one of this session; others are dropped
    and logged. The robot's own messages after ``hello`` carry tags.
    """

    def __init__(
        self, name: str, secret: bytes, faults: FaultModel, rng: np.random.Generator, *, state_file: str | None = None, shared_channel: bool = False
    ) -> None:
        self.name, self.secret, self.faults, self.rng, self.state_file = name, secret, faults, rng, state_file
        self.shared_channel = shared_channel
        self.agent: RobotAgent | None = None
        self.time_scale = 1.0
        self.origin: float | None = None  # wall time of plan time 0 for this process
        self.finished = False
        self.saved_pose: Pose | None = self._load()
        self.welcomed = False  # in this connection's session
        self.ever_welcomed = False  # in any: a lost connection is then worth re-opening
        self.key: bytes | None = None  # the session key, once welcomed
        self.nonces: list[str] = []  # our hellos not yet answered (a serial robot repeats hello)
        self.candidates: dict[str, bytes] = {}  # challenge nonce -> session key of our auths
        self.high_seq = -1  # the last command seq of this session
        self.heard_at: float | None = None  # wall time of the last authenticated message

    def _load(self) -> Pose | None:
        if self.state_file is None:
            return None
        return load_state_file(self.state_file, "robot state file", lambda data: _pose_of(data, self.name))

    def _save(self) -> None:
        if self.state_file is None or self.agent is None:
            return
        pose = self.agent.pose
        save_state_file(self.state_file, {"robot": self.name, "waypoint": pose.waypoint, "cell": None if pose.cell is None else list(pose.cell), "heading": pose.heading, "position": pose.position})

    def now(self, wall: float) -> float:
        return 0.0 if self.origin is None else (wall - self.origin) / self.time_scale

    def new_connection(self) -> None:
        """A new connection (after a lost one): the next session needs a handshake of its own."""
        self.welcomed, self.key, self.nonces, self.candidates, self.high_seq = False, None, [], {}, -1

    def hello(self) -> dict[str, Any]:
        """A hello with a fresh nonce (no secret: the controller proves it knows it)."""
        nonce = new_nonce()
        self.nonces = [*self.nonces[-(_CHALLENGES_PER_PEER - 1):], nonce]
        return {"type": "hello", "robot": self.name, "nonce": nonce}

    def _state_now(self) -> dict[str, Any] | None:
        if self.agent is None and self.saved_pose is not None:
            # The agent that reports now is the one that drives on: its seqs go on rising.
            self.agent = self._agent(self.saved_pose)
        return None if self.agent is None else self.agent.state()

    def _agent(self, pose: Pose) -> RobotAgent:
        sensor = LineSensorFSM("intersection" if pose.cell is not None else "centred")
        return RobotAgent(self.name, 1.0, SimulatedDrive(self.faults, self.rng), pose=pose, sensor=sensor)

    def _sealed(self, messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
        assert self.key is not None
        return [seal(m, self.key) for m in messages]

    def _answer_challenge(self, message: dict[str, Any]) -> list[dict[str, Any]]:
        nonce, ours = message.get("nonce"), message.get("challenge")
        if nonce not in self.nonces or not is_nonce(ours):
            return []  # for another hello (another process of this name, or one we replaced)
        proof = message.get("proof")
        if not isinstance(proof, str) or not hmac.compare_digest(proof.encode("ascii", "replace"), controller_proof(self.secret, self.name, nonce, ours).encode()):
            if self.shared_channel:  # anyone on the channel may forge one: keep asking
                logger.warning("%s: ignored a challenge whose proof is wrong (wrong secret, or a forgery)", self.name)
                return []
            raise ExecutionError(f"robot {self.name}: the controller does not know our shared secret (is the secret right?)")
        self.nonces.remove(nonce)
        key = session_key(self.secret, self.name, ours, nonce)
        self.candidates[ours] = key
        while len(self.candidates) > _CHALLENGES_PER_PEER:
            del self.candidates[next(iter(self.candidates))]
        return [seal({"type": "auth", "robot": self.name, "challenge": ours, "state": self._state_now()}, key)]

    def _key_of(self, message: dict[str, Any]) -> bytes | None:
        """The session key under which ``message``'s tag is correct, if any."""
        keys = ([self.key] if self.key is not None else []) + list(self.candidates.values())
        return next((key for key in keys if tag_ok(message, key)), None)

    def receive(self, message: Any, wall: float) -> list[dict[str, Any]]:
        """Handle one message from the controller; returns the answers."""
        if not isinstance(message, dict):
            logger.warning("%s: ignored a message that is not an object", self.name)
            return []
        addressee = message.get("robot")
        if addressee != self.name and (addressee is not None or self.shared_channel):
            return []  # addressed to another robot (a shared radio channel)
        kind = message.get("type")
        if kind == "challenge":
            return [] if self.welcomed else self._answer_challenge(message)
        key = self._key_of(message)
        if kind == "refused" and key is None and (self.welcomed or self.shared_channel):
            # An untagged refusal: on a shared channel it is for another process claiming
            # our name (or a forgery); a welcomed robot ignores it anyway.
            logger.warning("%s: ignored an unauthenticated refusal: %s", self.name, message.get("reason"))
            return []
        if kind == "refused":
            reason = str(message.get("reason"))
            error = NameTaken if reason.endswith("is already connected") else ExecutionError
            raise error(f"controller refused robot {self.name}: {reason}")
        if key is None:
            logger.warning("%s: dropped a message with a bad or missing tag", self.name)
            return []
        seq = message.get("seq")
        if kind == "welcome":
            if key is self.key:
                logger.warning("%s: dropped a second welcome of this session (replayed?)", self.name)
                return []
            # The controller's latest admission is the one that counts (a shared channel may
            # see two auths of ours answered); older sessions' keys are dropped for good.
            while self.candidates:
                if self.candidates.pop(next(iter(self.candidates))) is key:
                    break
            self.key, self.high_seq, self.nonces = key, -1, []
        elif _is_int(seq) and seq <= self.high_seq:
            logger.warning("%s: dropped a message with an old seq %d (replayed?)", self.name, seq)
            return []
        if _is_int(seq):
            self.high_seq = seq
        self.heard_at = wall
        if kind == "welcome":
            self.welcomed = self.ever_welcomed = True
            self.time_scale = float(message.get("time_scale", 1.0))
            if self.origin is None:
                self.origin = wall
            if self.agent is None:
                raw = message["pose"]
                pose = self.saved_pose or Pose(int(raw["waypoint"]), None if raw["cell"] is None else tuple(raw["cell"]), int(raw["heading"]), float(raw["position"]))
                self.agent = self._agent(pose)
            self.agent.speed = float(message.get("speed", 1.0))
            return self._sealed([self.agent.state()])
        if kind == "finished":
            self.finished = True
            return []
        if kind == "error":
            logger.warning("%s: controller rejected our message: %s", self.name, message.get("reason"))
            return []
        if self.agent is None or kind not in ("step", "turn", "wait", "query"):
            logger.warning("%s: ignored message of type %r", self.name, kind)
            return []
        before = self.agent.pose.waypoint
        out = self.agent.handle(message, self.now(wall))
        if self.agent.pose.waypoint != before:
            self._save()
        return self._sealed(out)

    def wake_at(self) -> float | None:
        """Wall time at which the current action completes."""
        if self.agent is None or self.origin is None:
            return None
        due = self.agent.next_time()
        return None if due is None else self.origin + due * self.time_scale

    def advance(self, wall: float) -> list[dict[str, Any]]:
        if self.agent is None or self.key is None:
            return []
        before = self.agent.pose.waypoint
        out = self.agent.advance(self.now(wall))
        if self.agent.pose.waypoint != before:
            self._save()
        return self._sealed(out)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _pose_of(data: Any, name: str) -> Pose:
    """The pose in a robot state file's JSON; ValueError saying which field is wrong."""
    if not isinstance(data, dict):
        raise ValueError(f"a JSON object is expected, not {type(data).__name__}")
    missing = [key for key in ("waypoint", "cell", "heading", "position") if key not in data]
    if missing:
        raise ValueError(f"no {', '.join(missing)}")
    if "robot" in data and data["robot"] != name:
        raise ValueError(f"it is the state of robot {data['robot']!r}, not of {name!r}")
    waypoint, cell, heading, position = data["waypoint"], data["cell"], data["heading"], data["position"]
    if not _is_int(waypoint) or waypoint < 0:
        raise ValueError(f"waypoint must be a whole number >= 0, not {waypoint!r}")
    if cell is not None and not (isinstance(cell, list) and len(cell) == 2 and all(_is_int(c) for c in cell)):
        raise ValueError(f"cell must be a pair of whole numbers or null, not {cell!r}")
    if not _is_int(heading) or not 0 <= heading <= 7:
        raise ValueError(f"heading must be a whole number in 0..7, not {heading!r}")
    if not (isinstance(position, (int, float)) and not isinstance(position, bool) and math.isfinite(position) and position >= 0):
        raise ValueError(f"position must be a finite number >= 0, not {position!r}")
    return Pose(waypoint, None if cell is None else (cell[0], cell[1]), heading, float(position))
