"""Transports between the controller and the robots: in-process, TCP on loopback, serial.

All carry the same messages: one JSON object per line (UTF-8, ``\\n``-terminated). The
controller's commands carry sequence numbers that the robots' ``state`` answers acknowledge;
retries and timeouts live in the controller (``controller.py``), so every transport gets
them. A connection starts with a challenge-response handshake (``hello``, ``challenge``,
``auth``, then ``welcome`` or ``refused``; see :func:`session_key`): the shared secret never
travels, and every later message in either direction carries an HMAC-SHA256 tag (``mac``)
under a key of that session alone, so a recorded session cannot be replayed. On TCP the
connections still in the handshake are limited per source address and in all, and a new one
evicts the oldest instead of being turned away (:class:`PendingHandshakes`), so that peers
without the secret can delay a robot but not keep it out.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import ipaddress
import itertools
import json
import logging
import math
import os
import random
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ..errors import ExecutionError, InputError
from ..files import load_state_file, read_bytes, save_state_file
from ..model import Plan, Policy
from .controller import Controller, ControllerOptions, ExecutionResult, MessageError, validate_state
from .robot import FaultModel, LineSensorFSM, Pose, RobotAgent, SimulatedDrive
from .simulate import reported_policy

logger = logging.getLogger(__name__)

# Longest line accepted from a peer: a state message is about 250 bytes.
MAX_LINE = 64 * 1024


def encode(message: dict[str, Any]) -> bytes:
    """One message as one line."""
    return (json.dumps(message, separators=(",", ":"), allow_nan=False) + "\n").encode()


def decode(line: bytes) -> Any:
    """The JSON value of one line; ValueError when it is not JSON (or nested too deeply)."""
    try:
        return json.loads(line.decode("utf-8"))
    except RecursionError:
        raise ValueError("nested too deeply") from None


# ---------------------------------------------------------------------------------------
# The shared secret


SECRET_ENV = "ATTNPLAN_SECRET"


def read_secret(path: str | None, environ: Mapping[str, str] | None = None) -> bytes:
    """The shared secret: from the file ``path`` if given, else from ``$ATTNPLAN_SECRET``.

    Raises :class:`InputError` when there is none (or it is empty): no connection is ever
    accepted or made without one.
    """
    environ = os.environ if environ is None else environ
    if path is not None:
        # pipes: a secret may come from process substitution (--secret-file <(pass show ...)).
        secret = read_bytes(path, "secret file", pipes=True).strip()
        if not secret:
            raise InputError(f"{path}: secret file is empty")
        return secret
    value = environ.get(SECRET_ENV, "").strip()
    if not value:
        raise InputError(f"no shared secret: give a secret file or set {SECRET_ENV}")
    return value.encode()


# The handshake (challenge-response) and message authentication. The secret never travels:
#   robot      -> hello     {robot, nonce: N_r}
#   controller -> challenge {robot, nonce: N_r, challenge: N_c, proof: HMAC(secret, "controller" | robot | N_r | N_c)}
#   robot      -> auth      {robot, challenge: N_c, state}, tagged with the session key
#   controller -> welcome   tagged with the session key (or refused)
# with the session key K = HMAC(secret, "session" | robot | N_c | N_r). Each side proves it
# knows the secret over a nonce the other just drew, so nothing recorded from an earlier
# session is accepted again; every later message in either direction carries "mac", an
# HMAC-SHA256 tag keyed with K, and the replay counters restart only with a new key.
MAC_FIELD = "mac"
NONCE_BYTES = 16
# Challenges kept per connection (a serial robot repeats hello until answered), and in all.
_CHALLENGES_PER_PEER = 4
_CHALLENGES_IN_ALL = 256


def new_nonce() -> str:
    """A fresh random nonce (hex)."""
    return os.urandom(NONCE_BYTES).hex()


def is_nonce(value: Any) -> bool:
    """Whether ``value`` looks like a nonce of ours (lowercase hex of the right length)."""
    return isinstance(value, str) and len(value) == 2 * NONCE_BYTES and all(c in "0123456789abcdef" for c in value)


def _hmac(secret: bytes, label: str, name: str, *nonces: str) -> bytes:
    covered = "\n".join((f"attnplan/2 {label}", json.dumps(name), *nonces)).encode()
    return hmac.new(secret, covered, hashlib.sha256).digest()


def controller_proof(secret: bytes, name: str, robot_nonce: str, controller_nonce: str) -> str:
    """The controller's proof (hex) that it knows ``secret``, over the robot's fresh nonce."""
    return _hmac(secret, "controller", name, robot_nonce, controller_nonce).hex()


def session_key(secret: bytes, name: str, controller_nonce: str, robot_nonce: str) -> bytes:
    """The key of one session's message tags, derived from both nonces."""
    return _hmac(secret, "session", name, controller_nonce, robot_nonce)


