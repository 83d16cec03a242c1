"""A stranger on the network cannot steer the AGVs through ``attnplan broker``.

Each attack of issue 26 against the embedded broker, on real processes: bogus credentials,
an AGV's credentials speaking for another AGV or giving orders, retained messages left to
poison later missions, a 50 MB publish; and a mission that completes with an authenticated
master and AGVs while an attacker with an AGV's credentials forges messages throughout. The
same password file and ACL on Mosquitto, when it is installed, where retained messages that
Mosquitto keeps must neither cancel an AGV's order nor start a mission (the clients ignore
them). Attackers are plain
paho-mqtt clients or raw sockets. Every "never arrives" is proved after a message that is
allowed has arrived, so that no test passes because nothing arrived at all.
"""

from __future__ import annotations

import io
import json
import os
import queue
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import paho.mqtt.client as mqtt  # a dependency of aiomqtt: installed with attnplan, never a skip
import pytest

from attnplan.cli import main
from attnplan.execution.vda5050.mqtt import _admissible
from attnplan.execution.vda5050.security import builtin_acl_text, hash_password, load_password_file, parse_acl, verify_password
from attnplan.io import write_plan
from attnplan.planning.planner import solve

from helpers import problem

pytestmark = pytest.mark.slow  # real processes, sockets or a browser (pyproject.toml: markers)


ROOT = Path(__file__).resolve().parents[3]
PREFIX = "uagv/v2/attnplan"
USERS = ("master", "r1", "r2", "r3")


def password(name: str) -> str:
    return f"pw-of-{name}"


def password_file(folder: Path, names=USERS) -> Path:
    """A Mosquitto password file ($7$, few iterations: the tests hash often)."""
    path = folder / "passwd"
    path.write_text("".join(f"{n}:{hash_password(password(n), iterations=1000)}\n" for n in names))
    return path


def credentials(folder: Path, name: str) -> list[str]:
    """The controller's or robot's options to log in as ``name``."""
    secret = folder / f"{name}.secret"
    secret.write_text(password(name) + "\n")
    return ["--mqtt-username", name, "--mqtt-password-file", str(secret)]


