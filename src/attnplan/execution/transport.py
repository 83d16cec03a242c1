"""Transports between the controller and the robots: in-process, TCP on loopback, serial.

All carry the same messages: one JSON object per line (UTF-8, ``\\n``-terminated). The
controller's commands carry sequence numbers that the robots' ``state`` answers acknowledge;
retries and timeouts live in the controller (``controller.py``), so every transport gets
them. A connection starts with ``hello`` (robot name, shared secret, and the robot's state
when it has one) and is answered by ``welcome`` or ``refused``. On a shared serial channel
every later message carries an HMAC-SHA256 tag (``mac``, see :func:`message_tag`).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import itertools
import json
import logging
import math
import os
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ..errors import ExecutionError, InputError
from ..files import read_bytes
from ..io import write_atomic
from ..model import Plan
from .controller import Controller, ControllerOptions, ExecutionResult, MessageError, validate_state
from .robot import FaultModel, LineSensorFSM, Pose, RobotAgent, SimulatedDrive

logger = logging.getLogger(__name__)

# Longest line accepted from a peer: a state message is about 250 bytes.
MAX_LINE = 64 * 1024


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
        secret = read_bytes(path, "secret file").strip()
        if not secret:
            raise InputError(f"{path}: secret file is empty")
        return secret
    value = environ.get(SECRET_ENV, "").strip()
    if not value:
        raise InputError(f"no shared secret: pass --secret-file PATH or set {SECRET_ENV}")
    return value.encode()


def secret_matches(given: Any, secret: bytes) -> bool:
    """Constant-time comparison of a peer's secret with ours."""
    if not isinstance(given, str):
        return False
    try:
        # surrogateescape: a secret file that is not UTF-8 travels as lone surrogates.
        encoded = given.encode("utf-8", "surrogateescape")
    except UnicodeError:  # other lone surrogates ("\ud800") are no secret of ours
        return False
    return hmac.compare_digest(encoded, secret)


# Message authentication on a shared serial channel: after hello, every message carries
# "mac", an HMAC-SHA256 over the robot's name, the message's seq and the whole body.
MAC_FIELD = "mac"


def message_tag(message: Mapping[str, Any], secret: bytes) -> str:
    """The HMAC-SHA256 tag (hex) of ``message`` (its ``mac`` field aside), keyed with ``secret``."""
    body = {k: v for k, v in message.items() if k != MAC_FIELD}
    covered = b"\n".join((
        b"attnplan-serial/1",
        json.dumps(body.get("robot")).encode(),
        json.dumps(body.get("seq")).encode(),
        json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode(),
    ))
    return hmac.new(secret, covered, hashlib.sha256).hexdigest()


def seal(message: dict[str, Any], secret: bytes) -> dict[str, Any]:
    """``message`` with its tag."""
    return {**message, MAC_FIELD: message_tag(message, secret)}


