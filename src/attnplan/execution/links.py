"""The links between the controller and the robots' processes: TCP on a network (asyncio)
and serial (a radio modem's shared channel).

They only move lines and keep the clock: the handshake, the tags and the routing are the
sessions' (``sessions.py``), the messages the protocol's (``protocol.py``). On TCP the
connections still in the handshake are limited per source address and in all, and a new one
evicts the oldest instead of being turned away (:class:`PendingHandshakes`), so that peers
without the secret can delay a robot but not keep it out. (The simulation's in-process link
is ``simulate.InProcessLink``.)
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import itertools
import logging
import math
import random
import time
from collections.abc import Callable
from typing import Any

from ..errors import ExecutionError, InputError
from .controller import ExecutionResult
from .protocol import MAX_LINE, decode, encode
from .sessions import ControllerSession, NameTaken, RobotSession

logger = logging.getLogger(__name__)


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