class Process:
    """An ``attnplan`` subprocess, its output read in a thread."""

    def __init__(self, *args: str) -> None:
        self.process = subprocess.Popen([sys.executable, "-m", "attnplan", *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                        text=True, cwd=ROOT)
        self.lines: list[str] = []
        self.fresh: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self.lines.append(line)
            self.fresh.put(line)

    def wait_line(self, start: str, timeout: float = 30.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.fresh.get(timeout=0.2)
            except queue.Empty:
                assert self.process.poll() is None, self.output()
                continue
            if line.startswith(start):
                return line
        raise AssertionError(f"no line {start!r}: {self.output()}")

    def output(self) -> str:
        return "".join(self.lines)

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
        self.process.wait(timeout=10)


@pytest.fixture
def processes():
    started: list[Process] = []

    def start(*args: str) -> Process:
        started.append(Process(*args))
        return started[-1]

    yield start
    for process in started:
        process.kill()


@pytest.fixture
def broker(processes, tmp_path):
    """An ``attnplan broker`` with the built-in ACL and a password file of master, r1..r3;
    returns (process, port)."""

    def start(*extra: str) -> tuple[Process, int]:
        process = processes("broker", "--listen", "127.0.0.1:0", "--password-file", str(password_file(tmp_path)), *extra)
        return process, int(process.wait_line("broker listening on").split(":")[-1])

    return start


class Client:
    """A paho-mqtt client that keeps what it receives (topic, payload, retain)."""

    def __init__(self, port: int, username: str | None = None, secret: str | None = None, *, will: tuple[str, bytes, bool] | None = None,
                 client_id: str | None = None, tls: dict[str, str] | None = None, clean: bool = True) -> None:
        self.received: queue.Queue = queue.Queue()
        self.connected: queue.Queue = queue.Queue()
        self.subscribed: queue.Queue = queue.Queue()
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id or f"test-{username}-{os.getpid()}-{id(self)}",
                                  protocol=mqtt.MQTTv311, clean_session=clean)
        if username is not None:
            self.client.username_pw_set(username, password(username) if secret is None else secret)
        if will is not None:
            self.client.will_set(will[0], will[1], qos=1, retain=will[2])
        self.client.on_connect = lambda c, u, flags, reason, props: self.connected.put(reason)
        self.client.on_message = lambda c, u, m: self.received.put((m.topic, m.payload, m.retain))
        self.client.on_subscribe = lambda c, u, mid, codes, props: self.subscribed.put([code.value for code in codes])
        if tls is not None:
            self.client.tls_set(**tls)
        self.client.on_disconnect = lambda *args: self.connected.put(None)
        try:
            self.client.connect("127.0.0.1", port)
        except OSError:  # a TLS handshake refused
            self.accepted = False
            return
        self.client.loop_start()
        reason = self.connected.get(timeout=10)
        self.accepted = reason is not None and not reason.is_failure

    def subscribe(self, topic: str) -> list[int]:
        self.client.subscribe(topic, 1)
        return self.subscribed.get(timeout=10)

    def publish(self, topic: str, body: Any, retain: bool = False) -> None:
        payload = body if isinstance(body, bytes) else json.dumps(body).encode()
        self.client.publish(topic, payload, qos=1, retain=retain).wait_for_publish(10)

    def until(self, topic: str, timeout: float = 10.0) -> list[tuple[str, bytes, bool]]:
        """Every message received until one on ``topic`` (which is the last)."""
        seen, deadline = [], time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                seen.append(self.received.get(timeout=0.1))
            except queue.Empty:
                continue
            if seen[-1][0] == topic:
                return seen
        raise AssertionError(f"nothing on {topic}; got {seen}")

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


def state(serial: str, **fields: Any) -> dict[str, Any]:
    return {"headerId": 1, "timestamp": "2026-12-22T00:00:00.000Z", "version": "2.1.0", "manufacturer": "attnplan", "serialNumber": serial,
            "orderId": "", "orderUpdateId": 0, "lastNodeId": "", "lastNodeSequenceId": 0, "nodeStates": [], "edgeStates": [], "driving": False,
            "paused": False, "actionStates": [], "batteryState": {"batteryCharge": 80.0, "charging": False}, "operatingMode": "AUTOMATIC",
            "errors": [], "safetyState": {"eStop": "NONE", "fieldViolation": False}, **fields}


CANCEL = {"headerId": 1, "timestamp": "2026-12-22T00:00:00.000Z", "version": "2.1.0", "manufacturer": "attnplan", "serialNumber": "r1",
          "actions": [{"actionType": "cancelOrder", "actionId": "x", "blockingType": "NONE"}]}


# -- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize("setup, args, wanted", [
    (None, [], "attnplan broker needs --password-file F"),
    (None, ["--password-file", "/nonexistent/passwd"], "/nonexistent/passwd: no such password file"),
    ({"passwd": "master:$7$1000$c2FsdA==$AAAA\n"}, ["--password-file", "passwd"], "passwd:1: user 'master': malformed hash"),
    ({"passwd": "# users\n\nr1\n"}, ["--password-file", "passwd"], "passwd:3: not a 'username:hash' line"),
    ({"passwd": "r1:plaintext\n"}, ["--password-file", "passwd"], "passwd:1: user 'r1': not a $7$ or $6$ hash"),
    ({"passwd": "# nobody yet\n"}, ["--password-file", "passwd"], "passwd: no users"),
    ({"passwd": "GOOD", "acl": "user master\ntopic write uagv/#/order\n"}, ["--password-file", "passwd", "--acl-file", "acl"],
     "acl:2: '#' must be a whole last level"),
    ({"passwd": "GOOD", "acl": "user master\nallow uagv/#\n"}, ["--password-file", "passwd", "--acl-file", "acl"],
     "acl:2: 'allow' is not an ACL line"),
    ({"passwd": "GOOD"}, ["--password-file", "passwd", "--acl-file", "missing.acl"], "missing.acl: no such ACL file"),
    ({"passwd": "GOOD"}, ["--password-file", "passwd", "--allow-anonymous"], "--allow-anonymous is the open broker"),
    ({"passwd": "GOOD"}, ["--password-file", "passwd", "--tls-cert", "cert.pem"], "--tls-cert and --tls-key go together"),
    ({"passwd": "GOOD", "junk.pem": "junk"}, ["--password-file", "passwd", "--tls-cert", "junk.pem", "--tls-key", "junk.pem"],
     "junk.pem, junk.pem: not a PEM certificate and its key"),
    ({"passwd": "GOOD"}, ["--password-file", "passwd", "--listen", "TAKEN"], "address already in use"),
    ({"passwd": "GOOD"}, ["--password-file", "passwd", "--interface-name", "a/b"], "cannot be a VDA 5050 topic level"),
    (None, ["--add-user", "r1"], "--add-user NAME needs --password-file F"),
])
def test_bad_broker_options_are_one_line_errors(tmp_path, monkeypatch, capsys, setup, args, wanted):
    monkeypatch.chdir(tmp_path)
    for name, text in (setup or {}).items():
        (tmp_path / name).write_text(f"master:{hash_password('x', iterations=1000)}\n" if text == "GOOD" else text)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        address = "127.0.0.1:{}".format(taken.getsockname()[1])
        assert main(["broker", "--listen", "127.0.0.1:0", *[address if a == "TAKEN" else a for a in args]]) == 2
    err = capsys.readouterr().err
    assert wanted in err and err.count("\n") == 1, err


