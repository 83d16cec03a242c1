"""MQTT for VDA 5050: the master's and the AGVs' drivers (aiomqtt) and the embedded broker (amqtt).

The drivers only move messages and keep the clock: the master (:mod:`.master`) and the AGV
(:mod:`.agv`) are sans-IO. Both reconnect after a lost broker connection; the AGV sets its last
will (CONNECTIONBROKEN, retained, QoS 1) on every connection and says ONLINE once connected.
The embedded broker is for demos and tests; :class:`DropPlugin` makes it lose a share of the
best-effort (QoS 0) messages, as a lossy wireless network would. A QoS 1 message (connection)
is never dropped: on a real network the protocol resends it until it is acknowledged.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import random
import socket
import ssl
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ...errors import ExecutionError, InputError
from ..controller import ExecutionResult
from .agv import SimulatedAgv
from .master import Vda5050Master
from .messages import Publish

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class BrokerLink:
    """How to reach the broker: address, optional username/password, TLS (a CA file, or the
    system's CAs with ``tls``; a client certificate and key for mutual TLS)."""

    host: str
    port: int
    username: str | None = None
    password: str | None = None
    tls: bool = False
    ca_file: str | None = None
    cert_file: str | None = None
    key_file: str | None = None
    keepalive: int = 15  # 6.14: the broker's heartbeat "around 15 seconds"

    def client(self, identifier: str, will: Publish | None = None):
        import aiomqtt

        tls = None
        if self.tls or self.ca_file or self.cert_file:
            tls = aiomqtt.TLSParameters(ca_certs=self.ca_file, certfile=self.cert_file, keyfile=self.key_file, cert_reqs=ssl.CERT_REQUIRED)
        last_will = None
        if will is not None:
            topic, message, qos, retain = will
            last_will = aiomqtt.Will(topic, encode(message), qos=qos, retain=retain)
        return aiomqtt.Client(
            self.host, self.port, identifier=identifier, username=self.username, password=self.password, will=last_will,
            tls_params=tls, keepalive=self.keepalive, clean_session=True, protocol=aiomqtt.ProtocolVersion.V311,
        )

    def __str__(self) -> str:
        return f"{'mqtts' if self.tls or self.ca_file else 'mqtt'}://{self.host}:{self.port}"


def encode(message: dict[str, Any]) -> bytes:
    return json.dumps(message, separators=(",", ":"), allow_nan=False).encode()


async def _publish(client, outgoing: list[Publish]) -> None:
    for topic, message, qos, retain in outgoing:
        await client.publish(topic, encode(message), qos=qos, retain=retain)


async def _pump(client, receive: Callable, timer: Callable, deadline: Callable, finished: Callable[[], bool], check: Callable[[], None],
                outbox: list[Publish] | None = None, wake: asyncio.Event | None = None) -> None:
    """Move messages between ``client`` and a sans-IO peer until ``finished()``: each message
    to ``receive(topic, payload, wall)``, ``timer(wall)`` when ``deadline()`` is due; ``check()``
    may raise to stop. ``outbox`` holds what others (the console) gave to publish; they set
    ``wake``. A bug on one message is logged, never fatal."""
    loop = asyncio.get_running_loop()
    inbox: asyncio.Queue = asyncio.Queue()
    wake = wake or asyncio.Event()

    async def read() -> None:
        async for message in client.messages:
            inbox.put_nowait(message)

    reader = asyncio.create_task(read())
    try:
        while not finished():
            check()
            due = deadline()
            timeout = 0.5 if due is None else min(0.5, max(0.0, due - loop.time()))
            getter, woken = asyncio.ensure_future(inbox.get()), asyncio.ensure_future(wake.wait())
            done, _ = await asyncio.wait({getter, woken, reader}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
            wake.clear()
            woken.cancel()
            if getter not in done:
                getter.cancel()
            if reader in done:
                reader.result()  # raises the connection's error
                raise ExecutionError("the broker closed the connection")
            out: list[Publish] = []
            # Every message that has arrived is handled before a timer: after the loop stood
            # still (a slow re-plan), the reports that came meanwhile count first.
            messages = [getter.result()] if getter in done else []
            while not inbox.empty():
                messages.append(inbox.get_nowait())
            for message in messages:
                try:
                    out += receive(str(message.topic), bytes(message.payload), loop.time())
                except Exception:  # a bug must not take the mission down
                    logger.exception("internal error on a message on %s; ignored it", message.topic)
            due = deadline()
            if due is not None and loop.time() >= due:
                out += timer(loop.time())
            if outbox:
                out += outbox
                outbox.clear()
            await _publish(client, out)
    finally:
        reader.cancel()
        with contextlib.suppress(BaseException):
            await reader


async def run_master(master: Vda5050Master, link: BrokerLink, *, connect_timeout: float = 60.0, retry_for: float = 30.0,
                     on_connected: Callable[[], None] | None = None, console: Any = None,
                     console_address: tuple[str, int] | None = None) -> ExecutionResult:
    """Run the mission through the broker at ``link`` (reconnecting for ``retry_for`` s after a
    lost connection); ``connect_timeout``: seconds for every AGV to come online.

    With ``console`` (an unstarted execution.console.Console) the operators' pages are served
    at ``console_address`` in the same loop; a confirmation there becomes the order update
    that releases the segment."""
    import aiomqtt

    loop = asyncio.get_running_loop()
    started = last_contact = loop.time()
    connected = False
    outbox: list[Publish] = []
    wake = asyncio.Event()
    receive, timer = master.receive, master.timer
    bridge = None
    if console is not None:
        from ..live import ConsoleBridge

        def send(outgoing) -> None:
            outbox.extend(master.deliver(outgoing, loop.time()))
            wake.set()

        address = console_address or ("127.0.0.1", 0)
        try:
            await console.start(*address)
        except OSError as exc:
            raise InputError(f"cannot serve the console on {address[0]}:{address[1]}: {exc.strerror or exc}") from None
        bridge = ConsoleBridge(console, master.controller, lambda: master.plan_time(loop.time()), send, rate=1.0 / master.time_scale)

        def receive(topic: str, payload: bytes, wall: float) -> list[Publish]:
            out = master.receive(topic, payload, wall)
            bridge.changed()
            return out

        def timer(wall: float) -> list[Publish]:
            out = master.timer(wall)
            bridge.changed()
            return out

    def check() -> None:
        if master.started_at is None and loop.time() - started > connect_timeout:
            raise ExecutionError(f"AGVs did not come online within {connect_timeout:g} s: {', '.join(master.waiting_for)}")

    try:
        while not master.done:
            try:
                async with link.client(f"attnplan-master-{master.run_id}") as client:
                    for topic, qos in master.subscriptions():
                        await client.subscribe(topic, qos)
                    if on_connected is not None and not connected:
                        on_connected()
                    connected = True
                    last_contact = loop.time()
                    await _pump(client, receive, timer, master.deadline, lambda: master.done, check, outbox, wake)
                    await _publish(client, outbox + master.farewell())
                    outbox.clear()
            except aiomqtt.MqttError as exc:
                # never connected at all: give up after connect_timeout
                if loop.time() - last_contact > (retry_for if connected else min(retry_for, connect_timeout)):
                    raise ExecutionError(f"MQTT broker at {link}: {exc}") from None
                logger.warning("MQTT broker at %s: %s; reconnecting", link, exc)
                await asyncio.sleep(0.5)
    finally:
        if bridge is not None:
            bridge.publish()
            await console.stop()
    return master.result()


async def run_agv(agv: SimulatedAgv, link: BrokerLink, *, retry_for: float = 30.0, linger: float = 5.0) -> None:
    """Run one AGV until its order is driven to the end (then ``linger`` s more, answering
    and reporting, so that a lost last state is sent again) or cancelled."""
    import aiomqtt

    loop = asyncio.get_running_loop()
    last_contact = loop.time()
    done_at: list[float] = []

    def finished() -> bool:
        if agv.done and not done_at:
            done_at.append(loop.time())
        return bool(done_at) and (agv.cancelled or loop.time() - done_at[0] >= linger)

    while not finished():
        try:
            async with link.client(f"{agv.topics.manufacturer}-{agv.serial}", will=agv.will()) as client:
                for kind in ("order", "instantActions"):
                    await client.subscribe(agv.topics.topic(agv.serial, kind), 0)
                await _publish(client, agv.online(loop.time()))
                last_contact = loop.time()
                await _pump(client, agv.receive, agv.advance, agv.wake_at, finished, lambda: None)
                await _publish(client, [agv.state(loop.time()), agv.offline()])
                return
        except aiomqtt.MqttError as exc:
            if loop.time() - last_contact > retry_for:
                raise ExecutionError(f"AGV {agv.serial}: MQTT broker at {link}: {exc}") from None
            await asyncio.sleep(0.2)


# ---------------------------------------------------------------------------------------------
# The embedded broker

try:
    from amqtt.contexts import Action
    from amqtt.plugins.base import BaseTopicPlugin
except ImportError:  # pragma: no cover - amqtt is a dependency
    BaseTopicPlugin = object  # type: ignore[assignment,misc]


class DropPlugin(BaseTopicPlugin):  # type: ignore[misc,valid-type]
    """An amqtt topic plugin that drops each best-effort message published with chance
    ``rate`` (seeded): fault injection for tests and demos. Never QoS 1 (connection)."""

    @dataclass
    class Config:
        rate: float = 0.0
        seed: int = 0

    DROPPABLE = ("order", "instantActions", "state", "visualization", "factsheet")

    def __init__(self, context) -> None:
        super().__init__(context)
        self.rng = random.Random(self.config.seed)
        self.dropped = self.passed = 0

    async def topic_filtering(self, *, session=None, topic: str | None = None, action=None) -> bool:
        if action != Action.PUBLISH or topic is None or topic.rsplit("/", 1)[-1] not in self.DROPPABLE:
            return True
        if self.rng.random() < self.config.rate:
            self.dropped += 1
            return False
        self.passed += 1
        return True


class _SnapshotSubscriptions(dict):
    """amqtt 0.12 walks its subscriptions and awaits inside the walk (a broadcast; a new
    session's retained messages): a client subscribing meanwhile raises "dictionary changed
    size during iteration", and the message is lost for every subscriber, or the connecting
    client is left without an answer (seen when twenty AGVs connect at once). Each walk here
    is over a snapshot, which is what those walks mean anyway."""

    def __iter__(self):
        return iter(list(super().keys()))

    def items(self):  # type: ignore[override]
        return [(key, list(value)) for key, value in super().items()]


def free_port(host: str) -> int:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as probe:
        probe.bind((host, 0))
        return probe.getsockname()[1]


async def serve_broker(host: str, port: int, *, drop: float = 0.0, seed: int = 0, on_listening: Callable[[str, int], None] | None = None,
                       stop: asyncio.Event | None = None) -> dict[str, int]:
    """Run an MQTT 3.1.1 broker (amqtt) on ``host:port`` until ``stop`` is set; with ``drop``
    it loses that share of the QoS 0 messages. Returns the drop counts."""
    from amqtt.broker import Broker

    if port == 0:
        port = free_port(host)
    plugins: dict[str, Any] = {"amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}}
    if drop > 0:
        plugins[f"{__name__}.DropPlugin"] = {"rate": drop, "seed": seed}
    broker = Broker({"listeners": {"default": {"type": "tcp", "bind": f"{host}:{port}"}}, "plugins": plugins})
    if isinstance(getattr(broker, "_subscriptions", None), dict) and not broker._subscriptions:
        broker._subscriptions = _SnapshotSubscriptions()
    try:
        await broker.start()
    except Exception as exc:  # amqtt wraps the OSError of a taken port
        raise InputError(f"cannot listen on {host}:{port}: {exc}") from None
    try:
        if on_listening is not None:
            on_listening(host, port)
        await (stop or asyncio.Event()).wait()
    finally:
        dropper = broker.plugins_manager.get_plugin("DropPlugin") if drop > 0 else None
        with contextlib.suppress(Exception):
            await broker.shutdown()
    return {"dropped": dropper.dropped, "passed": dropper.passed} if dropper is not None else {"dropped": 0, "passed": 0}
