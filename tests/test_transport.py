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
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from attnplan.cli import build_parser, main
from attnplan.execution.controller import ControllerOptions
from attnplan.execution.robot import FaultModel
from attnplan.execution.transport import (
    ControllerSession, RobotSession, SerialChannel, parse_address, read_secret, run_controller_serial, run_robot_serial, seal,
    secret_matches, tag_ok,
)
from attnplan.io import write_plan
from attnplan.planning.planner import solve

from helpers import problem

SECRET = "correct horse battery staple"


@pytest.fixture(scope="module")
def plan():
    return solve(problem(1, (60, [(5, 12), (18, 26), (44, 50)]), (58, [(15, 24), (36, 40), (45, 52)]), (55, [(20, 30)])), "greedy")


@pytest.fixture
def files(tmp_path, plan):
    write_plan(plan, tmp_path / "plan.json")
    (tmp_path / "secret").write_text(SECRET + "\n")
    return tmp_path


class Processes:
    """Subprocesses of one test; every one is killed at the end, whatever happened."""

    def __init__(self) -> None:
        self.running: list[subprocess.Popen] = []

    def start(self, *args: str, env: dict | None = None) -> subprocess.Popen:
        process = subprocess.Popen(
            [sys.executable, "-m", "attnplan", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, **(env or {})},
        )
        self.running.append(process)
        return process

    def close(self) -> None:
        for process in self.running:
            if process.poll() is None:
                process.kill()
            process.wait(timeout=10)


@pytest.fixture
def processes():
    group = Processes()
    yield group
    group.close()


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


def test_tcp_mission_survives_a_robot_killed_and_restarted(processes, files):
    ctl, port = controller(processes, files)
    robots = {name: robot(processes, files, name, port, "--speed-noise", "0.1", "--seed", str(k)) for k, name in enumerate(("r1", "r2", "r3"))}
    deadline = time.monotonic() + 40
    while waypoint_of(files, "r2") < 12:
        assert time.monotonic() < deadline and ctl.poll() is None, "r2 made no progress"
        time.sleep(0.05)
    robots["r2"].send_signal(signal.SIGKILL)
    robots["r2"].wait(timeout=10)
    killed_at = waypoint_of(files, "r2")
    robots["r2"] = robot(processes, files, "r2", port, "--seed", "9")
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


def _hello(name: str, secret: str | None = SECRET) -> bytes:
    message = {"type": "hello", "robot": name, "state": None}
    if secret is not None:
        message["secret"] = secret
    return (json.dumps(message) + "\n").encode()


def test_tcp_rejects_bad_peers_and_messages_and_keeps_running(processes, files):
    ctl, port = controller(processes, files)
    [answer], c = _talk(port, b"this is not json\n")
    assert answer["type"] == "error"
    hang_up(c)
    [answer], c = _talk(port, _hello("r1", "guess"))
    assert answer == {"type": "refused", "reason": "wrong or missing shared secret"}  # no robot's name: not authenticated
    hang_up(c)
    # A secret that is no valid string, a line nested too deeply: refused / rejected, no crash.
    [answer], c = _talk(port, b'{"type": "hello", "robot": "r1", "secret": "\\ud800"}\n')
    assert answer == {"type": "refused", "reason": "wrong or missing shared secret"}
    hang_up(c)
    [answer], c = _talk(port, b"[" * 5000 + b"\n")
    assert answer["type"] == "error" and "nested too deeply" in answer["reason"]
    hang_up(c)
    [answer], c = _talk(port, _hello("r1", None))
    assert answer["type"] == "refused" and "secret" in answer["reason"]
    hang_up(c)
    [answer], c = _talk(port, _hello("r9"))
    assert answer["type"] == "refused" and "unknown robot 'r9'" in answer["reason"]
    hang_up(c)
    [welcome], r1 = _talk(port, _hello("r1"))
    assert welcome["type"] == "welcome" and welcome["pose"]["waypoint"] == 0
    # An impostor cannot take a connected robot's name.
    [answer], c = _talk(port, _hello("r1"))
    assert answer["type"] == "refused" and answer["reason"] == "robot r1 is already connected"
    hang_up(c)
    # Malformed and unknown messages from a connected robot: rejected, the connection stays.
    r1.sendall(b"{broken\n")
    r1.sendall(b'{"type": "dance"}\n')
    r1.sendall(b'[1, 2]\n')
    # Nor can a connected robot speak for another one.
    r1.sendall(b'{"type": "state", "robot": "r2", "waypoint": 0, "heading": 0, "sensor": "intersection", "busy": false}\n')
    reader = r1.makefile("rb")
    answers = [json.loads(reader.readline()) for _ in range(4)]
    assert [a["type"] for a in answers] == ["error"] * 4 and "unknown message type 'dance'" in answers[1]["reason"]
    assert "state of robot 'r2' sent by 'r1'" in answers[3]["reason"]
    hang_up(r1)
    # A robot process with a name the plan does not have is refused, in one line.
    stranger = robot(processes, files, "r9", port)
    assert stranger.wait(timeout=30) == 5
    err = stranger.stderr.read()
    assert err.count("\n") == 1 and "refused robot r9: unknown robot 'r9'" in err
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
    assert secret_matches(SECRET, SECRET.encode()) and not secret_matches(SECRET[:-1], SECRET.encode())
    assert not secret_matches(None, b"x") and not secret_matches(3, b"x")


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
    serial = pytest.importorskip("serial")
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