def test_add_user_writes_mosquitto_hashes_from_stdin_never_argv(tmp_path, monkeypatch, capsys):
    passwd = tmp_path / "passwd"
    monkeypatch.delenv("ATTNPLAN_MQTT_PASSWORD", raising=False)
    for name, secret in (("master", "one"), ("r1", "two"), ("master", "three")):
        monkeypatch.setattr(sys, "stdin", io.StringIO(secret + "\n"))
        assert main(["broker", "--add-user", name, "--password-file", str(passwd)]) == 0
    assert "changed the password of user master" in capsys.readouterr().out
    users = load_password_file(passwd)
    assert sorted(users) == ["master", "r1"] and users["r1"].startswith("$7$100000$")
    assert verify_password("three", users["master"]) and not verify_password("one", users["master"]) and verify_password("two", users["r1"])
    assert passwd.stat().st_mode & 0o077 == 0  # nobody else reads the hashes


def test_the_documented_acl_is_the_built_in_one():
    assert builtin_acl_text() in (ROOT / "docs" / "vda5050.md").read_text()
    acl = parse_acl(builtin_acl_text(), "built-in")
    assert acl.allowed("master", "m", f"{PREFIX}/r1/order", "write") and not acl.allowed("r1", "c", f"{PREFIX}/r1/order", "write")
    assert acl.allowed("r1", "c", f"{PREFIX}/r1/state", "write") and not acl.allowed("r1", "c", f"{PREFIX}/r2/state", "write")
    assert not acl.allowed("r+", "c", f"{PREFIX}/r1/state", "write") and not acl.allowed(None, "c", f"{PREFIX}/r1/state", "write")
    assert acl.may_subscribe("master", "m", f"{PREFIX}/+/state") and not acl.may_subscribe("r1", "c", "#")
    assert acl.may_subscribe("r1", "c", f"{PREFIX}/r1/order") and not acl.may_subscribe("r1", "c", f"{PREFIX}/+/order")


def test_clients_drop_oversized_and_retained_messages_before_parsing():
    class Message:
        def __init__(self, topic: str, payload: bytes, retain: bool = False) -> None:
            self.topic, self.payload, self.retain = topic, payload, retain

    assert _admissible(Message(f"{PREFIX}/r1/order", b"{}"), 1024)
    assert not _admissible(Message(f"{PREFIX}/r1/order", b" " * 1025), 1024)
    # a retained cancelOrder or state left on a broker that cannot refuse it (Mosquitto)
    assert not _admissible(Message(f"{PREFIX}/r1/instantActions", json.dumps(CANCEL).encode(), retain=True), 1024)
    assert not _admissible(Message(f"{PREFIX}/r1/state", b"{}", retain=True), 1024)
    assert _admissible(Message(f"{PREFIX}/r1/connection", b"{}", retain=True), 1024)


# -- the attacks, on a broker process -----------------------------------------------------------


