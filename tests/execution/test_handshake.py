"""The challenge-response handshake: no secret on the wire, no replay of a recorded session,
hard limits on connections that never complete it (issue 11, section 5)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import select
import socket
import threading

import numpy as np
import pytest

from attnplan.errors import ExecutionError
from attnplan.execution.authentication import new_nonce
from attnplan.execution.controller import ControllerOptions
from attnplan.execution.links import serve_controller
from attnplan.execution.protocol import decode, encode
from attnplan.execution.robot import FaultModel
from attnplan.execution.sessions import ControllerSession, RobotSession
from attnplan.planning.planner import solve

from helpers import problem

pytestmark = pytest.mark.slow  # real processes, sockets or a browser (pyproject.toml: markers)

SECRET = b"correct horse battery staple"


@pytest.fixture(scope="module")
def plan():
    return solve(problem(1, (12, [(2, 6)]), (10, [(3, 7)])), "greedy")


def run_mission(plan, secret: bytes = SECRET, robot_secret: bytes = SECRET, limit: int = 5000):
    """Controller and robot sessions in one process on a virtual clock; every line is recorded.

    Returns the controller session and the transcript: (sender, line) in the order sent.
    """
    session = ControllerSession(plan, secret, options=ControllerOptions(replan_threshold=None))
    robots = {r.name: RobotSession(r.name, robot_secret, FaultModel(), np.random.default_rng(k)) for k, r in enumerate(plan.robots)}
    transcript: list[tuple[str, bytes]] = []
    inbox: list[tuple[str, bytes]] = []  # (robot name, line to the controller)
    now = 0.0

    def to_controller(name: str, messages) -> None:
        for message in messages:
            line = encode(message)
            transcript.append((name, line))
            inbox.append((name, line))

    for name, robot in robots.items():
        to_controller(name, [robot.hello()])
    for _ in range(limit):
        while inbox and not session.done:
            name, line = inbox.pop(0)
            outgoing, _close = session.receive(name, line, now)
            for conn, message in outgoing:
                transcript.append(("controller", encode(message)))
                to_controller(conn, robots[conn].receive(decode(encode(message)), now))
        if session.done:
            for conn, message in session.farewell():
                robots[conn].receive(message, now)
            return session, robots, transcript
        wakes = [t for t in [session.deadline(), *(r.wake_at() for r in robots.values())] if t is not None]
        if not wakes:
            return session, robots, transcript
        now = max(now, min(wakes))
        for name, robot in robots.items():
            to_controller(name, robot.advance(now))
        for conn, message in session.timer(now):
            transcript.append(("controller", encode(message)))
            to_controller(conn, robots[conn].receive(message, now))
    raise AssertionError("the mission did not end")


def test_a_mission_never_puts_the_secret_on_the_wire(plan):
    session, robots, transcript = run_mission(plan)
    result = session.controller.result()
    assert result.completed and set(result.finished) == {"r1", "r2"}
    assert all(r.finished for r in robots.values())
    kinds = [json.loads(line)["type"] for _, line in transcript]
    assert {"hello", "challenge", "auth", "welcome", "step", "state", "finished"} <= set(kinds)
    wire = b"".join(line for _, line in transcript)
    assert SECRET not in wire and SECRET.hex().encode() not in wire and b"secret" not in wire


def test_a_recorded_session_replayed_to_a_fresh_controller_is_refused(plan):
    _, _, transcript = run_mission(plan)
    fresh = ControllerSession(plan, SECRET, options=ControllerOptions(replan_threshold=None))
    answers = []
    for sender, line in transcript:
        if sender != "controller":  # everything the robots said, byte for byte
            outgoing, close = fresh.receive(sender, line, 0.0)
            answers += [m for _, m in outgoing]
            if close:
                fresh.lost(sender, 0.0)
    assert not fresh.conn_of and fresh.started_at is None  # nobody admitted, the mission never started
    reasons = [m["reason"] for m in answers if m["type"] == "refused"]
    assert reasons.count("auth for no challenge of ours") == 2  # each robot's recorded auth
    assert set(reasons) == {"auth for no challenge of ours", "the first message must be hello"}  # its states
    assert {m["type"] for m in answers} <= {"challenge", "refused"}


def test_a_recorded_session_replayed_to_a_fresh_robot_moves_nothing(plan):
    _, _, transcript = run_mission(plan)
    fresh = RobotSession("r1", SECRET, FaultModel(), np.random.default_rng(0))
    fresh.hello()  # it is waiting for an answer to its own, new nonce
    answers = []
    for sender, line in transcript:
        if sender == "controller" and json.loads(line).get("robot") == "r1":
            answers += fresh.receive(decode(line), 0.0)
    assert answers == [] and not fresh.welcomed and fresh.agent is None and not fresh.finished


def test_a_wrong_secret_is_refused_on_either_side(plan):
    # The robot with the wrong secret sees the controller fail to prove the secret...
    with pytest.raises(ExecutionError, match="does not know our shared secret"):
        run_mission(plan, robot_secret=b"not the secret")
    # ...and a controller with a wrong secret cannot welcome it either.
    with pytest.raises(ExecutionError, match="does not know our shared secret"):
        run_mission(plan, secret=b"not the secret")


# -- TCP: a real listener on 127.0.0.1 ---------------------------------------------------


class Listener:
    """``serve_controller`` in a thread of its own; ``stop`` cancels it."""

    def __init__(self, plan, options=None, **limits) -> None:
        self.session = ControllerSession(plan, SECRET, options=options or ControllerOptions())
        self.ready = threading.Event()
        self.port = 0
        self.thread = threading.Thread(target=asyncio.run, args=(self._main(limits),), daemon=True)
        self.thread.start()
        assert self.ready.wait(10), "the controller did not listen"

    def _listening(self, host: str, port: int) -> None:
        self.port = port
        self.ready.set()

    async def _main(self, limits) -> None:
        self.loop = asyncio.get_running_loop()
        self.task = asyncio.current_task()
        with contextlib.suppress(asyncio.CancelledError):
            await serve_controller(self.session, "127.0.0.1", 0, on_listening=self._listening, connect_timeout=60.0, **limits)

    @property
    def running(self) -> bool:
        return self.thread.is_alive()

    def connect(self) -> socket.socket:
        return socket.create_connection(("127.0.0.1", self.port), timeout=10)

    def stop(self) -> None:
        # Python 3.11's wait_for may swallow a cancellation that meets a timeout: ask again.
        for _ in range(100):
            if not self.thread.is_alive():  # the mission ended by itself
                return
            with contextlib.suppress(RuntimeError):  # its loop closed meanwhile
                self.loop.call_soon_threadsafe(self.task.cancel)
            self.thread.join(timeout=0.2)
            if not self.thread.is_alive():
                return
        raise AssertionError("the controller did not stop")


def closed_by_peer(conn: socket.socket, *, keep_sending: bytes | None = None, rounds: int = 100) -> bool:
    """Whether the controller closes ``conn`` within ``rounds`` reads of 0.1 s (sending
    ``keep_sending`` before each)."""
    conn.settimeout(0.1)
    for _ in range(rounds):
        try:
            if keep_sending:
                conn.sendall(keep_sending)
            while True:
                data = conn.recv(4096)
                if not data:
                    return True
        except TimeoutError:
            continue
        except (ConnectionResetError, BrokenPipeError):
            return True
    return False


@pytest.mark.parametrize("chatter", [b"\n", b"   \n", None])
def test_tcp_handshake_deadline_runs_from_accept_whatever_the_peer_sends(plan, chatter):
    listener = Listener(plan, handshake_timeout=0.5)
    try:
        with listener.connect() as conn:
            if chatter is None:  # a hello, but never an auth; then hellos again (challenged, not admitted)
                chatter = encode({"type": "hello", "robot": "r1", "nonce": new_nonce()})
            assert closed_by_peer(conn, keep_sending=chatter, rounds=100)  # 10 s of chatter against a 0.5 s deadline
        assert listener.running and not listener.session.conn_of  # closed by the deadline, not by the end of the run
    finally:
        listener.stop()


def test_tcp_caps_unauthenticated_connections_by_evicting_the_oldest(plan):
    """At the cap a new connection is not turned away (idle peers would lock every robot
    out): the oldest connection in the handshake goes instead. More in test_transport_attacks.py."""
    listener = Listener(plan, handshake_timeout=60.0, max_unauthenticated=3)
    try:
        held = [listener.connect() for _ in range(3)]
        for conn in held:  # each one is in the handshake (its hello is answered)
            conn.sendall(encode({"type": "hello", "robot": "r1", "nonce": new_nonce()}))
            assert json.loads(conn.makefile("rb").readline())["type"] == "challenge"
        late = listener.connect()
        assert closed_by_peer(held[0], rounds=20)  # evicted at once, not at the deadline
        late.sendall(encode({"type": "hello", "robot": "r2", "nonce": new_nonce()}))
        late.settimeout(10)
        assert json.loads(late.makefile("rb").readline())["type"] == "challenge"
        for conn in held[1:]:  # the others are still in their handshake
            conn.settimeout(0.2)
            with pytest.raises(TimeoutError):
                conn.recv(1)
        assert listener.running
        for conn in (*held, late):
            conn.close()
    finally:
        listener.stop()


def test_tcp_drops_a_replayed_state_and_keeps_the_operator_with_the_robot_inside(plan):
    """A state message recorded on the wire and sent again on the robot's own connection: the
    seq is old, so it is dropped, and the robot inside its segment keeps its operator."""
    listener = Listener(plan)
    robots = {name: RobotSession(name, SECRET, FaultModel(), np.random.default_rng(k)) for k, name in enumerate(("r1", "r2"))}
    conns = {name: listener.connect() for name in robots}
    buffers = {name: b"" for name in robots}
    sent: dict[str, list[bytes]] = {name: [] for name in robots}
    controller = listener.session.controller

    def say(name: str, messages) -> None:
        for message in messages:
            sent[name].append(encode(message))
            conns[name].sendall(sent[name][-1])

    def serve(name: str) -> None:
        """The controller's messages to robot ``name``, answered; its actions end at once."""
        if select.select([conns[name]], [], [], 0.02)[0]:
            buffers[name] += conns[name].recv(65536)
        while b"\n" in buffers[name]:
            line, _, buffers[name] = buffers[name].partition(b"\n")
            say(name, robots[name].receive(decode(line), 0.0))
            agent = robots[name].agent
            if agent is not None and agent.next_time() is not None:
                say(name, robots[name].advance(agent.next_time()))

    try:
        for name in robots:
            say(name, [robots[name].hello()])
        r1 = controller.tracks["r1"]
        entry, exit_ = r1.route.segments[0]
        for _ in range(400):  # r2 just answers; r1 drives until it is inside its segment
            if robots["r1"].agent is not None and entry < robots["r1"].agent.pose.waypoint < exit_ and "r1" in controller.arbiter.grants:
                break
            for name in robots:
                serve(name)
        else:
            raise AssertionError("r1 never got inside its segment")
        inside = robots["r1"].agent.pose.waypoint
        before = next(line for line in sent["r1"] if json.loads(line).get("type") == "state" and json.loads(line)["waypoint"] < entry)
        conns["r1"].sendall(before)  # the replay: bytes r1 really sent, with a correct tag
        fresh = robots["r1"]._sealed([robots["r1"].agent.state()])[0]
        conns["r1"].sendall(encode(fresh))  # then a fresh report: when it is in, the replay was handled
        for _ in range(100):
            if "r1" not in controller.arbiter.grants or getattr(r1, "last_seq", None) == fresh["seq"]:
                break
            threading.Event().wait(0.05)
        assert "r1" in controller.arbiter.grants, "a replayed state released r1's operator inside its segment"
        assert r1.last_seq == fresh["seq"] and r1.waypoint == inside
    finally:
        for conn in conns.values():
            conn.close()
        listener.stop()