def message_tag(message: Mapping[str, Any], key: bytes) -> str:
    """The HMAC-SHA256 tag (hex) of ``message`` (its ``mac`` field aside), keyed with ``key``."""
    body = {k: v for k, v in message.items() if k != MAC_FIELD}
    covered = b"\n".join((
        b"attnplan-message/2",
        json.dumps(body.get("robot")).encode(),
        json.dumps(body.get("seq")).encode(),
        json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode(),
    ))
    return hmac.new(key, covered, hashlib.sha256).hexdigest()


def seal(message: dict[str, Any], key: bytes) -> dict[str, Any]:
    """``message`` with its tag."""
    return {**message, MAC_FIELD: message_tag(message, key)}


def tag_ok(message: Any, key: bytes) -> bool:
    """Whether ``message`` carries a correct tag (constant-time comparison)."""
    if not isinstance(message, dict) or not isinstance(message.get(MAC_FIELD), str):
        return False
    try:
        expected = message_tag(message, key)
    except (TypeError, ValueError):  # not JSON-serialisable back (NaN...)
        return False
    return hmac.compare_digest(message[MAC_FIELD].encode("ascii", "replace"), expected.encode())


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port); :class:`InputError` when malformed."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise InputError(f"address must be HOST:PORT, e.g. 127.0.0.1:7000, not {text!r}")
    try:
        number = int(port)
    except ValueError:
        raise InputError(f"address {text!r}: port {port!r} is not a number") from None
    if not 0 <= number <= 65535:
        raise InputError(f"address {text!r}: port must be in 0..65535")
    return host.strip("[]"), number


# ---------------------------------------------------------------------------------------
# The controller's side of any transport (sans-IO): admission, decoding, routing, clock


class ControllerSession:
    """Wraps a :class:`Controller` for a transport: connections are opaque ids.

    A connection must first complete the handshake (``hello``, ``challenge``, ``auth``; see
    above): an auth whose tag is wrong (a wrong secret, a replayed or recorded auth), an
    unknown name, or a name already connected is refused and the connection closed. After
    that every message must carry a correct tag under the session key, and states a
    ``seq`` above the last one (the controller drops stale ones). Malformed or unknown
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
# The robot's side of any transport (sans-IO)


class NameTaken(ExecutionError):
    """The controller still holds a connection under this robot's name (maybe our own
    previous one, not yet seen to be dead): worth retrying for a while."""


class RobotSession:
    """A robot agent behind a transport: the handshake, commands, and its state file.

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


# ---------------------------------------------------------------------------------------
# Connections in the handshake: limits per source address, eviction (sans-IO)