def test_bogus_credentials_are_refused(broker):
    _, port = broker()
    refused = [Client(port, "master", "wrong"), Client(port, "mallory", "anything"), Client(port), Client(port, "r1", "")]
    assert [c.accepted for c in refused] == [False] * 4
    good = Client(port, "r1")
    assert good.accepted
    # a will an AGV may not publish (another AGV's connection, or retained on its own state) refuses the connection
    assert not Client(port, "r2", will=(f"{PREFIX}/r1/connection", b'{"connectionState": "CONNECTIONBROKEN"}', True)).accepted
    assert not Client(port, "r2", will=(f"{PREFIX}/r2/state", b"{}", True)).accepted
    assert Client(port, "r2", will=(f"{PREFIX}/r2/connection", b'{"connectionState": "CONNECTIONBROKEN"}', True)).accepted
    good.close()


def test_the_open_broker_says_so_and_still_refuses_retained_orders(processes):
    process = processes("broker", "--listen", "127.0.0.1:0", "--allow-anonymous")
    port = int(process.wait_line("broker listening on").split(":")[-1])
    assert "--allow-anonymous: no authentication and no ACL" in process.output()
    anyone, later = Client(port), Client(port)
    assert anyone.accepted
    anyone.publish(f"{PREFIX}/r1/instantActions", CANCEL, retain=True)
    anyone.publish(f"{PREFIX}/r1/connection", {"connectionState": "ONLINE"}, retain=True)
    time.sleep(0.2)
    assert later.subscribe(f"{PREFIX}/#") == [1]
    time.sleep(0.3)
    anyone.publish(f"{PREFIX}/r1/order", {"orderId": "live"})
    assert [(t.rsplit("/", 1)[1], r) for t, _, r in later.until(f"{PREFIX}/r1/order")] == [("connection", True), ("order", False)]
    anyone.close()
    later.close()


def test_a_refused_login_is_a_one_line_error_at_once(broker, processes, plan_file, tmp_path):
    _, port = broker()
    (tmp_path / "wrong").write_text("not-the-password\n")
    ctl = processes("controller", str(plan_file), "--mqtt", f"127.0.0.1:{port}", "--mqtt-username", "master", "--mqtt-password-file",
                    str(tmp_path / "wrong"), "--connect-timeout", "60", "-q")
    robot = processes("robot", "r1", "--mqtt", f"127.0.0.1:{port}")
    assert ctl.process.wait(timeout=30) == 5 and robot.process.wait(timeout=30) == 5
    assert "refused the login (user 'master')" in ctl.output() and ctl.output().count("\n") == 1, ctl.output()
    assert "AGV r1: MQTT broker at mqtt://127.0.0.1" in robot.output() and "refused the login (no username)" in robot.output()


def test_only_a_refused_connack_is_a_refused_login():
    """paho's own error codes 4 and 5 ("no connection", "connection refused": a broker being
    restarted) are no refused login: the AGV must retry, not exit."""
    from aiomqtt.exceptions import MqttCodeError, MqttConnectError

    from attnplan.errors import ExecutionError
    from attnplan.execution.vda5050.mqtt import BrokerLink, _check_login

    link = BrokerLink("127.0.0.1", 1883, username="r1")
    for code in (4, 5, 7):
        _check_login(MqttCodeError(code, "Unexpected disconnection"), link, "AGV r1")
    for code in (4, 5):
        with pytest.raises(ExecutionError, match="refused the login .user 'r1'."):
            _check_login(MqttConnectError(code), link, "AGV r1")