class DroppingProxy:
    """127.0.0.1 relay to the controller that cuts its first connection after ``after`` lines
    from the robot; later connections are relayed to the end."""

    def __init__(self, target: int, after: int | None) -> None:
        self.recorded = bytearray()  # every byte the robots sent, in order
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.target, self.after = target, after
        self.connections = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        self.server.settimeout(0.1)
        while not self.stop.is_set():
            try:
                robot, _ = self.server.accept()
            except TimeoutError:
                continue
            self.connections += 1
            upstream = socket.create_connection(("127.0.0.1", self.target))
            threading.Thread(target=self._relay, args=(robot, upstream, self.after if self.connections == 1 else None), daemon=True).start()

    def _relay(self, robot: socket.socket, upstream: socket.socket, cut_after: int | None) -> None:
        lines = 0
        with robot, upstream:
            while not self.stop.is_set():
                ready, _, _ = select.select([robot, upstream], [], [], 0.1)
                for source in ready:
                    try:
                        data = source.recv(65536)
                        if data:
                            (upstream if source is robot else robot).sendall(data)
                    except OSError:  # a peer reset its end: the connection is over, as on a real link
                        return
                    if not data:
                        return
                    if source is robot:
                        self.recorded += data
                        lines += data.count(b"\n")
                        if cut_after is not None and lines >= cut_after:
                            return  # both ends closed: the robot sees its connection lost

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)
        self.server.close()