def tag_ok(message: Any, secret: bytes) -> bool:
    """Whether ``message`` carries a correct tag (constant-time comparison)."""
    if not isinstance(message, dict) or not isinstance(message.get(MAC_FIELD), str):
        return False
    try:
        expected = message_tag(message, secret)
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

    A connection must first send ``hello`` with a known robot name and the shared secret;
    a wrong secret, an unknown name, or a name already connected is refused and the
    connection closed. Malformed or unknown messages are logged and answered with
    ``error``; they never stop the controller. The mission starts once every robot is
    connected; ``wall`` times (seconds) are turned into plan time by ``time_scale``.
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
    ) -> None:
        self.controller = Controller(plan, options, on_event=on_event)
        self.secret, self.time_scale, self.on_event = secret, time_scale, on_event
        self.exclusive_names = exclusive_names
        self.name_of: dict[Any, str] = {}
        self.conn_of: dict[str, Any] = {}
        self.started_at: float | None = None
        self.rejected = 0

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
                routed.append((conn, {**message, "robot": name}))
        return routed

    def _reject(self, conn: Any, why: str) -> list[tuple[Any, dict[str, Any]]]:
        self.rejected += 1
        who = self.name_of.get(conn, "unidentified peer")
        logger.warning("rejected a message from %s: %s", who, why)
        return [(conn, {"type": "error", "reason": why})]

    def receive(self, conn: Any, line: bytes, wall: float) -> tuple[list[tuple[Any, dict[str, Any]]], bool]:
        """Handle one line from ``conn``; returns the messages to send and whether to close it."""
        try:
            message = decode(line)
        except ValueError as exc:
            return self._reject(conn, f"malformed message (not JSON: {exc})"), conn not in self.name_of
        # On a shared channel (no exclusive names) a known robot that says hello again has
        # restarted: it is admitted afresh, once its hello has passed every check.
        rehello = not self.exclusive_names and isinstance(message, dict) and message.get("type") == "hello"
        if conn not in self.name_of or rehello:
            return self._hello(conn, message, wall)
        name = self.name_of[conn]
        if not isinstance(message, dict) or message.get("type") != "state":
            kind = message.get("type") if isinstance(message, dict) else type(message).__name__
            return self._reject(conn, f"unknown message type {kind!r}"), False
        if self.started_at is None:
            try:  # nothing to do yet, but a bad message is still rejected
                state = validate_state(message, self.controller.tracks[name].route)
                if state["robot"] != name:
                    raise MessageError(f"state of robot {state['robot']!r} sent by {name!r}")
            except MessageError as exc:
                return self._reject(conn, str(exc)), False
            return [], False
        try:
            out = self.controller.on_message(name, message, self.plan_time(wall))
        except MessageError as exc:
            return self._reject(conn, str(exc)), False
        return self._route(out) + self.farewell(), False

    def _hello(self, conn: Any, message: Any, wall: float) -> tuple[list[tuple[Any, dict[str, Any]]], bool]:
        if not isinstance(message, dict) or message.get("type") != "hello":
            return self._refuse(conn, "the first message must be hello")
        name = message.get("robot")
        if not secret_matches(message.get("secret"), self.secret):
            # An unauthenticated peer's refusal names no robot: on a shared channel the
            # robot of that name would hear it (and a welcomed robot ignores refusals anyway).
            return self._refuse(conn, "wrong or missing shared secret", claimed=name)
        if not isinstance(name, str) or name not in self.controller.tracks:
            return self._refuse(conn, f"unknown robot {name!r}", name)
        if name in self.conn_of and self.exclusive_names:
            return self._refuse(conn, f"robot {name} is already connected", name)
        state = message.get("state")
        track = self.controller.tracks[name]
        if state is not None:
            try:
                validate_state(state, track.route)
            except MessageError as exc:
                return self._refuse(conn, f"bad state in hello: {exc}", name)
            if state["robot"] != name:
                return self._refuse(conn, f"bad state in hello: state of robot {state['robot']!r} in the hello of {name!r}", name)
            if self.started_at is None and state["waypoint"] != 0:
                return self._refuse(conn, f"reports waypoint {state['waypoint']} but the mission has not started (a stale state file?)", name)
        old = self.conn_of.get(name)
        if old is not None:  # only without exclusive names: the robot restarted
            self.lost(old, wall)
        self.name_of[conn], self.conn_of[name] = name, conn
        now = self.plan_time(wall)
        route = track.route
        pose = {"waypoint": track.waypoint, "cell": None if route.cells[track.waypoint] is None else list(route.cells[track.waypoint]),
                "heading": track.heading, "position": route.positions[track.waypoint]}
        out: list[tuple[Any, dict[str, Any]]] = [(conn, {"type": "welcome", "robot": name, "time_scale": self.time_scale, "pose": pose, "speed": track.robot.speed})]
        if self.on_event:
            self.on_event(now, f"{name} connected" + ("" if state is None else f", reports waypoint {state['waypoint']}"))
        if self.started_at is not None:
            self.controller.on_connect(name, now)
            if state is not None and not self.controller.done:
                try:
                    out += self._route(self.controller.on_message(name, state, now))
                except MessageError as exc:  # pragma: no cover - validated above, its name too
                    logger.warning("%s: %s", name, exc)
        elif not self.waiting_for:
            self.started_at = wall
            if self.on_event:
                self.on_event(0.0, f"all {len(self.conn_of)} robots connected: mission starts")
            out += self._route(self.controller.start(0.0))
        return out, False

    def _refuse(self, conn: Any, why: str, name: Any = None, *, claimed: Any = None) -> tuple[list[tuple[Any, dict[str, Any]]], bool]:
        """Refuse ``conn``; ``name`` (put in the refusal) only for a peer that knew the secret."""
        self.rejected += 1
        who = name if isinstance(name, str) else claimed
        logger.warning("refused a connection%s: %s", f" claiming robot {who!r}" if isinstance(who, str) else "", why)
        refusal = {"type": "refused", "reason": why}
        if isinstance(name, str):
            refusal["robot"] = name
        return [(conn, refusal)], True

    def lost(self, conn: Any, wall: float) -> list[tuple[Any, dict[str, Any]]]:
        name = self.name_of.pop(conn, None)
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
        return [(conn, {"type": "finished", "robot": name}) for name, conn in self.conn_of.items()]