def test_nobody_can_take_over_an_agvs_session_by_its_client_id(broker):
    """amqtt cleared a session (its subscriptions) or rewrote it (username, will) when a client
    with its id connected, before checking that client's credentials: a stranger could cut an
    AGV off its orders. Refused credentials, and another user's, now touch nothing."""
    _, port = broker()
    master, r1 = Client(port, "master"), Client(port, "r1", client_id="attnplan-r1")
    assert r1.subscribe(f"{PREFIX}/r1/order") == [1]
    for clean in (True, False):
        assert not Client(port, "mallory", "x", client_id="attnplan-r1", clean=clean).accepted
        assert not Client(port, "r1", "wrong", client_id="attnplan-r1", clean=clean).accepted
        assert not Client(port, "r2", client_id="attnplan-r1", clean=clean).accepted
    time.sleep(0.2)
    master.publish(f"{PREFIX}/r1/order", {"orderId": "still-heard"})
    assert [json.loads(p)["orderId"] for _, p, _ in r1.until(f"{PREFIX}/r1/order")] == ["still-heard"]
    r1.publish(f"{PREFIX}/r1/state", state("r1"))  # and its username is still its own
    assert master.subscribe(f"{PREFIX}/+/state") == [1]
    r1.publish(f"{PREFIX}/r1/state", state("r1"))
    assert [t for t, _, _ in master.until(f"{PREFIX}/r1/state")] == [f"{PREFIX}/r1/state"]
    master.close()
    r1.close()


def test_an_agv_cannot_speak_for_another_agv_nor_give_orders(broker):
    _, port = broker()
    master, r1, r2 = Client(port, "master"), Client(port, "r1"), Client(port, "r2")
    assert master.subscribe(f"{PREFIX}/#") == [1]
    assert r1.subscribe(f"{PREFIX}/r1/order") == [1] and r1.subscribe(f"{PREFIX}/r1/instantActions") == [1]
    assert r2.subscribe("#") == [128] and r2.subscribe(f"{PREFIX}/r1/order") == [128] and r2.subscribe(f"{PREFIX}/+/state") == [128]
    for topic, body in ((f"{PREFIX}/r1/state", state("r1", lastNodeId="r1-w40")), (f"{PREFIX}/r1/connection", {"connectionState": "ONLINE"}),
                        (f"{PREFIX}/r1/order", {"orderId": "forged"}), (f"{PREFIX}/r1/instantActions", CANCEL),
                        (f"{PREFIX}/r2/instantActions", {"actions": [{"actionType": "startPause"}]}), (f"{PREFIX}/r2/order", {}),
                        ("elsewhere/r1", {})):
        r2.publish(topic, body)
    r2.publish(f"{PREFIX}/r2/state", state("r2"))  # allowed: it arrives, after all the forgeries were handled
    assert [(t, json.loads(p)["serialNumber"]) for t, p, _ in master.until(f"{PREFIX}/r2/state")] == [(f"{PREFIX}/r2/state", "r2")]
    # the master may give orders; r1 hears only its own
    master.publish(f"{PREFIX}/r2/order", {"orderId": "to-r2"})
    master.publish(f"{PREFIX}/r1/order", {"orderId": "real"})
    assert [json.loads(p)["orderId"] for _, p, _ in r1.until(f"{PREFIX}/r1/order")] == ["real"]
    assert r1.received.empty()
    for client in (master, r1, r2):
        client.close()


def test_an_acl_file_replaces_the_built_in_acl(broker, tmp_path):
    """Mosquitto's acl_file: here r1 may also write r2's state, and nobody a visualization
    (a deny wins over the built-in grant)."""
    acl = tmp_path / "acl"
    acl.write_text(builtin_acl_text() + f"pattern deny uagv/v2/+/%u/visualization\nuser r1\ntopic write {PREFIX}/r2/state\n")
    _, port = broker("--acl-file", str(acl))
    master, r1 = Client(port, "master"), Client(port, "r1")
    assert master.subscribe(f"{PREFIX}/#") == [1]
    for kind in ("r2/state", "r3/state", "r1/visualization", "r1/factsheet"):
        r1.publish(f"{PREFIX}/{kind}", state("r1"))
    assert [t for t, _, _ in master.until(f"{PREFIX}/r1/factsheet")] == [f"{PREFIX}/r2/state", f"{PREFIX}/r1/factsheet"]
    master.close()
    r1.close()