class PendingHandshakes:
    """The connections that have not authenticated yet, and whom to close for a new one.

    At most ``per_address`` of them may come from one source address and at most
    ``in_all`` in all. A new connection is never turned away: when it meets a cap, the
    oldest pending connection (of its own address at the per-address cap; of the address
    holding the most at the overall cap) is evicted for it. Connections that have not sent
    a hello go before those that have, oldest first. So an idle peer can hold only a few
    slots and only briefly, and a robot that says hello at once is evicted last: an
    attacker can delay a robot but not lock it out.
    """

    def __init__(self, in_all: int = 64, per_address: int = 8) -> None:
        if in_all < 1 or per_address < 1:
            raise ValueError("the caps on connections in the handshake must be at least 1")
        self.in_all, self.per_address = in_all, per_address
        self.order = itertools.count()
        # conn -> [source address, arrival order, whether it has said hello]
        self.pending: dict[Any, list[Any]] = {}
        self.evicted = 0

    def __len__(self) -> int:
        return len(self.pending)

    def __contains__(self, conn: Any) -> bool:
        return conn in self.pending

    def count(self, address: Any) -> int:
        """How many pending connections come from ``address``."""
        return sum(1 for entry in self.pending.values() if entry[0] == address)

    def _victim(self, among: list[Any]) -> Any:
        return min(among, key=lambda conn: (self.pending[conn][2], self.pending[conn][1]))

    def arrive(self, conn: Any, address: Any) -> list[Any]:
        """Take ``conn`` in; returns the connections evicted for it (to be closed)."""
        evicted = []
        while self.count(address) >= self.per_address:
            evicted.append(self._victim([c for c, entry in self.pending.items() if entry[0] == address]))
            del self.pending[evicted[-1]]
        while len(self.pending) >= self.in_all:
            # From the address holding the most: many peers behind a few addresses cannot
            # evict the robots of other addresses while they hold only a fair share.
            counts: dict[Any, int] = {}
            for entry in self.pending.values():
                counts[entry[0]] = counts.get(entry[0], 0) + 1
            most = max(counts.values())
            evicted.append(self._victim([c for c, entry in self.pending.items() if counts[entry[0]] == most]))
            del self.pending[evicted[-1]]
        self.pending[conn] = [address, next(self.order), False]
        self.evicted += len(evicted)
        return evicted

    def said_hello(self, conn: Any) -> None:
        """``conn`` sent a well-formed hello (and was challenged)."""
        if conn in self.pending:
            self.pending[conn][2] = True

    def leave(self, conn: Any) -> None:
        """``conn`` authenticated or closed."""
        self.pending.pop(conn, None)


# ---------------------------------------------------------------------------------------
# TCP (asyncio): one JSON message per line


def source_address(peername: Any) -> str:
    """The source a connection counts against for the per-address cap: its IP address
    (an IPv4-mapped IPv6 address as IPv4), or its /64 for IPv6, which one host may fill."""
    host = peername[0] if isinstance(peername, tuple) and peername else peername
    try:
        address = ipaddress.ip_address(str(host).split("%")[0])
    except ValueError:
        return str(host)
    if isinstance(address, ipaddress.IPv6Address):
        if address.ipv4_mapped is not None:
            return str(address.ipv4_mapped)
        return str(ipaddress.ip_network(f"{address}/64", strict=False))
    return str(address)


class _ClosureLog:
    """Warnings about unauthenticated connections the controller closed, at most one every
    ``every`` seconds with the counts since the last: a peer that opens sockets in a loop
    must not flood the log."""

    def __init__(self, every: float = 5.0) -> None:
        self.every, self.last = every, -math.inf
        self.counts: dict[str, int] = {}
        self.latest = ""

    def note(self, now: float, why: str, detail: str) -> None:
        self.counts[why] = self.counts.get(why, 0) + 1
        self.latest = detail
        if now - self.last >= self.every:
            self.flush(now)

    def flush(self, now: float) -> None:
        if self.counts:
            summary = ", ".join(f"{n} {why}" for why, n in self.counts.items())
            logger.warning("closed unauthenticated connections: %s (latest: %s)", summary, self.latest)
        self.counts.clear()
        self.last = now


