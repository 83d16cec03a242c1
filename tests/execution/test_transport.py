"""Executing plans across processes: TCP on 127.0.0.1 (real subprocesses) and serial over ptys.

Every test ends by itself: subprocesses have timeouts and are killed in ``finally``; all
traffic goes to 127.0.0.1.
"""

from __future__ import annotations

import json
import os
import queue
import select
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from attnplan.cli import build_parser, main
from attnplan.errors import ExecutionError
from attnplan.execution.authentication import controller_proof, new_nonce, read_secret, seal, session_key, tag_ok
from attnplan.execution.controller import ControllerOptions
from attnplan.execution.links import SerialChannel, _serial_incoming, parse_address, run_controller_serial, run_robot_serial
from attnplan.execution.robot import FaultModel
from attnplan.execution.sessions import ControllerSession, RobotSession
from attnplan.io import write_plan
from attnplan.planning.planner import solve

from helpers import Processes, console_operator, problem

pytestmark = pytest.mark.slow  # real processes, sockets or a browser (pyproject.toml: markers)

SECRET = "correct horse battery staple"


@pytest.fixture(scope="module")
def plan():
    return solve(problem(1, (60, [(5, 12), (18, 26), (44, 50)]), (58, [(15, 24), (36, 40), (45, 52)]), (55, [(20, 30)])), "greedy")


@pytest.fixture
def files(tmp_path, plan):
    write_plan(plan, tmp_path / "plan.json")
    (tmp_path / "secret").write_text(SECRET + "\n")
    return tmp_path


def first_line(process: subprocess.Popen, timeout: float = 30.0) -> str:
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: lines.put(process.stdout.readline()), daemon=True).start()
    try:
        return lines.get(timeout=timeout)
    except queue.Empty:
        raise AssertionError("the controller did not say where it listens") from None


def controller(processes: Processes, files: Path, *extra: str) -> tuple[subprocess.Popen, int]:
    process = processes.start("controller", str(files / "plan.json"), "--listen", "127.0.0.1:0", "--secret-file", str(files / "secret"),
                              "--time-scale", "0.04", "--connect-timeout", "40",
                              # only the watchdog bounds a run: a robot starved of CPU on a loaded machine is no failure
                              "--stall-timeout", "100000", *extra)
    line = first_line(process)
    assert line.startswith("listening on 127.0.0.1:"), line
    return process, parse_address(line.split()[2].rstrip(";"))[1]


def robot(processes: Processes, files: Path, name: str, port: int, *extra: str) -> subprocess.Popen:
    return processes.start("robot", name, "--connect", f"127.0.0.1:{port}", "--state-file", str(files / f"{name}.json"), "-q",
                           *extra, env={"ATTNPLAN_SECRET": SECRET})


def waypoint_of(files: Path, name: str) -> int:
    try:
        return json.loads((files / f"{name}.json").read_text())["waypoint"]
    except (OSError, ValueError, KeyError):
        return -1


def kill_and_restart(processes: Processes, files: Path, ctl: subprocess.Popen, port: int, robots: dict, name: str, *, at: int = 12) -> int:
    """Kill robot ``name`` (SIGKILL) once it has reached waypoint ``at``, start it again from
    its state file (in ``robots``); the waypoint it was killed at."""
    deadline = time.monotonic() + 40
    while waypoint_of(files, name) < at:
        assert time.monotonic() < deadline and ctl.poll() is None, f"{name} made no progress"
        time.sleep(0.05)
    robots[name].send_signal(signal.SIGKILL)
    robots[name].wait(timeout=10)
    killed_at = waypoint_of(files, name)
    robots[name] = robot(processes, files, name, port, "--seed", "9")
    return killed_at


def test_tcp_mission_survives_a_robot_killed_and_restarted(processes, files):
    ctl, port = controller(processes, files)
    robots = {name: robot(processes, files, name, port, "--speed-noise", "0.1", "--seed", str(k)) for k, name in enumerate(("r1", "r2", "r3"))}
    killed_at = kill_and_restart(processes, files, ctl, port, robots, "r2")
    out, err = ctl.communicate(timeout=60)
    assert ctl.returncode == 0, out + err
    assert "3/3 robots at their goal" in out and "most robots supervised at once 1 of 1" in out
    assert "r2 disconnected" in out and f"r2 connected, reports waypoint {killed_at}" in out
    for name, process in robots.items():
        assert process.wait(timeout=20) == 0, (name, process.stderr.read())
    assert waypoint_of(files, "r2") == waypoint_of(files, "r1") - 2  # r2's goal (58) is 2 waypoints short of r1's (60)