def test_retained_orders_actions_and_states_are_refused(broker):
    """A retained cancelOrder made r1 exit 5 on every later start, and retained forged states
    started a mission with no AGV running: nothing of the kind is kept now."""
    _, port = broker()
    master, r1 = Client(port, "master"), Client(port, "r1")
    master.publish(f"{PREFIX}/r1/instantActions", CANCEL, retain=True)
    master.publish(f"{PREFIX}/r1/order", {"orderId": "stale"}, retain=True)
    r1.publish(f"{PREFIX}/r1/state", state("r1"), retain=True)
    r1.publish(f"{PREFIX}/r1/visualization", {}, retain=True)
    r1.publish(f"{PREFIX}/r1/connection", {"connectionState": "ONLINE"}, retain=True)  # VDA 5050 retains it
    r1.publish(f"{PREFIX}/r1/factsheet", {"typeSpecification": {}}, retain=True)
    master.close()
    r1.close()
    time.sleep(0.2)
    later, agv = Client(port, "master"), Client(port, "r1")
    assert later.subscribe(f"{PREFIX}/#") == [1]
    time.sleep(0.3)  # the retained ones come with the subscription; then a live state
    agv.publish(f"{PREFIX}/r1/state", state("r1"))
    kept = later.until(f"{PREFIX}/r1/state")
    assert sorted((t.rsplit("/", 1)[1], retain) for t, _, retain in kept) == [("connection", True), ("factsheet", True), ("state", False)]
    assert agv.subscribe(f"{PREFIX}/r1/instantActions") == [1] and agv.subscribe(f"{PREFIX}/r1/order") == [1]
    later.publish(f"{PREFIX}/r1/order", {"orderId": "fresh"})
    assert [json.loads(p)["orderId"] for _, p, _ in agv.until(f"{PREFIX}/r1/order")] == ["fresh"]
    later.close()
    agv.close()


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def mqtt_string(text: str) -> bytes:
    return struct.pack("!H", len(text)) + text.encode()


def remaining_length(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n % 128, n // 128
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc to measure memory")
def test_a_50_mb_publish_is_refused_and_the_broker_stays_small(broker):
    process, port = broker()
    master = Client(port, "master")
    assert master.subscribe(f"{PREFIX}/#") == [1]
    before = rss_kib(process.process.pid)
    with socket.create_connection(("127.0.0.1", port), timeout=10) as attacker:
        body = mqtt_string("MQTT") + bytes([4, 0xC2]) + struct.pack("!H", 30) + mqtt_string("big") + mqtt_string("r1") + mqtt_string(password("r1"))
        attacker.sendall(b"\x10" + remaining_length(len(body)) + body)
        assert attacker.recv(4) == b"\x20\x02\x00\x00"  # CONNACK accepted
        topic = mqtt_string(f"{PREFIX}/r1/state")
        size = 50 * 1024 * 1024
        attacker.sendall(b"\x30" + remaining_length(len(topic) + size) + topic)
        chunk, sent = b"x" * (1 << 20), 0
        with pytest.raises(OSError):  # the broker closes the connection instead of reading it
            while sent < size:
                attacker.sendall(chunk)
                sent += len(chunk)
            attacker.recv(1)
            raise ConnectionResetError("closed")
    assert sent < size
    after = rss_kib(process.process.pid)
    assert after - before < 10 * 1024, (before, after)
    r1 = Client(port, "r1")  # the broker still serves, and the master never saw the big one
    r1.publish(f"{PREFIX}/r1/state", state("r1"))
    assert [t for t, _, _ in master.until(f"{PREFIX}/r1/state")] == [f"{PREFIX}/r1/state"]
    assert "a packet of 52428800 bytes (limit 1048576)" in process.output() or "closed the connection" in process.output()
    r1.close()
    master.close()


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory):
    plan = solve(problem(1, (60, [(5, 12), (18, 26), (44, 50)]), (58, [(15, 24), (36, 40), (45, 52)]), (55, [(20, 30)])), "greedy")
    path = tmp_path_factory.mktemp("vda-security") / "plan.json"
    write_plan(plan, path)
    return path