def test_controller_session_survives_garbage(plan):
    """Random lines, hellos and states from random peers: rejected or used, never a crash."""
    rng = np.random.default_rng(5)
    session = ControllerSession(plan, b"k")
    values = [None, True, 0, -1, 7, 10**9, 1.5, float("nan"), "", "r1", "r2", "r3", "x", [], [1, 2], {}, {"a": 1}]
    keys = ["type", "robot", "secret", "state", "waypoint", "heading", "sensor", "busy", "ack", "cell", "seq"]
    types = ["hello", "state", "step", "welcome", "dance", None, 3]
    for conn, name in ((10, "r1"), (11, "r2"), (12, "r3")):  # the real robots, then the noise
        session.receive(conn, (json.dumps({"type": "hello", "robot": name, "secret": "k", "state": None}) + "\n").encode(), wall=0.0)
    assert session.started_at is not None
    for k in range(3000):
        conn = [0, 1, 2, 3, 4, 5, 10, 11, 12][int(rng.integers(0, 9))]
        choice = rng.random()
        if choice < 0.1:
            line = bytes(rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8)) + b"\n"
        else:
            message = {key: values[int(rng.integers(len(values)))] for key in keys if rng.random() < 0.5}
            message["type"] = types[int(rng.integers(len(types)))]
            if rng.random() < 0.5:
                message["secret"] = "k"
            if message["type"] == "state" and rng.random() < 0.7:
                message.update(robot=f"r{int(rng.integers(1, 4))}", waypoint=int(rng.integers(0, 70)), heading=int(rng.integers(0, 9)),
                               sensor=["centred", "intersection", "unknown", "up"][int(rng.integers(4))], busy=bool(rng.random() < 0.5), ack=None)
            if message["type"] == "hello" and rng.random() < 0.5:
                message["state"] = None
            line = (json.dumps(message, default=str) + "\n").encode()
        outgoing, close = session.receive(conn, line, wall=k * 0.01)
        assert all(isinstance(m, dict) and "type" in m for _, m in outgoing)
        if conn < 10 and (close or rng.random() < 0.05):
            session.lost(conn, wall=k * 0.01)
        session.timer(k * 0.01)
        assert session.controller.arbiter.max_supervised <= plan.operators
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


