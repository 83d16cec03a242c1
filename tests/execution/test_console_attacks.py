"""Attacks on the live operator console by strangers on the network (issue 26), on real processes.

A probe written from the docs found that idle connections to the console took all of the
controller's descriptors (the console stopped answering, robots hung, the controller exited
5), that a thousand event streams with one token slowed the pages and the mission, and that
a non-UTF-8 ``Authorization`` header or deeply nested JSON gave a 500 and a traceback per
request. Here each attack runs against ``attnplan controller --console`` or ``attnplan
simulate --console`` in a subprocess, while a legitimate operator and real robots go on.
Every test ends by itself; all traffic goes to 127.0.0.1.
"""

from __future__ import annotations

import os
import queue
import resource
import selectors
import socket
import subprocess
import threading
import time
from pathlib import Path
from urllib.parse import urlsplit

import pytest

from attnplan.execution.console import IDLE_TIMEOUT, MAX_CONNECTIONS, STREAMS_PER_OPERATOR
from attnplan.execution.links import parse_address
from attnplan.io import write_plan
from attnplan.planning.planner import solve

from helpers import Processes, console_operator, problem, wait_for

pytestmark = pytest.mark.slow  # real processes, sockets or a browser (pyproject.toml: markers)

SECRET = "correct horse battery staple"
CONTROLLER_FDS = 512  # the controller's descriptor limit: above the console's cap, below the flood


@pytest.fixture(scope="module", autouse=True)
def descriptors():
    """Room for the attacker's sockets in this process (the soft limit up to the hard one)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    wanted = 2048 if hard == resource.RLIM_INFINITY else min(hard, 2048)
    if soft != resource.RLIM_INFINITY and soft < wanted:
        resource.setrlimit(resource.RLIMIT_NOFILE, (wanted, hard))
    if resource.getrlimit(resource.RLIMIT_NOFILE)[0] < 1000:
        pytest.skip("this process may not open 1,000 descriptors")
    yield
    resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))


@pytest.fixture
def files(tmp_path):
    # Three robots and one operator: seven supervised stays, each waiting for a confirmation.
    team = solve(problem(1, (60, [(5, 12), (18, 26), (44, 50)]), (58, [(15, 24), (36, 40), (45, 52)]), (55, [(20, 30)])), "greedy")
    write_plan(team, tmp_path / "team.json")
    # One robot that waits at its segment until someone at the console confirms.
    write_plan(solve(problem(1, (10, [(2, 4)])), "greedy"), tmp_path / "one.json")
    (tmp_path / "secret").write_text(SECRET + "\n")
    return tmp_path


def read_line(process: subprocess.Popen, timeout: float = 30.0) -> str:
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: lines.put(process.stdout.readline()), daemon=True).start()
    try:
        return lines.get(timeout=timeout)
    except queue.Empty:
        raise AssertionError("the process did not say where it listens") from None


def simulation(processes: Processes, files: Path) -> tuple[subprocess.Popen, str]:
    """``simulate --console`` of the one-robot plan; its robot waits for the operator's click."""
    process = processes.start("simulate", str(files / "one.json"), "--console", "127.0.0.1:0", "--time-scale", "0.1",
                              "--confirm-timeout", "100000", "--linger", "0", "-q")
    assert read_line(process).startswith("operator console"), "no console"
    return process, read_line(process).split(": ", 1)[1].strip()


def finish(process: subprocess.Popen, url: str) -> tuple[str, str]:
    """The operator confirms at the console; the mission completes; (stdout, stderr)."""
    confirmed: list = []
    console_operator(url, confirmed)
    out, err = process.communicate(timeout=60)
    assert process.returncode == 0, out + err
    assert confirmed == [("r1", 0)]
    return out, err