def _talk(port: int, *lines: bytes, read: int = 1) -> tuple[list[dict], socket.socket]:
    conn = socket.create_connection(("127.0.0.1", port), timeout=10)
    for line in lines:
        conn.sendall(line)
    reader = conn.makefile("rb")
    answers = []
    for _ in range(read):
        raw = reader.readline()
        if not raw:
            break
        answers.append(json.loads(raw))
    return answers, conn


def hang_up(conn: socket.socket) -> None:
    """Close now (a file made from the socket would otherwise keep it open)."""
    conn.shutdown(socket.SHUT_RDWR)
    conn.close()


class Peer:
    """A hand-driven robot on a raw TCP connection: it does the handshake and tags itself."""

    def __init__(self, port: int) -> None:
        self.conn = socket.create_connection(("127.0.0.1", port), timeout=10)
        self.reader = self.conn.makefile("rb")
        self.key: bytes | None = None

    def send(self, message: dict | bytes) -> None:
        self.conn.sendall(message if isinstance(message, bytes) else _line(seal(message, self.key) if self.key else message))

    def read(self) -> dict:
        return json.loads(self.reader.readline())

    def handshake(self, name: str, secret: str = SECRET, state: dict | None = None) -> dict:
        """hello, challenge (its proof checked), auth; returns the controller's answer."""
        nonce = new_nonce()
        self.send({"type": "hello", "robot": name, "nonce": nonce})
        challenge = self.read()
        assert challenge["type"] == "challenge" and challenge["nonce"] == nonce
        assert challenge["proof"] == controller_proof(SECRET.encode(), name, nonce, challenge["challenge"])
        key = session_key(secret.encode(), name, challenge["challenge"], nonce)
        self.conn.sendall(_line(seal({"type": "auth", "robot": name, "challenge": challenge["challenge"], "state": state}, key)))
        answer = self.read()
        if answer["type"] == "welcome":
            assert tag_ok(answer, key)
            self.key = key
        return answer

    def close(self) -> None:
        hang_up(self.conn)


def test_tcp_rejects_bad_peers_and_messages_and_keeps_running(processes, files):
    ctl, port = controller(processes, files)
    [answer], c = _talk(port, b"this is not json\n")
    assert answer["type"] == "error"
    hang_up(c)
    [answer], c = _talk(port, _line({"type": "hello", "robot": "r1", "secret": SECRET}))  # the old clear-text hello
    assert answer == {"type": "refused", "reason": "hello needs a robot name and a nonce"}
    hang_up(c)
    peer = Peer(port)
    answer = peer.handshake("r1", secret="guess")
    assert answer == {"type": "refused", "reason": "wrong shared secret (the auth's tag is wrong)"}  # no robot's name: not authenticated
    peer.close()
    [answer], c = _talk(port, b"[" * 5000 + b"\n")
    assert answer["type"] == "error" and "nested too deeply" in answer["reason"]
    hang_up(c)
    peer = Peer(port)
    answer = peer.handshake("r9")
    assert answer["type"] == "refused" and "unknown robot 'r9'" in answer["reason"]
    peer.close()
    r1 = Peer(port)
    welcome = r1.handshake("r1")
    assert welcome["type"] == "welcome" and welcome["pose"]["waypoint"] == 0
    # An impostor cannot take a connected robot's name, even with the secret.
    peer = Peer(port)
    answer = peer.handshake("r1")
    assert answer["type"] == "refused" and answer["reason"] == "robot r1 is already connected"
    peer.close()
    # Malformed, untagged and unknown messages from a connected robot: rejected, the connection stays.
    r1.send(b"{broken\n")
    r1.send(b'{"type": "state", "seq": 1, "robot": "r1", "waypoint": 0, "heading": 0, "sensor": "intersection", "busy": false}\n')
    r1.send({"type": "dance", "robot": "r1"})
    r1.send(b"[1, 2]\n")
    # Nor can a connected robot speak for another one.
    r1.send({"type": "state", "seq": 2, "robot": "r2", "waypoint": 0, "heading": 0, "sensor": "intersection", "busy": False})
    answers = [r1.read() for _ in range(5)]
    assert [a["type"] for a in answers] == ["error"] * 5 and all(tag_ok(a, r1.key) for a in answers)
    assert "bad or missing tag" in answers[1]["reason"] and "unknown message type 'dance'" in answers[2]["reason"]
    assert "state of robot 'r2' sent by 'r1'" in answers[4]["reason"]
    r1.close()
    # A robot process with a name the plan does not have is refused, in one line.
    stranger = robot(processes, files, "r9", port)
    assert stranger.wait(timeout=30) == 5
    err = stranger.stderr.read()
    assert err.count("\n") == 1 and "refused robot r9: unknown robot 'r9'" in err
    # A robot with a wrong secret learns it from the controller's proof, in one line.
    wrong = processes.start("robot", "r1", "--connect", f"127.0.0.1:{port}", "-q", env={"ATTNPLAN_SECRET": "not " + SECRET})
    assert wrong.wait(timeout=30) == 5
    err = wrong.stderr.read()
    assert err.count("\n") == 1 and "does not know our shared secret" in err
    # Nor does a robot whose state file says it is half-way before the mission started.
    (files / "r3.json").write_text(json.dumps({"robot": "r3", "waypoint": 7, "cell": [7, 0], "heading": 0, "position": 7.0}))
    stale = robot(processes, files, "r3", port)
    assert stale.wait(timeout=30) == 5 and "stale state file" in stale.stderr.read()
    (files / "r3.json").unlink()
    # The controller is alive: real robots now run the whole mission.
    robots = [robot(processes, files, name, port) for name in ("r1", "r2", "r3")]
    out, err = ctl.communicate(timeout=60)
    assert ctl.returncode == 0, out + err
    assert "3/3 robots at their goal" in out
    assert "refused a connection claiming robot 'r1': robot r1 is already connected" in err
    assert "rejected a message from r1: unknown message type 'dance'" in err
    assert "internal error" not in err and "Traceback" not in err
    assert all(p.wait(timeout=20) == 0 for p in robots)