def test_serial_forged_hello_and_untagged_messages_do_not_unseat_a_robot(plan):
    hello = lambda name, secret: _line({"type": "hello", "robot": name, "secret": secret, "state": None})  # noqa: E731
    lines = [
        hello("r1", "s"), hello("r2", "s"),
        hello("r1", "WRONG"),  # a forged hello under a connected name
        _line(_state("r1", 5, waypoint=3)),  # no tag
        _line({**seal(_state("r1", 6, waypoint=3), b"s"), "waypoint": 4}),  # tag of another body
        _line(seal(_state("r2", 1), b"not the secret")),  # tag with another key
    ]
    port = FakePort(b"".join(lines))
    session = ControllerSession(plan, b"s", exclusive_names=False)
    run_controller_serial(session, SerialChannel(port), stop=_until_drained(port))
    assert sorted(session.conn_of) == ["r1", "r2"] and session.controller.tracks["r1"].waypoint == 0
    assert session.rejected == 4
    refusals = [m for m in port.written if m["type"] == "refused"]
    assert refusals == [{"type": "refused", "reason": "wrong or missing shared secret"}]  # names no robot
    welcomes = [m for m in port.written if m["type"] == "welcome"]
    assert [m["robot"] for m in welcomes] == ["r1", "r2"] and all(tag_ok(m, b"s") for m in welcomes)
    assert not tag_ok({**welcomes[0], "robot": "r2"}, b"s") and not tag_ok(welcomes[0], b"t")


def test_serial_tagged_states_are_used_and_replays_dropped(plan):
    hellos = [_line({"type": "hello", "robot": n, "secret": "s", "state": None}) for n in ("r1", "r2", "r3")]
    good = seal(_state("r2", 1), b"s")
    port = FakePort(b"".join(hellos) + _line(good) + _line(good))  # the second one is a replay
    session = ControllerSession(plan, b"s", exclusive_names=False)
    run_controller_serial(session, SerialChannel(port), stop=_until_drained(port))
    assert session.started_at is not None and session.rejected == 1
    # Every message to a robot (commands once the mission started) carries a valid tag.
    to_robots = [m for m in port.written if "robot" in m]
    assert {m["type"] for m in to_robots} >= {"welcome", "step"} and all(tag_ok(m, b"s") for m in to_robots)


def test_serial_controller_survives_a_surrogate_secret_and_deep_nesting(plan):
    port = FakePort(b'{"type":"hello","robot":"r1","secret":"\\ud800"}\n' + b"[" * 5000 + b"\n")
    session = ControllerSession(plan, b"s", exclusive_names=False)
    run_controller_serial(session, SerialChannel(port), stop=_until_drained(port))  # no exception
    assert session.rejected == 2 and not session.conn_of
    assert [m["type"] for m in port.written] == ["refused", "error"] and all("robot" not in m for m in port.written)


def test_serial_robot_checks_tags_and_ignores_refusals_once_welcomed():
    welcome = {"type": "welcome", "robot": "r1", "time_scale": 1.0, "pose": {"waypoint": 0, "cell": [0, 0], "heading": 0, "position": 0.0}, "speed": 1.0}
    step = {"type": "step", "seq": 7, "robot": "r1", "target": 1, "distance": 1.0, "cell": [1, 0]}
    data = [
        _line(welcome),  # untagged: dropped
        _line(seal({**welcome, "time_scale": 2.0}, b"s")),
        _line(seal({"type": "refused", "robot": "r1", "reason": "bad state in hello"}, b"s")),  # for another process: ignored
        _line(seal(step, b"s")),
        _line(seal({**step, "target": 2}, b"s")),  # an old seq: dropped
        b"[" * 5000 + b"\n",  # malformed: ignored
    ]
    port = FakePort(b"".join(data))
    session = RobotSession("r1", b"s", FaultModel(), np.random.default_rng(0), shared_channel=True)
    run_robot_serial(session, SerialChannel(port), retry_every=100.0, give_up=100.0, stop=_until_drained(port))
    assert session.welcomed and session.time_scale == 2.0  # from the tagged welcome
    assert session.agent is not None and session.agent.action is not None and session.agent.action.target == 1
    hello, *answers = port.written
    assert hello["type"] == "hello" and "mac" not in hello
    assert answers and all(tag_ok(m, b"s") for m in answers) and [m["ack"] for m in answers] == [None, 7]


def test_hello_state_must_be_the_hellos_robot(plan):
    session = ControllerSession(plan, b"k")
    state = _state("r2", 1)
    outgoing, close = session.receive(1, _line({"type": "hello", "robot": "r1", "secret": "k", "state": state}), wall=0.0)
    [(_, answer)] = outgoing
    assert close and answer["type"] == "refused" and "state of robot 'r2' in the hello of 'r1'" in answer["reason"]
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
