"""Attacks on the TCP controller by peers that do not know the secret (issue 26).

A probe written from the docs locked every robot out with 16 idle sockets. Here such peers
(idle sockets, sockets sending junk one byte at a time, reopened whenever the controller
closes them) hold the controller while real robot processes run a mission, one of them
killed and restarted from its state file; the eviction order and the per-address cap are
checked in process. Every test ends by itself; all traffic goes to 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import selectors
import socket
import threading
import time

import numpy as np
import pytest

from attnplan.cli import main
from attnplan.errors import ExecutionError
from attnplan.execution.authentication import new_nonce
from attnplan.execution.controller import ControllerOptions
from attnplan.execution.links import PendingHandshakes, run_robot_tcp, source_address
from attnplan.execution.protocol import encode
from attnplan.execution.robot import FaultModel
from attnplan.execution.sessions import RobotSession
from attnplan.planning.planner import solve

from helpers import problem
from .test_handshake import SECRET as SECRET_BYTES
from .test_handshake import Listener, closed_by_peer
from .test_transport import SECRET, controller, files, kill_and_restart, plan, robot  # noqa: F401 - fixtures

pytestmark = pytest.mark.slow  # real processes, sockets or a browser (pyproject.toml: markers)

# The controller's default deadline for the first hello, and what a loaded machine may add.
HELLO_TIMEOUT, HANDSHAKE_TIMEOUT = 2.0, 10.0
SLACK = 3.0


@pytest.fixture(scope="module")
def small_plan():
    return solve(problem(1, (12, [(2, 6)]), (10, [(3, 7)])), "greedy")


class Attacker:
    """Peers without the secret, in a thread: ``idle`` sockets that send nothing, ``slow``
    ones that send junk one byte every ``byte_every`` s, and ``hello`` ones that send a
    well-formed hello (no secret needed) and then nothing; each reopened ``pause`` s after
    the controller closes it. ``lifetimes``: per kind, seconds from connect to the end of
    the stream of every socket the controller closed."""

    def __init__(self, port: int, idle: int = 40, slow: int = 4, hello: int = 0, pause: float = 1.0, byte_every: float = 1.0) -> None:
        self.port, self.pause, self.byte_every = port, pause, byte_every
        self.kinds = ["idle"] * idle + ["slow"] * slow + ["hello"] * hello
        self.lifetimes: dict[str, list[float]] = {kind: [] for kind in ("idle", "slow", "hello")}
        self.opened = 0
        self.stop = threading.Event()
        self.first_round = threading.Event()  # every socket opened once
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        assert self.first_round.wait(20), "the attacker could not open its sockets"

    def _run(self) -> None:
        selector = selectors.DefaultSelector()
        sockets: list[socket.socket | None] = [None] * len(self.kinds)
        born = [0.0] * len(self.kinds)
        reopen_at = [0.0] * len(self.kinds)
        next_byte = [0.0] * len(self.kinds)
        try:
            while not self.stop.is_set():
                now = time.monotonic()
                for i, kind in enumerate(self.kinds):
                    if sockets[i] is None and now >= reopen_at[i]:
                        try:
                            conn = socket.create_connection(("127.0.0.1", self.port), timeout=2)
                        except OSError:  # the controller is gone (the mission is over)
                            reopen_at[i] = now + self.pause
                            continue
                        if kind == "hello":
                            conn.sendall(encode({"type": "hello", "robot": "r1", "nonce": new_nonce()}))
                        conn.setblocking(False)
                        sockets[i], born[i], next_byte[i] = conn, time.monotonic(), time.monotonic() + self.byte_every
                        selector.register(conn, selectors.EVENT_READ, i)
                        self.opened += 1
                    elif sockets[i] is not None and kind == "slow" and now >= next_byte[i]:
                        next_byte[i] = now + self.byte_every
                        try:
                            sockets[i].send(b"x")  # junk, and never a whole line
                        except OSError:
                            pass  # closed: the read below sees it
                if self.opened >= len(self.kinds):
                    self.first_round.set()
                for key, _ in selector.select(timeout=0.05):
                    i = key.data
                    try:
                        data = sockets[i].recv(4096)
                    except BlockingIOError:
                        continue
                    except OSError:
                        data = b""
                    if not data:  # closed by the controller
                        self.lifetimes[self.kinds[i]].append(time.monotonic() - born[i])
                        selector.unregister(sockets[i])
                        sockets[i].close()
                        sockets[i], reopen_at[i] = None, time.monotonic() + self.pause
        finally:
            for conn in sockets:
                if conn is not None:
                    conn.close()
            selector.close()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)


# -- the limits, in process --------------------------------------------------------------


def test_eviction_takes_the_oldest_connection_without_a_hello_first():
    pending = PendingHandshakes(in_all=10, per_address=3)
    assert pending.arrive("a", "10.0.0.1") == []
    assert pending.arrive("b", "10.0.0.1") == []
    assert pending.arrive("c", "10.0.0.1") == []
    assert pending.arrive("d", "10.0.0.1") == ["a"]  # the oldest of that address
    pending.said_hello("b")  # b is in the handshake: the idle ones go before it
    assert pending.arrive("e", "10.0.0.1") == ["c"]
    assert pending.arrive("f", "10.0.0.1") == ["d"]
    assert pending.arrive("g", "10.0.0.1") == ["e"]
    pending.said_hello("f")
    pending.said_hello("g")
    assert pending.arrive("h", "10.0.0.1") == ["b"]  # all said hello: the oldest of them
    pending.leave("f")  # authenticated: no longer counted
    assert pending.arrive("i", "10.0.0.1") == []
    assert pending.count("10.0.0.1") == 3 and "f" not in pending and pending.evicted == 5


def test_per_address_cap_keeps_other_addresses_in_and_the_overall_cap_evicts_the_greedy():
    pending = PendingHandshakes(in_all=6, per_address=4)
    for k in range(10):  # one address opens ten: it keeps four, all of them its own
        evicted = pending.arrive(f"x{k}", "10.0.0.66")
        assert evicted == ([] if k < 4 else [f"x{k - 4}"])
    assert pending.arrive("robot1", "10.0.0.1") == []
    assert pending.arrive("robot2", "10.0.0.2") == []
    # At the overall cap, a newcomer evicts the oldest of the address holding the most.
    assert pending.arrive("robot3", "10.0.0.3") == ["x6"]
    assert pending.arrive("robot4", "10.0.0.4") == ["x7"]
    assert {"robot1", "robot2", "robot3", "robot4"} <= set(pending.pending)
    assert len(pending) == 6
    with pytest.raises(ValueError, match="at least 1"):
        PendingHandshakes(in_all=0)


def test_source_addresses_group_ipv6_by_64_and_unmap_ipv4():
    assert source_address(("127.0.0.1", 5000)) == "127.0.0.1"
    assert source_address(("::ffff:10.1.2.3", 5000, 0, 0)) == "10.1.2.3"
    assert source_address(("2001:db8::1", 1, 0, 0)) == source_address(("2001:db8::ffff:2", 2, 0, 0)) == "2001:db8::/64"
    assert source_address(("fe80::1%eth0", 1, 0, 2)) == "fe80::/64"
    assert source_address("/tmp/socket") == "/tmp/socket"


# -- the limits on a real listener -------------------------------------------------------


def test_idle_and_slow_junk_sockets_are_closed_by_the_hello_deadline_but_a_hello_buys_the_handshake(small_plan):
    listener = Listener(small_plan, hello_timeout=0.5, handshake_timeout=3.0)
    try:
        started = time.monotonic()
        idle = [listener.connect() for _ in range(4)]
        slow = listener.connect()
        talker = listener.connect()
        talker.sendall(encode({"type": "hello", "robot": "r1", "nonce": new_nonce()}))
        assert json.loads(talker.makefile("rb").readline())["type"] == "challenge"
        for conn in idle:
            assert closed_by_peer(conn, rounds=15)
        assert closed_by_peer(slow, keep_sending=b"x", rounds=15)  # one byte a tenth of a second, no line
        assert time.monotonic() - started < 0.5 + SLACK
        # The peer that said hello keeps its connection past the hello deadline, up to the
        # deadline of the whole handshake.
        talker.settimeout(0.5)
        with pytest.raises(TimeoutError):
            talker.recv(1)
        assert closed_by_peer(talker, rounds=40)
        assert time.monotonic() - started > 2.5
        assert listener.running
        for conn in (*idle, slow, talker):
            conn.close()
    finally:
        listener.stop()


def test_a_new_connection_at_the_cap_evicts_the_oldest_idle_one_not_a_robot_in_its_handshake(small_plan):
    listener = Listener(small_plan, hello_timeout=30.0, handshake_timeout=30.0, max_unauthenticated=50, max_unauthenticated_per_address=3)
    try:
        talker = listener.connect()  # the oldest, but in its handshake
        talker.sendall(encode({"type": "hello", "robot": "r1", "nonce": new_nonce()}))
        assert json.loads(talker.makefile("rb").readline())["type"] == "challenge"
        first, second = listener.connect(), listener.connect()
        newest = listener.connect()  # the cap: the oldest idle one goes, at once
        assert closed_by_peer(first, rounds=20)
        for conn in (talker, second, newest):
            conn.settimeout(0.3)
            with pytest.raises(TimeoutError):
                conn.recv(1)
        assert listener.running and not listener.session.conn_of
        for conn in (talker, first, second, newest):
            conn.close()
    finally:
        listener.stop()


@pytest.mark.parametrize("junk", [b"x" * 70_000, b"junk\n", b'{"type": "state"}\n', b"\xff\xfe\n"])
def test_a_stranger_sending_junk_or_an_oversized_line_is_closed_at_once(small_plan, junk):
    listener = Listener(small_plan, hello_timeout=30.0, handshake_timeout=30.0)
    try:
        with listener.connect() as conn:
            with contextlib.suppress(OSError):  # the controller may close before all is sent
                conn.sendall(junk)
            assert closed_by_peer(conn, rounds=20)  # long before either deadline
        assert listener.running and not listener.session.conn_of
    finally:
        listener.stop()


@pytest.mark.parametrize("attack", ["the probe's 16 idle sockets", "16 hellos held and reopened"])
def test_robots_get_in_past_a_full_cap_of_idle_sockets_that_used_to_lock_them_out(small_plan, attack):
    """The probe's attack: 16 idle sockets, then the robots. Before, the global cap turned
    every robot away and each exited at once; now each newcomer evicts an idle one. Peers
    that say hello (no secret needed) and hold their handshake are evicted oldest first."""
    listener = Listener(small_plan, options=ControllerOptions(stall_timeout=1e5), hello_timeout=30.0, max_unauthenticated=16, max_unauthenticated_per_address=16)
    listener.session.time_scale = 0.02
    if attack.startswith("16 hellos"):
        attacker, held = Attacker(listener.port, idle=0, slow=0, hello=16, pause=0.1), []
    else:
        attacker, held = None, [listener.connect() for _ in range(16)]
    errors: list = []

    def drive(name: str, seed: int) -> None:
        try:
            asyncio.run(run_robot_tcp(RobotSession(name, SECRET_BYTES, FaultModel(), np.random.default_rng(seed)), "127.0.0.1", listener.port, retry_for=20))
        except Exception as exc:  # reported below
            errors.append(exc)

    robots = [threading.Thread(target=drive, args=(name, k), daemon=True) for k, name in enumerate(("r1", "r2"))]
    try:
        for thread in robots:
            thread.start()
        for thread in robots:
            thread.join(timeout=60)
        assert not errors and not any(t.is_alive() for t in robots), errors
        assert listener.session.controller.result().completed
    finally:
        for conn in held:
            conn.close()
        if attacker is not None:
            attacker.close()
        listener.stop()


# -- robots that are closed on, evicted or refused ---------------------------------------


class Gate:
    """A 127.0.0.1 listener that closes the first ``close_first`` connections as soon as it
    accepts them (all of them when None) and relays later ones to ``target``; with
    ``silent`` it accepts and says nothing."""

    def __init__(self, target: int | None = None, close_first: int | None = None, silent: bool = False) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.target, self.close_first, self.silent = target, close_first, silent
        self.accepted = 0
        self.held: list[socket.socket] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        self.server.settimeout(0.05)
        while not self.stop.is_set():
            try:
                peer, _ = self.server.accept()
            except TimeoutError:
                continue
            self.accepted += 1
            if self.silent:
                self.held.append(peer)
            elif self.close_first is None or self.accepted <= self.close_first:
                peer.close()
            else:
                threading.Thread(target=self._relay, args=(peer, socket.create_connection(("127.0.0.1", self.target))), daemon=True).start()

    def _relay(self, peer: socket.socket, upstream: socket.socket) -> None:
        selector = selectors.DefaultSelector()
        selector.register(peer, selectors.EVENT_READ, upstream)
        selector.register(upstream, selectors.EVENT_READ, peer)
        with peer, upstream, selector:
            while not self.stop.is_set():
                for key, _ in selector.select(timeout=0.1):
                    try:
                        data = key.fileobj.recv(65536)
                        if not data:
                            return
                        key.data.sendall(data)
                    except OSError:
                        return

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)
        for peer in self.held:
            peer.close()
        self.server.close()


def test_a_robot_closed_on_before_its_welcome_tries_again_with_backoff(small_plan):
    listener = Listener(small_plan, options=ControllerOptions(stall_timeout=1e5))
    listener.session.time_scale = 0.02
    gate = Gate(listener.port, close_first=3)  # r1's first three connections are closed at once
    errors: list = []

    def drive(name: str, port: int, seed: int) -> None:
        try:
            asyncio.run(run_robot_tcp(RobotSession(name, SECRET_BYTES, FaultModel(), np.random.default_rng(seed)), "127.0.0.1", port,
                                      retry_for=20, backoff=(0.05, 0.2)))
        except Exception as exc:  # reported below
            errors.append(exc)

    robots = [threading.Thread(target=drive, args=("r1", gate.port, 1), daemon=True),
              threading.Thread(target=drive, args=("r2", listener.port, 2), daemon=True)]
    try:
        for thread in robots:
            thread.start()
        for thread in robots:
            thread.join(timeout=60)
        assert not errors and not any(t.is_alive() for t in robots), errors
        assert listener.session.controller.result().completed and gate.accepted == 4
    finally:
        gate.close()
        listener.stop()


@pytest.mark.parametrize("silent", [False, True])
def test_a_robot_never_welcomed_gives_up_after_its_retry_window_with_one_line(silent, capsys, monkeypatch):
    gate = Gate(silent=silent)
    try:
        if silent:  # a stalled handshake: the robot's own deadline for the welcome ends each try
            session = RobotSession("r1", SECRET_BYTES, FaultModel(), np.random.default_rng(0))
            started = time.monotonic()
            with pytest.raises(ExecutionError, match=r"sent no welcome within 0.3 s \(for 1 s, [2-9] attempts\)"):
                asyncio.run(run_robot_tcp(session, "127.0.0.1", gate.port, retry_for=1.0, welcome_timeout=0.3))
            assert time.monotonic() - started < 1.0 + 0.3 + 2.0 + SLACK
        else:
            monkeypatch.setenv("ATTNPLAN_SECRET", SECRET)
            assert main(["robot", "r1", "--connect", f"127.0.0.1:{gate.port}", "--retry-for", "1", "-q"]) == 5
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and "closed the connection before its welcome" in err and "(for 1 s, " in err, err
            assert gate.accepted >= 2  # it tried again
    finally:
        gate.close()


def test_a_wrong_secret_still_ends_the_robot_at_once_under_attack(small_plan, capsys, monkeypatch):
    listener = Listener(small_plan)
    attacker = Attacker(listener.port, idle=20, slow=2)
    try:
        monkeypatch.setenv("ATTNPLAN_SECRET", "a wrong guess")
        started = time.monotonic()
        assert main(["robot", "r1", "--connect", f"127.0.0.1:{listener.port}", "--retry-for", "30", "-q"]) == 5
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "does not know our shared secret" in err, err
        assert time.monotonic() - started < 10  # not after the 30 s retry window
    finally:
        attacker.close()
        listener.stop()


# -- real processes under attack ---------------------------------------------------------


def test_tcp_mission_completes_and_a_restarted_robot_gets_back_in_while_attackers_hold_sockets(processes, files):
    """40 idle, 4 slow-junk and 4 hello-only sockets, each reopened a second after the
    controller closes it, from before the robots start to the end; r2 is killed mid-mission
    and restarted from its state file."""
    ctl, port = controller(processes, files)
    attacker = Attacker(port, idle=40, slow=4, hello=4)
    try:
        robots = {name: robot(processes, files, name, port, "--seed", str(k)) for k, name in enumerate(("r1", "r2", "r3"))}
        killed_at = kill_and_restart(processes, files, ctl, port, robots, "r2")
        reopened_before = attacker.opened  # as r2 starts again
        out, err = ctl.communicate(timeout=60)
        assert ctl.returncode == 0, out + err
        assert "3/3 robots at their goal" in out
        assert f"r2 connected, reports waypoint {killed_at}" in out
        for name, process in robots.items():
            assert process.wait(timeout=20) == 0, (name, process.stderr.read())
        assert attacker.opened > reopened_before  # the attack went on through the restart
    finally:
        attacker.close()
    # Every attacking socket without a hello was closed within the deadline for the first
    # hello (many at once, evicted by newer ones), those with one within the handshake's;
    # the controller said so without a line per socket.
    idle = attacker.lifetimes["idle"] + attacker.lifetimes["slow"]
    assert len(idle) >= 44 and max(idle) < HELLO_TIMEOUT + SLACK, sorted(idle)[-5:]
    assert attacker.lifetimes["hello"] and max(attacker.lifetimes["hello"]) < HANDSHAKE_TIMEOUT + SLACK
    assert "closed unauthenticated connections" in err and "Traceback" not in err and err.count("\n") < 40, err