def test_a_robot_whose_connection_drops_reconnects_with_a_new_handshake(plan):
    from attnplan.execution.links import run_robot_tcp

    # Only the watchdog bounds the run: a robot thread starved of CPU on a loaded machine is
    # no stalled robot (at 0.05 s per plan second, 30 plan seconds are 1.5 wall seconds).
    listener = Listener(plan, options=ControllerOptions(stall_timeout=1e5))
    listener.session.time_scale = 0.05
    proxy = DroppingProxy(listener.port, after=6)  # hello, auth, then a few states
    errors: list = []

    def drive(name: str, port: int, seed: int) -> None:
        try:
            asyncio.run(run_robot_tcp(RobotSession(name, SECRET, FaultModel(), np.random.default_rng(seed)), "127.0.0.1", port, retry_for=20))
        except Exception as exc:  # reported below
            errors.append(exc)

    robots = [threading.Thread(target=drive, args=("r1", proxy.port, 1), daemon=True),
              threading.Thread(target=drive, args=("r2", listener.port, 2), daemon=True)]
    try:
        for thread in robots:
            thread.start()
        for thread in robots:
            thread.join(timeout=60)
        assert not errors and not any(t.is_alive() for t in robots), errors
        result = listener.session.controller.result()
        assert result.completed and set(result.finished) == {"r1", "r2"}
        assert proxy.connections == 2  # the cut one, and the robot's second handshake
    finally:
        proxy.close()
        listener.stop()