def test_a_mission_completes_with_authenticated_agvs_while_an_agv_forges(broker, processes, plan_file, tmp_path):
    """Master and AGVs log in; an attacker with r3's credentials forges r1's states, orders,
    pauses and cancels all along: the broker drops them, the mission ends clean."""
    _, port = broker()
    mqtt_at = ("--mqtt", f"127.0.0.1:{port}")
    robots = [processes("robot", name, *mqtt_at, *credentials(tmp_path, name), "--linger", "1") for name in ("r1", "r2", "r3")]
    ctl = processes("controller", str(plan_file), *mqtt_at, *credentials(tmp_path, "master"), "--time-scale", "0.03", "--connect-timeout", "40",
                    "--stall-timeout", "100000")
    attacker = Client(port, "r3", client_id="r3-attacker")
    assert attacker.accepted
    stop = threading.Event()

    def forge() -> None:
        k = 0
        while not stop.is_set():
            k += 1
            for topic, body in ((f"{PREFIX}/r1/state", state("r1", headerId=10**6 + k, lastNodeId="r1-w59")),
                                (f"{PREFIX}/r1/instantActions", CANCEL), (f"{PREFIX}/r2/instantActions", {**CANCEL, "serialNumber": "r2"})):
                attacker.client.publish(topic, json.dumps(body), qos=0, retain=k % 2 == 0)
            time.sleep(0.05)

    thread = threading.Thread(target=forge, daemon=True)
    thread.start()
    try:
        assert ctl.process.wait(timeout=90) == 0, ctl.output()
    finally:
        stop.set()
        thread.join(timeout=5)
        attacker.close()
    out = ctl.output()
    assert "3/3 robots at their goal" in out and "realised run (as the AGVs reported it): 0 violations" in out, out
    assert "safety:" not in out
    for robot in robots:
        assert robot.process.wait(timeout=30) == 0, robot.output()


# -- client certificates -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def certificates(tmp_path_factory):
    """A CA, the broker's certificate for 127.0.0.1, and client certificates of master and r1
    (openssl; P-256 keys, quick to make)."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    folder = tmp_path_factory.mktemp("certs")

    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=folder, check=True, capture_output=True, timeout=60)

    key = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    run("req", "-x509", *key, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2", "-subj", "/CN=attnplan test CA")
    (folder / "san.ext").write_text("subjectAltName=IP:127.0.0.1\n")
    for name, extra in (("broker", ["-extfile", "san.ext"]), ("master", []), ("r1", [])):
        run("req", *key, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={'127.0.0.1' if name == 'broker' else name}")
        run("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-out", f"{name}.pem", "-days", "2", *extra)
    return folder


def test_client_certificates_name_the_user(processes, certificates):
    """--tls-ca: a client is its certificate's common name; no certificate, no connection."""
    c = certificates
    process = processes("broker", "--listen", "127.0.0.1:0", "--tls-cert", str(c / "broker.pem"), "--tls-key", str(c / "broker.key"),
                        "--tls-ca", str(c / "ca.pem"))
    port = int(process.wait_line("broker listening on").split(":")[-1])

    def tls(name: str | None) -> dict[str, str]:
        return {"ca_certs": str(c / "ca.pem")} | ({} if name is None else {"certfile": str(c / f"{name}.pem"), "keyfile": str(c / f"{name}.key")})

    assert not Client(port, tls=tls(None)).accepted
    assert not Client(port, "master", "x", tls=tls("r1")).accepted  # r1's certificate cannot log in as the master
    master = Client(port, tls=tls("master"))
    assert master.accepted and master.subscribe(f"{PREFIX}/#") == [1]
    r1 = Client(port, tls=tls("r1"))
    r1.publish(f"{PREFIX}/r1/instantActions", CANCEL)  # r1 is no master
    # attnplan's own AGV over mutual TLS: its ONLINE arrives
    robot = processes("robot", "r1", "--mqtt", f"127.0.0.1:{port}", "--mqtt-ca", str(c / "ca.pem"), "--mqtt-cert", str(c / "r1.pem"),
                      "--mqtt-key", str(c / "r1.key"))
    seen = master.until(f"{PREFIX}/r1/connection", timeout=30)
    assert [t for t, _, _ in seen] == [f"{PREFIX}/r1/connection"] and json.loads(seen[0][1])["connectionState"] == "ONLINE"
    robot.kill()
    for client in (master, r1):
        client.close()


# -- the same files on Mosquitto ---------------------------------------------------------------

MOSQUITTO = shutil.which("mosquitto") or ("/usr/sbin/mosquitto" if Path("/usr/sbin/mosquitto").exists() else None)