def exchange(port: int, data: bytes, timeout: float = 10.0) -> bytes:
    """Send raw bytes, read until the server closes; the whole answer."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as conn:
        conn.sendall(data)
        answer = b""
        while chunk := conn.recv(65536):
            answer += chunk
    return answer


def status(answer: bytes) -> int:
    return int(answer.split(b" ", 2)[1])


def get(port: int, target: str, *headers: bytes) -> bytes:
    return exchange(port, b"GET " + target.encode() + b" HTTP/1.1\r\nHost: 127.0.0.1\r\n" + b"".join(h + b"\r\n" for h in headers)
                    + b"Connection: close\r\n\r\n")


def post(port: int, target: str, body: bytes, content_type: bytes = b"application/json") -> bytes:
    return exchange(port, b"POST " + target.encode() + b" HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: " + content_type
                    + b"\r\nContent-Length: " + str(len(body)).encode() + b"\r\nConnection: close\r\n\r\n" + body)


def assert_quiet(err: str) -> None:
    """Nothing the network sent left a traceback (or aiohttp's per-request error) in the log."""
    assert "Traceback" not in err and "Error handling request" not in err, err[-3000:]


class Descriptors:
    """The most descriptors ``pid`` had open at once, sampled from /proc in a thread."""

    def __init__(self, pid: int) -> None:
        self.path, self.most = Path(f"/proc/{pid}/fd"), 0
        self.stopping = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def now(self) -> int:
        try:
            return len(os.listdir(self.path))
        except OSError:  # the process has ended
            return 0

    def _run(self) -> None:
        while not self.stopping.wait(0.02):
            self.most = max(self.most, self.now())

    def stop(self) -> int:
        self.stopping.set()
        self.thread.join(5)
        return self.most


class Flood:
    """``count`` idle connections to ``port``, each reopened when the server closes it."""

    def __init__(self, port: int, count: int, rate: float = 200.0) -> None:
        self.port, self.count, self.rate = port, count, rate
        self.selector = selectors.DefaultSelector()
        self.opened = self.closed_by_server = 0
        self.stopping = threading.Event()
        self.filled = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _open(self) -> None:
        # Non-blocking: a connection the server's queue drops waits for the kernel's retry
        # alongside the others, not in front of them.
        conn = socket.socket()
        conn.setblocking(False)
        conn.connect_ex(("127.0.0.1", self.port))
        self.selector.register(conn, selectors.EVENT_READ)  # readable: closed by the server, or refused
        self.opened += 1

    def _run(self) -> None:
        for _ in range(self.count):
            self._open()
        self.filled.set()
        owed, credit, tick = 0, 0.0, time.monotonic()
        while not self.stopping.is_set():
            closed = 0
            for key, _ in self.selector.select(0.05):
                try:
                    if key.fileobj.recv(4096):
                        continue
                except BlockingIOError:
                    continue
                except OSError:
                    pass
                self.selector.unregister(key.fileobj)
                key.fileobj.close()
                closed += 1
            self.closed_by_server += closed
            # The attacker keeps the pressure on, reopening up to `rate` a second (without a
            # limit it would be a flood of new connections: another attack, costly to the test).
            owed += closed
            credit = min(credit + (time.monotonic() - tick) * self.rate, self.rate)
            tick = time.monotonic()
            while owed and credit >= 1:
                self._open()
                owed, credit = owed - 1, credit - 1

    def __enter__(self) -> Flood:
        self.thread.start()
        assert self.filled.wait(60), "the flood could not open its connections"
        return self

    def __exit__(self, *exc) -> None:
        self.stopping.set()
        self.thread.join(10)
        for key in list(self.selector.get_map().values()):
            key.fileobj.close()
        self.selector.close()


def test_a_flood_of_idle_connections_leaves_the_controller_its_descriptors(processes, files):
    """600 idle connections, reopened whenever closed, against a controller limited to 512
    descriptors: the console holds at most its cap, so the robots connect, the operator's page
    loads and confirms, and the mission completes."""
    assert MAX_CONNECTIONS + 100 < CONTROLLER_FDS < 600
    ctl = processes.start(
        "controller", str(files / "team.json"), "--listen", "127.0.0.1:0", "--secret-file", str(files / "secret"),
        "--time-scale", "0.04", "--connect-timeout", "40", "--stall-timeout", "100000", "--console", "127.0.0.1:0",
        descriptors=CONTROLLER_FDS,
    )
    lines = [read_line(ctl) for _ in range(3)]
    assert lines[0].startswith("operator console"), lines
    url = lines[1].split(": ", 1)[1].strip()
    port = parse_address(lines[2].split()[2].rstrip(";"))[1]
    console_port = urlsplit(url).port
    if not Path(f"/proc/{ctl.pid}/fd").is_dir():
        pytest.skip("no /proc to count the controller's descriptors")
    watch = Descriptors(ctl.pid)
    time.sleep(0.1)
    before = watch.now()
    with Flood(console_port, 600) as flood:
        # The console full of the attacker's connections before the operator's page loads.
        assert wait_for(lambda: watch.now() >= before + MAX_CONNECTIONS, 30), watch.now()
        page = exchange(console_port, f"GET {urlsplit(url).path}?{urlsplit(url).query} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n".encode())
        assert status(page) == 200 and b'id="confirm"' in page
        confirmed: list = []
        console_operator(url, confirmed)
        robots = [processes.start("robot", name, "--connect", f"127.0.0.1:{port}", "--state-file", str(files / f"{name}.json"), "-q",
                                  env={"ATTNPLAN_SECRET": SECRET}) for name in ("r1", "r2", "r3")]
        out, err = ctl.communicate(timeout=90)
    most = watch.stop()
    assert ctl.returncode == 0, out + err
    assert "3/3 robots at their goal" in out
    assert sorted(confirmed) == [("r1", 0), ("r1", 1), ("r1", 2), ("r2", 0), ("r2", 1), ("r2", 2), ("r3", 0)]
    for process in robots:
        assert process.wait(timeout=20) == 0
    # The console closed what it could not hold, and never held more than its cap; the
    # rest of the controller (robots, pipes, the loop) kept what it needed besides.
    print(f"\ncontroller descriptors: {before} before the flood, at most {most} during it; "
          f"{flood.opened} connections opened by the attacker, {flood.closed_by_server} closed by the console")
    assert flood.closed_by_server >= 600 - MAX_CONNECTIONS
    assert most <= before + MAX_CONNECTIONS + 3 + 4  # + 3 robots + an operator's stream, page and confirmation
    assert_quiet(err)


def test_idle_and_slow_connections_are_closed_within_the_idle_timeout(processes, files):
    """Silent sockets, half a request line, a header a byte at a time (slowloris), and kept-alive
    connections after a complete request: all closed by the server within the idle timeout."""
    sim, url = simulation(processes, files)
    port, target = urlsplit(url).port, f"{urlsplit(url).path}?{urlsplit(url).query}"
    kinds = {"silent": b"", "half a request line": b"GET /op/", "slowloris": b"GET / HTTP/1.1\r\nX-a: ",
             "kept alive": f"GET {target} HTTP/1.1\r\nHost: x\r\n\r\n".encode()}
    sockets = []
    started = time.monotonic()
    for kind, data in kinds.items():
        for _ in range(10):
            conn = socket.create_connection(("127.0.0.1", port), timeout=5)
            conn.sendall(data)
            conn.setblocking(False)
            sockets.append((kind, conn))
    closed: dict = {}
    drip = time.monotonic()
    while len(closed) < len(sockets) and time.monotonic() - started < IDLE_TIMEOUT + 10:
        time.sleep(0.05)
        for kind, conn in sockets:
            if conn in closed:
                continue
            try:
                if kind == "slowloris" and time.monotonic() - drip > 0.5:
                    conn.send(b"a")  # a byte of header every half second: never a complete request
                data = conn.recv(65536)
            except BlockingIOError:
                continue
            except OSError:
                data = b""
            if not data:
                closed[conn] = (kind, time.monotonic() - started)
        if time.monotonic() - drip > 0.5:
            drip = time.monotonic()
    for _, conn in sockets:
        conn.close()
    assert len(closed) == len(sockets), f"still open after {IDLE_TIMEOUT + 10:g} s: {len(sockets) - len(closed)}"
    latest = max(t for _, t in closed.values())
    # Within the timeout and the sweep's second (plus slack for a loaded machine), not at once.
    assert min(t for _, t in closed.values()) >= IDLE_TIMEOUT - 1.0 and latest <= IDLE_TIMEOUT + 2.5, sorted(closed.values())
    _, err = finish(sim, url)
    assert_quiet(err)


def read_stream(conn: socket.socket, timeout: float) -> tuple[bytes, bool]:
    """What an event stream sent within ``timeout`` seconds, and whether the server closed it."""
    conn.settimeout(timeout)
    data = b""
    end = time.monotonic() + timeout
    try:
        while time.monotonic() < end:
            chunk = conn.recv(65536)
            if not chunk:
                return data, True
            data += chunk
    except socket.timeout:
        pass
    return data, False


def test_twenty_event_streams_with_one_token(processes, files):
    """At most STREAMS_PER_OPERATOR streams per operator stay open (the newest); the older ones
    are told they were replaced and closed, and the page still answers."""
    sim, url = simulation(processes, files)
    port, path, query = urlsplit(url).port, urlsplit(url).path, urlsplit(url).query
    streams = []
    for _ in range(20):
        conn = socket.create_connection(("127.0.0.1", port), timeout=5)
        conn.sendall(f"GET {path}/events?{query} HTTP/1.1\r\nHost: x\r\nAccept: text/event-stream\r\n\r\n".encode())
        head = b""
        while b"\r\n\r\n" not in head:  # each one open before the next: the order is known
            head += conn.recv(4096)
        assert head.startswith(b"HTTP/1.1 200"), head
        streams.append((conn, head))
    try:
        ended = [read_stream(conn, 5.0) for conn, _ in streams[:-STREAMS_PER_OPERATOR]]
        alive = [read_stream(conn, 0.5) for conn, _ in streams[-STREAMS_PER_OPERATOR:]]
        assert all(closed and b"event: replaced" in head + data for (_, head), (data, closed) in zip(streams, ended))
        assert not any(closed for _, closed in alive)
        assert all(b"data: {" in head + data for (_, head), (data, _) in zip(streams[-STREAMS_PER_OPERATOR:], alive))
        assert status(get(port, f"{path}?{query}")) == 200
    finally:
        for conn, _ in streams:
            conn.close()
    _, err = finish(sim, url)
    assert_quiet(err)


def test_malformed_headers_and_bodies_get_400_and_no_traceback(processes, files):
    sim, url = simulation(processes, files)
    port, path = urlsplit(url).port, urlsplit(url).path
    token = urlsplit(url).query.split("=", 1)[1]
    confirm = f"{path}/confirm?token={token}"
    assert status(get(port, path, b"Authorization: Bearer \xff\xfe\x80")) == 400  # not UTF-8
    assert status(get(port, path, b"Authorization: Bearer " + token.encode() + b"\xc3\xa9")) == 400  # UTF-8, not ASCII
    assert status(get(port, path, b"Authorization: Bearer")) == 400
    assert status(get(port, path, b"Authorization: Bearer a b")) == 400
    assert status(get(port, path, b"Authorization: Bearer " + token.encode(), b"Authorization: Bearer " + token.encode())) == 400
    assert status(get(port, path, b"Authorization: Bearer " + token.encode())) == 200
    assert status(get(port, path, b"Authorization: Basic " + token.encode())) == 401  # another scheme: no token given
    deep = post(port, confirm, b"[" * 2000 + b"]" * 2000)
    assert status(deep) == 400 and b"nested" in deep
    assert status(post(port, confirm, b'{"robot": [[[[[["r1"]]]]]], "segment": 0}')) == 400
    assert status(post(port, confirm, b'{"robot": "r1\xff", "segment": 0}')) == 400  # not UTF-8
    assert status(post(port, confirm, b'{"robot": "r1", "segment": ' + b"9" * 5000 + b"}")) == 413  # over 4,096 bytes
    assert status(post(port, confirm, b" " * 100_000)) == 413
    assert status(exchange(port, b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03" + bytes(range(256)) + b"\r\n\r\n")) == 400  # TLS
    assert status(exchange(port, b"GET /op/\xff\xfe HTTP/1.1\r\nHost: x\r\n\r\n")) == 400
    assert status(exchange(port, b"GET / HTTP/1.1\r\n" + b"".join(b"X-%d: y\r\n" % i for i in range(500)) + b"\r\n")) == 400
    assert status(exchange(port, f"POST {confirm} HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                                 "Transfer-Encoding: chunked\r\n\r\nzz\r\n".encode())) == 400
    for _ in range(50):  # many times over: still one answer each, still no log
        assert status(get(port, path, b"Authorization: Bearer \xff")) == 400
        assert status(post(port, confirm, b"{" * 1000)) == 400
    _, err = finish(sim, url)
    assert_quiet(err)
    assert err.strip() == "", err[-3000:]