# ---------------------------------------------------------------------------------------
# The robot's side of any transport (sans-IO)


class NameTaken(ExecutionError):
    """The controller still holds a connection under this robot's name (maybe our own
    previous one, not yet seen to be dead): worth retrying for a while."""


class RobotSession:
    """A robot agent behind a transport: hello, welcome, commands, and its state file.

    The state file (optional) holds the robot's pose after every completed step, so that a
    robot process restarted mid-mission resumes from where it was and reports that.
    """

    def __init__(
        self, name: str, secret: bytes, faults: FaultModel, rng: np.random.Generator, *, state_file: str | None = None, shared_channel: bool = False
    ) -> None:
        self.name, self.secret, self.faults, self.rng, self.state_file = name, secret, faults, rng, state_file
        self.shared_channel = shared_channel
        if state_file is not None:
            _check_writable(state_file)
        self.agent: RobotAgent | None = None
        self.time_scale = 1.0
        self.origin: float | None = None  # wall time of plan time 0 for this process
        self.finished = False
        self.saved_pose: Pose | None = self._load()
        self.welcomed = False

    def _load(self) -> Pose | None:
        if self.state_file is None or not os.path.exists(self.state_file):
            return None
        try:
            data = decode(read_bytes(self.state_file, "robot state file"))
        except ValueError as exc:
            raise InputError(f"{self.state_file}: not a robot state file (not JSON: {exc})") from None
        try:
            return _pose_of(data, self.name)
        except ValueError as exc:
            raise InputError(f"{self.state_file}: not a robot state file ({exc})") from None

    def _save(self) -> None:
        if self.state_file is None or self.agent is None:
            return
        pose = self.agent.pose
        data = {"robot": self.name, "waypoint": pose.waypoint, "cell": None if pose.cell is None else list(pose.cell), "heading": pose.heading, "position": pose.position}
        write_atomic(self.state_file, lambda handle: json.dump(data, handle))

    def now(self, wall: float) -> float:
        return 0.0 if self.origin is None else (wall - self.origin) / self.time_scale

    def hello(self) -> dict[str, Any]:
        state = None
        if self.agent is not None:
            state = self.agent.state()
        elif self.saved_pose is not None:
            state = self._agent(self.saved_pose).state()
        return {"type": "hello", "robot": self.name, "secret": self.secret.decode("utf-8", "surrogateescape"), "state": state}

    def _agent(self, pose: Pose) -> RobotAgent:
        sensor = LineSensorFSM("intersection" if pose.cell is not None else "centred")
        return RobotAgent(self.name, 1.0, SimulatedDrive(self.faults, self.rng), pose=pose, sensor=sensor)

    def receive(self, message: Any, wall: float) -> list[dict[str, Any]]:
        """Handle one message from the controller; returns the answers."""
        if not isinstance(message, dict):
            logger.warning("%s: ignored a message that is not an object", self.name)
            return []
        addressee = message.get("robot")
        if addressee != self.name and (addressee is not None or self.shared_channel):
            return []  # addressed to another robot (a shared radio channel)
        kind = message.get("type")
        if kind == "refused" and self.welcomed and self.shared_channel:
            # On a shared channel a refusal is for another process claiming our name.
            logger.warning("%s: ignored a refusal (we are welcomed): %s", self.name, message.get("reason"))
            return []
        if kind == "refused":
            reason = str(message.get("reason"))
            error = NameTaken if reason.endswith("is already connected") else ExecutionError
            raise error(f"controller refused robot {self.name}: {reason}")
        if kind == "welcome":
            self.welcomed = True
            self.time_scale = float(message.get("time_scale", 1.0))
            if self.origin is None:
                self.origin = wall
            if self.agent is None:
                raw = message["pose"]
                pose = self.saved_pose or Pose(int(raw["waypoint"]), None if raw["cell"] is None else tuple(raw["cell"]), int(raw["heading"]), float(raw["position"]))
                self.agent = self._agent(pose)
            self.agent.speed = float(message.get("speed", 1.0))
            return [self.agent.state()]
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
        return out

    def wake_at(self) -> float | None:
        """Wall time at which the current action completes."""
        if self.agent is None or self.origin is None:
            return None
        due = self.agent.next_time()
        return None if due is None else self.origin + due * self.time_scale

    def advance(self, wall: float) -> list[dict[str, Any]]:
        if self.agent is None:
            return []
        before = self.agent.pose.waypoint
        out = self.agent.advance(self.now(wall))
        if self.agent.pose.waypoint != before:
            self._save()
        return out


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