def test_secret_is_required_and_compared_exactly(tmp_path, monkeypatch, files, capsys):
    monkeypatch.delenv("ATTNPLAN_SECRET", raising=False)
    assert main(["controller", str(files / "plan.json"), "--listen", "127.0.0.1:0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no shared secret" in err
    assert main(["robot", "r1", "--connect", "127.0.0.1:9"]) == 2
    assert "no shared secret" in capsys.readouterr().err
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(Exception, match="empty"):
        read_secret(str(tmp_path / "empty"))
    assert read_secret(None, {"ATTNPLAN_SECRET": "abc"}) == b"abc"
    assert read_secret(str(files / "secret")) == SECRET.encode()


def test_addresses_and_defaults(files, monkeypatch, capsys):
    args = build_parser().parse_args(["controller", "plan.json"])
    assert args.listen.startswith("127.0.0.1:")  # loopback unless told otherwise
    monkeypatch.setenv("ATTNPLAN_SECRET", SECRET)
    assert main(["controller", str(files / "plan.json"), "--listen", "127.0.0.1:http"]) == 2
    assert "is not a number" in capsys.readouterr().err
    assert main(["controller", str(files / "plan.json"), "--listen", "nowhere"]) == 2
    assert "HOST:PORT" in capsys.readouterr().err
    # Nothing listens on this port (held, bound but not listening, so nobody else gets it):
    # the robot gives up with one line.
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        assert main(["robot", "r1", "--connect", f"127.0.0.1:{port}", "--retry-for", "0.5"]) == 5
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot connect" in err
    assert main(["robot", "r1", "--serial", "/dev/no-such-modem"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot open serial port" in err


# -- serial over pseudo-terminals --------------------------------------------------------


class Mesh:
    """A radio mesh in a thread: what the controller's pty sends reaches every robot's pty,
    what a robot sends reaches the controller. Drops whole lines with probability ``loss``."""

    def __init__(self, robots: int, loss: float = 0.0, seed: int = 0) -> None:
        self.controller = os.openpty()
        self.robots = [os.openpty() for _ in range(robots)]
        self.loss, self.rng = loss, np.random.default_rng(seed)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._relay, daemon=True)
        self.thread.start()

    def name(self, pair) -> str:
        return os.ttyname(pair[1])

    def _relay(self) -> None:
        masters = [self.controller[0]] + [m for m, _ in self.robots]
        buffers = {m: b"" for m in masters}
        while not self.stop.is_set():
            ready, _, _ = select.select(masters, [], [], 0.05)
            for m in ready:
                try:
                    buffers[m] += os.read(m, 4096)
                except OSError:
                    continue
                while b"\n" in buffers[m]:
                    line, _, buffers[m] = buffers[m].partition(b"\n")
                    if self.loss and self.rng.random() < self.loss:
                        continue
                    targets = [r for r, _ in self.robots] if m == self.controller[0] else [self.controller[0]]
                    for t in targets:
                        os.write(t, line + b"\n")

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        for master, slave in [self.controller, *self.robots]:
            os.close(master)
            os.close(slave)


@pytest.mark.parametrize("loss", [0.0, 0.1])
def test_serial_mission_over_a_pty_mesh(loss):
    import serial  # pyserial, a dependency of attnplan

    plan = solve(problem(1, (12, [(2, 6)]), (10, [(3, 7)])), "greedy")
    mesh = Mesh(2, loss=loss, seed=1)
    ports, threads = [], []
    try:
        ctl_port = serial.Serial(mesh.name(mesh.controller), timeout=0.05)
        ports.append(ctl_port)
        session = ControllerSession(plan, b"s", time_scale=0.02, options=ControllerOptions(ack_timeout=5.0, stall_timeout=1e5),
                                     exclusive_names=False)
        results: dict = {}
        errors: list = []

        def run_controller() -> None:
            try:
                results["result"] = run_controller_serial(session, SerialChannel(ctl_port), connect_timeout=20)
            except Exception as exc:  # pragma: no cover - reported below
                errors.append(exc)

        threads = [threading.Thread(target=run_controller, daemon=True)]
        for k, (name, pair) in enumerate(zip(("r1", "r2"), mesh.robots)):
            port = serial.Serial(mesh.name(pair), timeout=0.05)
            ports.append(port)
            robot_session = RobotSession(name, b"s", FaultModel(speed_noise=0.1), np.random.default_rng(k), shared_channel=True)
            threads.append(threading.Thread(target=run_robot_serial, args=(robot_session, SerialChannel(port)), kwargs={"retry_every": 0.2, "give_up": 20, "stop": mesh.stop.is_set}, daemon=True))
        for thread in threads:
            thread.start()
        threads[0].join(timeout=40)
        assert not threads[0].is_alive() and not errors, errors
        result = results["result"]
        assert result.completed and set(result.finished) == {"r1", "r2"} and result.max_supervised == 1
        for thread in threads[1:]:  # the robots heard "finished" (said three times)
            thread.join(timeout=10)
            assert not thread.is_alive()
    finally:
        mesh.stop.set()
        for thread in threads[1:]:
            thread.join(timeout=5)
        for port in ports:
            port.close()
        mesh.close()


def admit(session: ControllerSession, conn, name: str, secret: bytes, *, state: dict | None = None, wall: float = 0.0):
    """Do the handshake of robot ``name`` on ``conn`` by hand; returns (answer, session key)."""
    nonce = new_nonce()
    [(_, challenge)], close = session.receive(conn, _line({"type": "hello", "robot": name, "nonce": nonce}), wall)
    assert not close and challenge["type"] == "challenge"
    key = session_key(secret, name, challenge["challenge"], nonce)
    outgoing, close = session.receive(conn, _line(seal({"type": "auth", "robot": name, "challenge": challenge["challenge"], "state": state}, key)), wall)
    return outgoing, key


def test_controller_session_survives_garbage(plan):
    """Random lines, hellos and states from random peers: rejected or used, never a crash."""
    rng = np.random.default_rng(5)
    session = ControllerSession(plan, b"k")
    values = [None, True, 0, -1, 7, 10**9, 1.5, float("nan"), "", "r1", "r2", "r3", "x", [], [1, 2], {}, {"a": 1}, "0" * 32]
    keys_ = ["type", "robot", "nonce", "challenge", "proof", "mac", "state", "waypoint", "heading", "sensor", "busy", "ack", "cell", "seq"]
    types = ["hello", "auth", "state", "step", "welcome", "dance", None, 3]
    keys = {}
    for conn, name in ((10, "r1"), (11, "r2"), (12, "r3")):  # the real robots, then the noise
        keys[conn] = admit(session, conn, name, b"k")[1]
    assert session.started_at is not None
    for k in range(3000):
        conn = [0, 1, 2, 3, 4, 5, 10, 11, 12][int(rng.integers(0, 9))]
        choice = rng.random()
        if choice < 0.1:
            line = bytes(rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8)) + b"\n"
        else:
            message = {key: values[int(rng.integers(len(values)))] for key in keys_ if rng.random() < 0.5}
            message["type"] = types[int(rng.integers(len(types)))]
            if message["type"] == "hello" and rng.random() < 0.5:
                message["nonce"] = new_nonce()
            if message["type"] == "state" and rng.random() < 0.7:
                message.update(robot=f"r{int(rng.integers(1, 4))}", waypoint=int(rng.integers(0, 70)), heading=int(rng.integers(0, 9)),
                               sensor=["centred", "intersection", "unknown", "up"][int(rng.integers(4))], busy=bool(rng.random() < 0.5), ack=None,
                               seq=int(rng.integers(0, 3000)))
                if conn in keys and rng.random() < 0.8 and not any(isinstance(v, float) and v != v for v in message.values()):
                    message = seal(message, keys[conn])  # a robot's own (tagged) nonsense
            line = (json.dumps(message, default=str) + "\n").encode()
        outgoing, close = session.receive(conn, line, wall=k * 0.01)
        assert all(isinstance(m, dict) and "type" in m for _, m in outgoing)
        if conn < 10 and (close or rng.random() < 0.05):
            session.lost(conn, wall=k * 0.01)
        session.timer(k * 0.01)
        assert session.controller.arbiter.max_supervised <= plan.operators
        assert sorted(session.conn_of) == ["r1", "r2", "r3"]  # nobody unseated a robot
    assert session.rejected > 100


# -- serial: admission and message authentication on a shared channel -------------------


class FakePort:
    """A serial port that yields ``data`` byte by byte and records what is written."""

    timeout = 0.05
    in_waiting = 0

    def __init__(self, data: bytes = b"") -> None:
        self.data, self.written = data, []

    def read(self, n: int) -> bytes:
        chunk, self.data = self.data[:1], self.data[1:]
        return chunk

    def write(self, raw: bytes) -> None:
        self.written.append(json.loads(raw))

    def flush(self) -> None:
        pass


def _line(message: dict) -> bytes:
    return (json.dumps(message) + "\n").encode()


def _until_drained(port: FakePort, after: int = 5):
    calls = [0]

    def stop() -> bool:
        calls[0] += 1 if not port.data else 0
        return calls[0] > after

    return stop


def _state(name: str, seq: int, waypoint: int = 0) -> dict:
    return {"type": "state", "seq": seq, "robot": name, "ack": None, "waypoint": waypoint, "cell": [waypoint, 0], "heading": 0,
            "position": float(waypoint), "sensor": "intersection", "busy": False, "activity": "idle"}


class SerialAdmission:
    """Handshakes on a shared channel, through the serial controller's own line handler."""

    def __init__(self, session: ControllerSession) -> None:
        self.session = session

    def __call__(self, message: dict) -> list[dict]:
        return [m for _, m in _serial_incoming(self.session, _line(message))]

    def admit(self, name: str, secret: bytes = b"s") -> tuple[list[dict], bytes]:
        nonce = new_nonce()
        [challenge] = self({"type": "hello", "robot": name, "nonce": nonce})
        key = session_key(secret, name, challenge["challenge"], nonce)
        return self(seal({"type": "auth", "robot": name, "challenge": challenge["challenge"], "state": None}, key)), key


def test_serial_forged_hello_and_untagged_messages_do_not_unseat_a_robot(plan):
    session = ControllerSession(plan, b"s", exclusive_names=False)
    channel = SerialAdmission(session)
    welcomes = []
    for name in ("r1", "r2"):
        answers, key = channel.admit(name)
        assert [m["type"] for m in answers] == ["welcome"] and tag_ok(answers[0], key)
        welcomes.append(answers[0])
    key1 = session.keys[("serial", "r1")]
    # A hello under a connected name is only challenged; an auth with a wrong secret is refused.
    answers, _ = channel.admit("r1", secret=b"WRONG")
    assert answers == [{"type": "refused", "reason": "wrong shared secret (the auth's tag is wrong)"}]  # names no robot
    assert channel(_state("r1", 5, waypoint=3))[0]["reason"] == "bad or missing tag"  # no tag
    channel({**seal(_state("r1", 6, waypoint=3), key1), "waypoint": 4})  # tag of another body
    channel(seal(_state("r2", 1), b"s"))  # tagged with the secret itself, not the session key
    channel(seal(_state("r2", 1), key1))  # tagged with another robot's session key
    assert sorted(session.conn_of) == ["r1", "r2"] and session.controller.tracks["r1"].waypoint == 0
    assert session.keys[("serial", "r1")] == key1 and session.rejected == 5
    assert not tag_ok({**welcomes[0], "robot": "r2"}, key1) and not tag_ok(welcomes[0], b"s")


def test_serial_tagged_states_are_used_and_replays_dropped(plan, caplog):
    session = ControllerSession(plan, b"s", exclusive_names=False)
    channel = SerialAdmission(session)
    keys = {name: channel.admit(name)[1] for name in ("r1", "r2", "r3")}
    assert session.started_at is not None
    good = seal(_state("r2", 1), keys["r2"])
    channel(good)
    assert session.controller.tracks["r2"].last_seq == 1
    assert channel(good) == []  # the replay: dropped by the controller, said in the log
    assert "dropped a stale state of r2: seq 1 is not above 1" in caplog.text


def test_serial_controller_survives_a_surrogate_nonce_and_deep_nesting(plan):
    port = FakePort(b'{"type":"hello","robot":"r1","nonce":"\\ud800"}\n' + b"[" * 5000 + b"\n")
    session = ControllerSession(plan, b"s", exclusive_names=False)
    run_controller_serial(session, SerialChannel(port), stop=_until_drained(port))  # no exception
    assert session.rejected == 2 and not session.conn_of
    assert [m["type"] for m in port.written] == ["refused", "error"] and all("robot" not in m for m in port.written)


def _challenge_for(hello: dict, secret: bytes = b"s") -> dict:
    ours = new_nonce()
    return {"type": "challenge", "robot": hello["robot"], "nonce": hello["nonce"], "challenge": ours,
            "proof": controller_proof(secret, hello["robot"], hello["nonce"], ours)}


def test_robot_session_checks_proofs_tags_and_seqs_and_ignores_refusals_once_welcomed():
    session = RobotSession("r1", b"s", FaultModel(), np.random.default_rng(0), shared_channel=True)
    hello = session.hello()
    assert set(hello) == {"type", "robot", "nonce"}  # no secret on the wire
    assert session.receive(_challenge_for(hello, b"wrong"), 0.0) == []  # a forged challenge on a shared channel: ignored
    assert session.receive(_challenge_for({"robot": "r1", "nonce": new_nonce()}), 0.0) == []  # for a hello we never sent
    challenge = _challenge_for(session.hello())
    [auth] = session.receive(challenge, 0.0)
    key = session_key(b"s", "r1", challenge["challenge"], challenge["nonce"])
    assert auth["type"] == "auth" and tag_ok(auth, key)
    welcome = {"type": "welcome", "robot": "r1", "time_scale": 1.0, "pose": {"waypoint": 0, "cell": [0, 0], "heading": 0, "position": 0.0}, "speed": 1.0}
    step = {"type": "step", "seq": 7, "robot": "r1", "target": 1, "distance": 1.0, "cell": [1, 0]}
    assert session.receive(welcome, 0.0) == [] and not session.welcomed  # untagged: dropped
    assert session.receive(seal(welcome, b"s"), 0.0) == [] and not session.welcomed  # keyed with the secret: dropped
    [state] = session.receive(seal({**welcome, "time_scale": 2.0}, key), 0.0)
    assert session.welcomed and session.time_scale == 2.0 and tag_ok(state, key)
    assert session.receive(seal(welcome, key), 0.1) == [] and session.time_scale == 2.0  # a replayed welcome
    assert session.receive({"type": "refused", "robot": "r1", "reason": "bad state"}, 0.1) == []  # untagged: another process's
    assert session.receive(_challenge_for(session.hello()), 0.1) == []  # welcomed: challenges are not for us
    [answer] = session.receive(seal(step, key), 0.1)
    assert answer["ack"] == 7 and tag_ok(answer, key) and session.agent.action.target == 1
    assert session.receive(seal({**step, "target": 2}, key), 0.2) == []  # an old seq: dropped
    # Over TCP a wrong proof over our own nonce means a wrong secret: one clear error.
    tcp = RobotSession("r1", b"s", FaultModel(), np.random.default_rng(0))
    with pytest.raises(ExecutionError, match="does not know our shared secret"):
        tcp.receive(_challenge_for(tcp.hello(), b"wrong"), 0.0)


def test_auth_state_must_be_the_auths_robot(plan):
    session = ControllerSession(plan, b"k")
    [(_, answer)], key = admit(session, 1, "r1", b"k", state=_state("r2", 1))
    assert answer["type"] == "refused" and "state of robot 'r2' in the auth of 'r1'" in answer["reason"] and tag_ok(answer, key)
    assert not session.conn_of


@pytest.mark.parametrize("content, wanted", [
    ({"waypoint": 1, "cell": [1], "heading": 0, "position": 1}, "cell must be a pair"),
    ({"waypoint": 1, "cell": [1, 0], "heading": float("inf"), "position": 1}, "heading must be"),
    ({"waypoint": 1, "cell": [1, 0], "heading": 8, "position": 1}, "heading must be"),
    ({"waypoint": 1, "cell": [1, 0], "heading": 0, "position": float("nan")}, "position must be"),
    ({"waypoint": 1, "cell": [1, 0], "heading": 0, "position": -1}, "position must be"),
    ({"waypoint": -1, "cell": [1, 0], "heading": 0, "position": 1}, "waypoint must be"),
    ({"waypoint": True, "cell": [1, 0], "heading": 0, "position": 1}, "waypoint must be"),
    ({"robot": "r2", "waypoint": 1, "cell": [1, 0], "heading": 0, "position": 1}, "state of robot 'r2', not of 'r1'"),
    ({"waypoint": 1, "cell": None, "heading": 0}, "no position"),
    ([1, 2], "JSON object"),
])
def test_bad_state_files_are_one_line_errors(tmp_path, monkeypatch, capsys, content, wanted):
    monkeypatch.setenv("ATTNPLAN_SECRET", SECRET)
    path = tmp_path / "r1.json"
    path.write_text(json.dumps(content))  # Infinity and NaN as Python's json writes them
    with socket.socket() as held:  # never contacted: the file is checked first
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        assert main(["robot", "r1", "--connect", f"127.0.0.1:{port}", "--state-file", str(path), "--retry-for", "0.2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and wanted in err, err


def test_unwritable_state_file_is_noticed_before_connecting(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("ATTNPLAN_SECRET", SECRET)
    path = tmp_path / "missing" / "r1.json"
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        assert main(["robot", "r1", "--connect", f"127.0.0.1:{port}", "--state-file", str(path), "--retry-for", "0.2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not exist" in err and str(tmp_path / "missing") in err


def test_listening_beyond_loopback_warns(files, monkeypatch, capsys):
    monkeypatch.setenv("ATTNPLAN_SECRET", SECRET)
    # 192.0.2.1 (TEST-NET-1) is no address of this machine: the bind fails, nothing is sent.
    code = main(["controller", str(files / "plan.json"), "--listen", "192.0.2.1:0", "--connect-timeout", "0.5"])
    err = capsys.readouterr().err
    assert code != 0 and "warning: --listen 192.0.2.1 is not a loopback address" in err
    assert main(["controller", str(files / "plan.json"), "--listen", "127.0.0.1:http"]) == 2
    assert "warning" not in capsys.readouterr().err


def test_tcp_controller_with_the_console_waits_for_each_confirmation(processes, files):
    """controller --console: robots enter only when the operator confirms at the console."""
    ctl = processes.start(
        "controller", str(files / "plan.json"), "--listen", "127.0.0.1:0", "--secret-file", str(files / "secret"),
        "--time-scale", "0.04", "--connect-timeout", "40", "--stall-timeout", "100000", "--console", "127.0.0.1:0",
    )
    lines = [first_line(ctl) for _ in range(3)]
    assert lines[0].startswith("operator console"), lines
    url = lines[1].split(": ", 1)[1].strip()
    port = parse_address(lines[2].split()[2].rstrip(";"))[1]
    confirmed: list = []
    console_operator(url, confirmed)
    robots = [robot(processes, files, name, port) for name in ("r1", "r2", "r3")]
    out, err = ctl.communicate(timeout=90)
    assert ctl.returncode == 0, out + err
    assert "3/3 robots at their goal" in out
    assert sorted(confirmed) == [("r1", 0), ("r1", 1), ("r1", 2), ("r2", 0), ("r2", 1), ("r2", 2), ("r3", 0)]
    assert out.count("confirms watching") == 7
    for process in robots:
        assert process.wait(timeout=20) == 0