def test_a_restarted_robot_reports_with_rising_seqs_from_its_auth_on(plan, tmp_path):
    """The state in a restarted robot's auth and its first report after the welcome come from
    one agent: the report's seq is above the auth's, so the controller takes it."""
    state_file = tmp_path / "r1.json"
    state_file.write_text(json.dumps({"robot": "r1", "waypoint": 0, "cell": [0, 0], "heading": 0, "position": 0.0}))
    robot = RobotSession("r1", SECRET, FaultModel(), np.random.default_rng(0), state_file=str(state_file))
    hello = robot.hello()
    session = ControllerSession(plan, SECRET)
    [(_, challenge)], _ = session.receive("c", encode(hello), 0.0)
    [auth] = robot.receive(challenge, 0.0)
    outgoing, _ = session.receive("c", encode(auth), 0.0)  # admitted: the welcome, tagged
    [report] = robot.receive(decode(encode(outgoing[0][1])), 0.0)
    assert report["type"] == "state" and report["seq"] > auth["state"]["seq"]


def test_bytes_recorded_on_the_wire_replayed_to_a_fresh_controller_are_refused(plan):
    from attnplan.execution.links import run_robot_tcp

    first = Listener(plan)
    first.session.time_scale = 0.02
    proxy = DroppingProxy(first.port, after=None)  # records r1's bytes of a whole mission
    threads = [threading.Thread(target=asyncio.run, daemon=True, args=(
        run_robot_tcp(RobotSession(name, SECRET, FaultModel(), np.random.default_rng(k)), "127.0.0.1", port, retry_for=20),))
        for k, (name, port) in enumerate((("r1", proxy.port), ("r2", first.port)))]
    try:
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=60)
        assert first.session.controller.result().completed
    finally:
        proxy.close()
        first.stop()
    recorded = bytes(proxy.recorded)
    assert recorded.count(b"\n") > 10 and SECRET not in recorded
    fresh = Listener(plan)
    try:
        with fresh.connect() as conn:
            conn.sendall(recorded)
            answers = [json.loads(line) for line in conn.makefile("rb")]  # until the controller hangs up
        assert [a["type"] for a in answers] == ["challenge", "refused"]
        assert answers[1] == {"type": "refused", "reason": "auth for no challenge of ours"}
        assert not fresh.session.conn_of and fresh.session.started_at is None
    finally:
        fresh.stop()