def _check_writable(path: str) -> None:
    """:class:`InputError` unless a state file can be written at ``path`` (checked at start,
    not after joining the mission)."""
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise InputError(f"{path}: state file is a folder")
    if not os.path.isdir(folder):
        raise InputError(f"{path}: state file folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{path}: state file folder {folder} is not writable")


# ---------------------------------------------------------------------------------------
# TCP (asyncio): one JSON message per line


async def serve_controller(
    session: ControllerSession,
    host: str = "127.0.0.1",
    port: int = 0,
    *,
    on_listening: Callable[[str, int], None] | None = None,
    connect_timeout: float = 60.0,
) -> ExecutionResult:
    """Run the mission over TCP: listen, admit robots, drive the controller to the end."""
    loop = asyncio.get_running_loop()
    writers: dict[int, asyncio.StreamWriter] = {}
    wake = asyncio.Event()
    ids = itertools.count()

    def send(outgoing) -> None:
        for conn, message in outgoing:
            writer = writers.get(conn)
            if writer is not None and not writer.is_closing():
                writer.write(encode(message))

    async def connection(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        conn = next(ids)
        writers[conn] = writer
        try:
            while not session.done:
                try:
                    if conn in session.name_of:
                        line = await reader.readline()
                    else:  # a peer has a few seconds to identify itself
                        line = await asyncio.wait_for(reader.readline(), 10.0)
                except (asyncio.TimeoutError, ValueError, ConnectionError) as exc:
                    logger.warning("closing connection %d: %s", conn, exc.__class__.__name__ if str(exc) == "" else exc)
                    break
                if not line:
                    break
                if not line.strip():
                    continue
                try:
                    outgoing, close = session.receive(conn, line, loop.time())
                except Exception:  # a bug must not take the whole mission down
                    logger.exception("internal error on a message from connection %d; closing it", conn)
                    break
                send(outgoing)
                wake.set()
                if close:
                    await writer.drain()
                    break
        finally:
            send(session.lost(conn, loop.time()))
            writers.pop(conn, None)
            writer.close()
            wake.set()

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
        for writer in writers.values():
            with contextlib.suppress(ConnectionError):
                await writer.drain()
    finally:
        server.close()
        for writer in list(writers.values()):
            writer.close()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(server.wait_closed(), 1.0)
    return session.controller.result()


async def run_robot_tcp(session: RobotSession, host: str, port: int, *, retry_for: float = 30.0) -> None:
    """Connect to the controller (retrying for ``retry_for`` s), execute commands until the
    mission is finished; reconnect after a lost connection."""
    loop = asyncio.get_running_loop()
    last_contact = loop.time()
    while not session.finished:
        try:
            reader, writer = await asyncio.open_connection(host, port, limit=MAX_LINE)
        except OSError as exc:
            if loop.time() - last_contact > retry_for:
                raise ExecutionError(f"robot {session.name}: cannot connect to {host}:{port}: {exc.strerror or exc}") from None
            await asyncio.sleep(0.2)
            continue
        try:
            writer.write(encode(session.hello()))
            await _robot_loop(session, reader, writer, loop)
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        except NameTaken:
            if loop.time() - last_contact > retry_for:
                raise
            await asyncio.sleep(0.2)
            continue
        finally:
            writer.close()
        last_contact = loop.time()
        if not session.welcomed and not session.finished:
            raise ExecutionError(f"robot {session.name}: controller at {host}:{port} closed the connection")


async def _robot_loop(session: RobotSession, reader, writer, loop) -> None:
    while not session.finished:
        due = session.wake_at()
        timeout = None if due is None else max(0.0, due - loop.time())
        try:
            line = await asyncio.wait_for(reader.readline(), timeout)
        except asyncio.TimeoutError:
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
    messages, so after ``hello`` every message must carry a correct tag (see
    :func:`message_tag`) and a ``seq`` above the last one of that robot; others are dropped
    and logged. The controller's messages to robots carry tags too.
    """
    started = time.monotonic()
    last_seq: dict[str, int] = {}

    def send(outgoing) -> None:
        for _, message in outgoing:
            # A refusal of an unauthenticated peer names no robot and carries no tag.
            channel.send(seal(message, session.secret) if "robot" in message else message)

    while not session.done and not (stop and stop()):
        if session.started_at is None and time.monotonic() - started > connect_timeout:
            raise ExecutionError(f"robots did not connect within {connect_timeout:g} s: {', '.join(session.waiting_for)}")
        due = session.deadline()
        timeout = 0.05 if due is None else max(0.0, min(0.05, due - time.monotonic()))
        line = channel.receive_line(timeout)
        if line is not None and line.strip():
            try:
                outgoing = _serial_incoming(session, line, last_seq)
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


def _serial_incoming(session: ControllerSession, line: bytes, last_seq: dict[str, int]) -> list[tuple[Any, dict[str, Any]]]:
    """One line from the shared channel: admission for hello, tag and seq checks for the rest."""
    now = time.monotonic()
    try:
        message = decode(line)
    except ValueError:
        return session.receive(("serial", None), line, now)[0]  # rejected, logged
    name = message.get("robot") if isinstance(message, dict) else None
    name = name if isinstance(name, str) else None
    if isinstance(message, dict) and message.get("type") == "hello":
        outgoing, _close = session.receive(("serial", name), line, now)
        if any(m.get("type") == "welcome" for _, m in outgoing):
            last_seq.pop(name, None)  # admitted (again): its seqs start afresh
        return outgoing
    if not tag_ok(message, session.secret):
        session.rejected += 1
        logger.warning("dropped a serial message with a bad or missing tag%s", "" if name is None else f" (claiming robot {name!r})")
        return []
    seq = message.get("seq")
    if name is not None and ("serial", name) in session.name_of:
        if not _is_int(seq) or (name in last_seq and seq <= last_seq[name]):
            session.rejected += 1
            logger.warning("dropped a serial message from %s: seq %r is not above %r (replayed?)", name, seq, last_seq.get(name))
            return []
        last_seq[name] = seq
    return session.receive(("serial", name), line, now)[0]


def run_robot_serial(
    session: RobotSession, channel: SerialChannel, *, retry_every: float = 1.0, give_up: float = 60.0, stop: Callable[[], bool] | None = None
) -> None:
    """Run one robot over a serial channel (blocking): hello until welcomed, then commands.

    A radio link loses messages, the controller's last ``finished`` too: a robot that hears
    nothing for ``give_up`` seconds stops (before a welcome, with an error). Messages for
    this robot without a correct tag, or with a command ``seq`` not above the last one, are
    dropped and logged; the robot's own messages after ``hello`` carry tags.
    """
    started = time.monotonic()
    last_hello = -math.inf
    last_heard = started
    high_seq = -1
    while not session.finished and not (stop and stop()):
        now = time.monotonic()
        if not session.welcomed:
            if now - started > give_up:
                raise ExecutionError(f"robot {session.name}: no answer from the controller within {give_up:g} s (is the shared secret right?)")
            if now - last_hello >= retry_every:
                channel.send(session.hello())
                last_hello = now
        elif now - last_heard > give_up:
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
                if isinstance(message, dict) and message.get("robot") == session.name:
                    seq = message.get("seq")
                    if not tag_ok(message, session.secret):
                        logger.warning("%s: dropped a message with a bad or missing tag", session.name)
                    elif _is_int(seq) and seq <= high_seq:
                        logger.warning("%s: dropped a message with an old seq %d (replayed?)", session.name, seq)
                    else:
                        high_seq = max(high_seq, seq) if _is_int(seq) else high_seq
                        last_heard = time.monotonic()
                        answers += session.receive(message, time.monotonic())
        for answer in answers:
            channel.send(seal(answer, session.secret))