async def serve_controller(
    session: ControllerSession,
    host: str = "127.0.0.1",
    port: int = 0,
    *,
    on_listening: Callable[[str, int], None] | None = None,
    connect_timeout: float = 60.0,
    handshake_timeout: float = 10.0,
    hello_timeout: float = 2.0,
    max_unauthenticated: int = 64,
    max_unauthenticated_per_address: int = 8,
    console: Any = None,
    console_address: tuple[str, int] | None = None,
) -> ExecutionResult:
    """Run the mission over TCP: listen, admit robots, drive the controller to the end.

    With ``console`` (an unstarted execution.console.Console) the operators' pages are
    served at ``console_address`` in the same loop: they follow the mission, and their
    confirmations go to the controller.

    Connections that have not authenticated are limited so that nobody without the secret
    can keep a robot out (see :class:`PendingHandshakes`): a connection must send its hello
    within ``hello_timeout`` seconds of being accepted and complete the handshake within
    ``handshake_timeout`` (hard deadlines, whatever it sends meanwhile); at most
    ``max_unauthenticated_per_address`` may come from one source address and
    ``max_unauthenticated`` in all, and a new connection at a cap evicts the oldest one
    (those without a hello first) instead of being turned away.
    """
    loop = asyncio.get_running_loop()
    writers: dict[int, asyncio.StreamWriter] = {}
    wake = asyncio.Event()
    ids = itertools.count()
    pending = PendingHandshakes(max_unauthenticated, max_unauthenticated_per_address)
    closures = _ClosureLog()

    def send(outgoing) -> None:
        for conn, message in outgoing:
            writer = writers.get(conn)
            if writer is not None and not writer.is_closing():
                writer.write(encode(message))

    async def connection(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        conn = next(ids)
        address = source_address(writer.get_extra_info("peername"))
        for victim in pending.arrive(conn, address):
            closures.note(loop.time(), "evicted for newer ones at the cap", f"connection {victim}, for connection {conn} from {address}")
            evicted = writers.get(victim)
            if evicted is not None:
                evicted.close()  # its reader sees the end of the stream; its task cleans up
        writers[conn] = writer
        # Hard deadlines from accept: nothing the peer sends (blank lines, junk, hellos)
        # moves them, so a peer that never completes the handshake cannot hold a slot; an
        # idle one is gone after the short first one.
        accepted = loop.time()
        hello_by, deadline = accepted + min(hello_timeout, handshake_timeout), accepted + handshake_timeout
        said_hello = False
        try:
            while not session.done:
                try:
                    if conn in session.name_of:
                        line = await reader.readline()
                    else:
                        due = deadline if said_hello else hello_by
                        line = await asyncio.wait_for(reader.readline(), max(0.0, due - loop.time()))
                except asyncio.TimeoutError:
                    if said_hello:
                        closures.note(loop.time(), f"without a handshake within {handshake_timeout:g} s", f"connection {conn} from {address}")
                    else:
                        closures.note(loop.time(), f"without a hello within {min(hello_timeout, handshake_timeout):g} s", f"connection {conn} from {address}")
                    break
                except (ValueError, ConnectionError) as exc:
                    why = exc.__class__.__name__ if str(exc) == "" else str(exc)
                    if conn in session.name_of:
                        logger.warning("closing connection %d: %s", conn, why)
                    else:  # a stranger's resets are counted with the rest, not a line each
                        closures.note(loop.time(), "failed (reset, or a line over 64 KiB)", f"connection {conn} from {address}: {why}")
                    break
                if not line or writer.is_closing():  # the end, or evicted (its partial line is no message)
                    break
                if not line.strip():
                    continue
                try:
                    outgoing, close = session.receive(conn, line, loop.time())
                except Exception:  # a bug must not take the whole mission down
                    logger.exception("internal error on a message from connection %d; closing it", conn)
                    break
                if conn in session.name_of:
                    pending.leave(conn)
                elif conn in session.challenges and not said_hello:
                    said_hello = True
                    pending.said_hello(conn)
                send(outgoing)
                wake.set()
                if bridge is not None:
                    bridge.changed()
                if close:
                    with contextlib.suppress(ConnectionError):  # the peer is gone already
                        await writer.drain()
                    break
        finally:
            pending.leave(conn)
            send(session.lost(conn, loop.time()))
            if writers.get(conn) is writer:
                del writers[conn]
            writer.close()
            wake.set()

    bridge = None
    if console is not None:
        from .live import ConsoleBridge

        await console.start(*(console_address or ("127.0.0.1", 0)))
        bridge = ConsoleBridge(
            console, session.controller, lambda: session.plan_time(loop.time()), lambda outgoing: send(session._route(outgoing)), rate=1.0 / session.time_scale,
        )
    server = await asyncio.start_server(connection, host, port, limit=MAX_LINE)
    bound = server.sockets[0].getsockname()
    if on_listening:
        on_listening(bound[0], bound[1])
    started = loop.time()
    try:
        while not session.done:
            if session.started_at is None and loop.time() - started > connect_timeout:
                raise ExecutionError(f"robots did not connect within {connect_timeout:g} s: {', '.join(session.waiting_for)}")
            due = session.deadline()
            timeout = 0.5 if due is None else max(0.0, min(0.5, due - loop.time()))
            wake.clear()
            try:
                await asyncio.wait_for(wake.wait(), timeout)
            except asyncio.TimeoutError:
                pass
            due = session.deadline()
            if due is not None and loop.time() >= due:
                send(session.timer(loop.time()))
                if bridge is not None:
                    bridge.changed()
        for writer in writers.values():
            with contextlib.suppress(ConnectionError):
                await writer.drain()
    finally:
        closures.flush(loop.time())
        if bridge is not None:
            bridge.publish()
            await console.stop()
        server.close()
        for writer in list(writers.values()):
            writer.close()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(server.wait_closed(), 1.0)
    return session.controller.result()


async def run_robot_tcp(
    session: RobotSession, host: str, port: int, *, retry_for: float = 30.0, welcome_timeout: float = 15.0, backoff: tuple[float, float] = (0.2, 2.0)
) -> None:
    """Connect to the controller, execute commands until the mission is finished; reconnect
    after a lost connection.

    A connection that cannot be opened, or that ends before the controller's welcome (closed,
    evicted by a controller under a flood of idle connections, or no welcome within
    ``welcome_timeout`` s), is tried again, with a delay doubling from ``backoff[0]`` to
    ``backoff[1]`` s, until ``retry_for`` s have passed since the last welcomed session (or
    the start). A refusal ends the robot at once with its reason (a wrong secret, an
    unknown name), except "already connected", which is retried the same way.
    """
    loop = asyncio.get_running_loop()
    last_contact = loop.time()
    delay = backoff[0]
    attempts = 0
    why = ""
    while not session.finished:
        if attempts and loop.time() - last_contact > retry_for:
            raise ExecutionError(f"robot {session.name}: {why} (for {retry_for:g} s, {attempts} attempts)")
        if attempts:
            # Jitter (not from the session's generator, which drives the robot's faults):
            # robots turned away together do not all come back in the same instant.
            await asyncio.sleep(delay * random.uniform(0.5, 1.5))
            delay = min(2 * delay, backoff[1])
        attempts += 1
        try:
            reader, writer = await asyncio.open_connection(host, port, limit=MAX_LINE)
        except OSError as exc:
            why = f"cannot connect to {host}:{port}: {exc.strerror or exc}"
            delay = backoff[0]  # nothing listens yet (a controller starting): keep trying briskly
            continue
        welcome_by = loop.time() + welcome_timeout
        why = f"the controller at {host}:{port} closed the connection before its welcome"
        try:
            session.new_connection()
            writer.write(encode(session.hello()))
            await _robot_loop(session, reader, writer, loop, welcome_by=welcome_by)
            if not session.welcomed and loop.time() >= welcome_by:
                why = f"the controller at {host}:{port} sent no welcome within {welcome_timeout:g} s"
        except (ConnectionError, asyncio.IncompleteReadError) as exc:
            why = f"the controller at {host}:{port} closed the connection before its welcome ({exc.__class__.__name__})"
        except NameTaken as exc:
            why = str(exc).removeprefix(f"robot {session.name}: ")
        finally:
            writer.close()
        if session.welcomed:  # this session went on: a lost connection is re-opened at once
            last_contact, delay, attempts = loop.time(), backoff[0], 0
        elif not session.finished:
            logger.info("%s: %s; trying again", session.name, why)


async def _robot_loop(session: RobotSession, reader, writer, loop, *, welcome_by: float = math.inf) -> None:
    while not session.finished:
        due = session.wake_at()
        if not session.welcomed:
            due = welcome_by if due is None else min(due, welcome_by)
        timeout = None if due is None else max(0.0, due - loop.time())
        try:
            line = await asyncio.wait_for(reader.readline(), timeout)
        except asyncio.TimeoutError:
            if not session.welcomed and loop.time() >= welcome_by:
                logger.info("%s: no welcome within the deadline", session.name)
                return  # a stalled handshake: try a new connection
            for message in session.advance(loop.time()):
                writer.write(encode(message))
            continue
        if not line:
            return  # the controller went away: reconnect
        try:
            message = decode(line)
        except ValueError:
            logger.warning("%s: ignored a malformed line from the controller", session.name)
            continue
        for answer in session.advance(loop.time()) + session.receive(message, loop.time()):
            writer.write(encode(answer))
        await writer.drain()


# ---------------------------------------------------------------------------------------
# Serial (pyserial): radio modems such as XBee in transparent mode, one shared channel


class SerialChannel:
    """JSON lines over a serial port (a ``serial.Serial`` or anything with read/write).

    A radio mesh is one shared channel: every message names its robot, and robots ignore
    messages for others.
    """

    def __init__(self, port: Any) -> None:
        self.port = port
        self.buffer = b""

    def send(self, message: dict[str, Any]) -> None:
        self.port.write(encode(message))
        self.port.flush()

    def receive_line(self, timeout: float) -> bytes | None:
        """The next complete line, or None after ``timeout`` seconds without one."""
        deadline = time.monotonic() + max(0.0, timeout)
        while b"\n" not in self.buffer:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self.port.timeout = min(remaining, 0.05)
            chunk = self.port.read(max(1, getattr(self.port, "in_waiting", 0) or 1))
            if chunk:
                self.buffer += chunk
                if len(self.buffer) > MAX_LINE and b"\n" not in self.buffer:
                    self.buffer = b""  # garbage on the line: drop it
        line, _, self.buffer = self.buffer.partition(b"\n")
        return line + b"\n"


def open_serial(device: str, baudrate: int = 115200) -> Any:
    """Open a serial device with pyserial; :class:`InputError` when it cannot be opened."""
    import serial

    try:
        return serial.Serial(device, baudrate=baudrate, timeout=0.05)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise InputError(f"{device}: cannot open serial port: {exc}") from None


def run_controller_serial(session: ControllerSession, channel: SerialChannel, *, connect_timeout: float = 60.0, stop: Callable[[], bool] | None = None) -> ExecutionResult:
    """Run the mission over one shared serial channel (blocking).

    There are no connections on a shared channel: a robot is known by the name in its
    messages, and the handshake's session key of that name authenticates them (see
    :class:`ControllerSession`; messages with a bad tag or a stale ``seq`` are dropped and
    logged).
    """
    started = time.monotonic()

    def send(outgoing) -> None:
        for _, message in outgoing:
            channel.send(message)

    while not session.done and not (stop and stop()):
        if session.started_at is None and time.monotonic() - started > connect_timeout:
            raise ExecutionError(f"robots did not connect within {connect_timeout:g} s: {', '.join(session.waiting_for)}")
        due = session.deadline()
        timeout = 0.05 if due is None else max(0.0, min(0.05, due - time.monotonic()))
        line = channel.receive_line(timeout)
        if line is not None and line.strip():
            try:
                outgoing = _serial_incoming(session, line)
            except Exception:  # a bug must not take the whole mission down
                logger.exception("internal error on a message from the serial channel; dropped it")
                outgoing = []
            send(outgoing)
        due = session.deadline()
        if due is not None and time.monotonic() >= due:
            send(session.timer(time.monotonic()))
    for _ in range(2):  # a radio may lose the farewell: say it three times in all
        send(session.farewell())
    return session.controller.result()


def _serial_incoming(session: ControllerSession, line: bytes) -> list[tuple[Any, dict[str, Any]]]:
    """One line from the shared channel, from the robot its message names."""
    try:
        message = decode(line)
    except ValueError:
        message = None
    name = message.get("robot") if isinstance(message, dict) else None
    # No connection to close on a shared channel: a refusal only ends that handshake.
    return session.receive(("serial", name if isinstance(name, str) else None), line, time.monotonic())[0]


def run_robot_serial(
    session: RobotSession, channel: SerialChannel, *, retry_every: float = 1.0, give_up: float = 60.0, stop: Callable[[], bool] | None = None
) -> None:
    """Run one robot over a serial channel (blocking): hello until welcomed, then commands.

    A radio link loses messages, the controller's last ``finished`` too: a robot that hears
    nothing authenticated for ``give_up`` seconds stops (before a welcome, with an error).
    The session checks every message's tag and ``seq`` (see :class:`RobotSession`).
    """
    started = time.monotonic()
    last_hello = -math.inf
    while not session.finished and not (stop and stop()):
        now = time.monotonic()
        if not session.welcomed:
            if now - started > give_up:
                raise ExecutionError(f"robot {session.name}: no answer from the controller within {give_up:g} s (is the shared secret right?)")
            if now - last_hello >= retry_every:
                channel.send(session.hello())
                last_hello = now
        elif now - (session.heard_at or started) > give_up:
            logger.warning("%s: nothing from the controller for %g s; stopping", session.name, give_up)
            return
        due = session.wake_at()
        timeout = 0.05 if due is None else max(0.0, min(0.05, due - now))
        line = channel.receive_line(timeout)
        answers = session.advance(time.monotonic())
        if line is not None and line.strip():
            try:
                message = decode(line)
            except ValueError:
                logger.warning("%s: ignored a malformed line on the serial channel", session.name)
            else:
                answers += session.receive(message, time.monotonic())
        for answer in answers:
            channel.send(answer)