@pytest.fixture
def mosquitto(tmp_path):
    """Mosquitto with our password file and the built-in ACL as its acl_file; its port."""
    if MOSQUITTO is None:
        pytest.skip("mosquitto is not installed")
    port = free_port()
    acl = tmp_path / "acl"
    acl.write_text(builtin_acl_text())
    passwd = password_file(tmp_path)
    passwd.chmod(0o600)
    conf = tmp_path / "mosquitto.conf"
    conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous false\npassword_file {passwd}\nacl_file {acl}\npersistence false\n"
                    + ("user root\n" if os.geteuid() == 0 else ""))  # as root it would drop to a user who cannot read tmp_path
    broker = subprocess.Popen([MOSQUITTO, "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 10
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert time.monotonic() < deadline and broker.poll() is None, broker.stderr.read() if broker.poll() is not None else "no listener"
                time.sleep(0.05)
        yield port
    finally:
        broker.terminate()
        broker.wait(timeout=10)


def test_the_password_file_and_acl_work_on_mosquitto(mosquitto):
    port = mosquitto
    assert not Client(port, "master", "wrong").accepted and not Client(port).accepted
    master, r2 = Client(port, "master"), Client(port, "r2")
    assert master.accepted and r2.accepted
    master.subscribe(f"{PREFIX}/#")
    r2.publish(f"{PREFIX}/r1/state", state("r1"))
    r2.publish(f"{PREFIX}/r1/instantActions", CANCEL)
    r2.publish(f"{PREFIX}/r2/state", state("r2"))
    assert [t for t, _, _ in master.until(f"{PREFIX}/r2/state")] == [f"{PREFIX}/r2/state"]
    master.close()
    r2.close()


def test_retained_messages_left_on_mosquitto_neither_cancel_nor_start_a_mission(mosquitto, processes, plan_file, tmp_path):
    """Mosquitto's ACL cannot refuse retention: a retained cancelOrder (with the master's
    credentials) and retained ONLINE + states of every AGV are kept there. The AGV ignores
    the cancelOrder (it made r1 exit 5 within 0.7 s); the master does not start a mission on
    the states (it said "all 3 AGVs online" with no AGV running)."""
    port = mosquitto
    master = Client(port, "master")
    master.publish(f"{PREFIX}/r1/instantActions", CANCEL, retain=True)
    master.close()
    for name in ("r1", "r2", "r3"):
        agv = Client(port, name)
        agv.publish(f"{PREFIX}/{name}/connection", {"connectionState": "ONLINE", "headerId": 0, "timestamp": "2026-12-22T00:00:00.000Z",
                                                   "version": "2.1.0", "manufacturer": "attnplan", "serialNumber": name}, retain=True)
        agv.publish(f"{PREFIX}/{name}/state", state(name), retain=True)
        agv.close()
    mqtt_at = ("--mqtt", f"127.0.0.1:{port}")
    ctl = processes("controller", str(plan_file), *mqtt_at, *credentials(tmp_path, "master"), "--connect-timeout", "2")
    robot = processes("robot", "r1", *mqtt_at, *credentials(tmp_path, "r1"))
    assert ctl.process.wait(timeout=60) == 5, ctl.output()
    assert "AGVs did not come online within 2 s" in ctl.output() and "mission starts" not in ctl.output()
    assert robot.process.poll() is None, robot.output()  # the retained cancelOrder did not end it
    assert "ignored a retained message on uagv/v2/attnplan/r1/instantActions" in robot.output()


@pytest.mark.skipif(shutil.which("mosquitto_passwd") is None, reason="mosquitto_passwd is not installed")
def test_mosquitto_passwd_files_serve_attnplan_broker(tmp_path, processes):
    passwd = tmp_path / "passwd"
    subprocess.run(["mosquitto_passwd", "-c", "-b", str(passwd), "r1", password("r1")], check=True, capture_output=True, timeout=30)
    subprocess.run(["mosquitto_passwd", "-b", str(passwd), "master", password("master")], check=True, capture_output=True, timeout=30)
    process = processes("broker", "--listen", "127.0.0.1:0", "--password-file", str(passwd))
    port = int(process.wait_line("broker listening on").split(":")[-1])
    assert Client(port, "r1").accepted and Client(port, "master").accepted and not Client(port, "r1", "nope").accepted


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]
