"""MQTT for VDA 5050: the master's and the AGVs' drivers (aiomqtt) and the embedded broker (amqtt).

The drivers only move messages and keep the clock: the master (:mod:`.master`) and the AGV
(:mod:`.agv`) are sans-IO. Both reconnect after a lost broker connection; the AGV sets its last
will (CONNECTIONBROKEN, retained, QoS 1) on every connection and says ONLINE once connected.
Both drop a received message over the size limit, or retained on a topic that VDA 5050 does
not retain, before parsing it.

The embedded broker enforces a :class:`~.security.BrokerPolicy`: :class:`AuthPlugin`
(passwords, client certificates), :class:`AclPlugin` (Mosquitto's ACL rules), and a subclass
of amqtt's broker for what amqtt's plugins cannot see (the retain flag, the packet size,
retained deliveries, a session named by a client not yet authenticated). :class:`DropPlugin`
makes it lose a share of the best-effort (QoS 0) messages, as a lossy wireless network would.
A QoS 1 message (connection) is never dropped: on a real network the protocol resends it
until it is acknowledged.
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
from .security import MAX_MESSAGE_SIZE, BrokerPolicy, retain_allowed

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
    max_message_size: int = MAX_MESSAGE_SIZE  # larger payloads are dropped unread, and never sent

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


async def _publish(client, outgoing: list[Publish], limit: int = MAX_MESSAGE_SIZE) -> None:
    for topic, message, qos, retain in outgoing:
        payload = encode(message)
        if len(payload) > limit:  # the broker would close the connection, again after every reconnect
            raise ExecutionError(f"a message on {topic} of {len(payload)} bytes is over the limit of {limit} (--mqtt-max-message-size)")
        await client.publish(topic, payload, qos=qos, retain=retain)


def _admissible(message, limit: int) -> bool:
    """Whether a received message goes on to the master or AGV: not over the size limit (a
    broker without one passes anything), not retained unless a connection or factsheet (a
    retained order, instant action or state left on a broker such as Mosquitto, whose ACLs
    cannot refuse retention, would start or cancel a later mission)."""
    size = len(message.payload) if isinstance(message.payload, (bytes, bytearray, str)) else 0
    if size > limit:
        logger.warning("dropped a message on %s of %d bytes (limit %d)", message.topic, size, limit)
        return False
    if message.retain and not retain_allowed(str(message.topic)):
        logger.warning("ignored a retained message on %s (only connection and factsheet are retained)", message.topic)
        return False
    return True


async def _pump(client, receive: Callable, timer: Callable, deadline: Callable, finished: Callable[[], bool], check: Callable[[], None],
                outbox: list[Publish] | None = None, wake: asyncio.Event | None = None, limit: int = MAX_MESSAGE_SIZE) -> None:
    """Move messages between ``client`` and a sans-IO peer until ``finished()``: each message
    to ``receive(topic, payload, wall)``, ``timer(wall)`` when ``deadline()`` is due; ``check()``
    may raise to stop. ``outbox`` holds what others (the console) gave to publish; they set
    ``wake``. A bug on one message is logged, never fatal; an oversized or retained one
    (:func:`_admissible`) is dropped before it is parsed."""
    loop = asyncio.get_running_loop()
    inbox: asyncio.Queue = asyncio.Queue()
    wake = wake or asyncio.Event()

    async def read() -> None:
        async for message in client.messages:
            if _admissible(message, limit):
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
            await _publish(client, out, limit)
    finally:
        reader.cancel()
        with contextlib.suppress(BaseException):
            await reader


def _check_login(exc: Exception, link: BrokerLink, who: str) -> None:
    """A broker that refuses the login (a CONNACK of 4 or 5, as paho reports them 134 and 135)
    will refuse it again: say so at once instead of retrying until the timeout. Only a
    CONNACK: other errors carry paho's own codes (4 and 5 there are "no connection" and
    "connection refused", which a broker being restarted gives)."""
    from aiomqtt.exceptions import MqttConnectError

    if not isinstance(exc, MqttConnectError):
        return
    code = getattr(exc.rc, "value", exc.rc)
    if code in (4, 5, 134, 135):
        user = "no username" if link.username is None else f"user {link.username!r}"
        raise ExecutionError(f"{who}: MQTT broker at {link} refused the login ({user}): {exc}") from None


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
                    await _pump(client, receive, timer, master.deadline, lambda: master.done, check, outbox, wake, link.max_message_size)
                    await _publish(client, outbox + master.farewell(), link.max_message_size)
                    outbox.clear()
            except aiomqtt.MqttError as exc:
                _check_login(exc, link, "master control")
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
                await _publish(client, agv.online(loop.time()), link.max_message_size)
                last_contact = loop.time()
                await _pump(client, agv.receive, agv.advance, agv.wake_at, finished, lambda: None, limit=link.max_message_size)
                await _publish(client, [agv.state(loop.time()), agv.offline()], link.max_message_size)
                return
        except aiomqtt.MqttError as exc:
            _check_login(exc, link, f"AGV {agv.serial}")
            if loop.time() - last_contact > retry_for:
                raise ExecutionError(f"AGV {agv.serial}: MQTT broker at {link}: {exc}") from None
            await asyncio.sleep(0.2)


# ---------------------------------------------------------------------------------------------
# The embedded broker

try:
    from amqtt.contexts import Action
    from amqtt.plugins.base import BaseAuthPlugin, BaseTopicPlugin
except ImportError:  # pragma: no cover - amqtt is a dependency
    BaseAuthPlugin = BaseTopicPlugin = object  # type: ignore[assignment,misc]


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


class AuthPlugin(BaseAuthPlugin):  # type: ignore[misc,valid-type]
    """An amqtt auth plugin that admits a client by its password (Mosquitto's hashes) and, with
    client certificates, by its certificate (the common name is its username, and must equal
    the username it gives); a last will it may not publish (or retain) refuses the connection,
    since the broker would otherwise publish it unchecked when the connection breaks."""

    @dataclass
    class Config:
        policy: Any = None

    async def authenticate(self, *, session=None) -> bool:
        policy: BrokerPolicy = self.config.policy
        why = await self._refusal(policy, session)
        if why is not None:
            logger.warning("broker: refused client %r (user %r): %s", session.client_id, session.username, why)
        return why is None

    @staticmethod
    async def _refusal(policy: BrokerPolicy, session) -> str | None:
        if session.will_flag and session.will_topic and session.will_retain and not retain_allowed(session.will_topic):
            return f"a retained last will on {session.will_topic} (only connection and factsheet are retained)"
        if policy.acl is None and policy.allow_anonymous:  # the open broker
            return None
        if policy.client_certificates:
            certificate = session.ssl_object.getpeercert() if session.ssl_object is not None else None
            names = [value for part in (certificate or {}).get("subject", ()) for key, value in part if key == "commonName"]
            if not names:
                return "no client certificate with a common name"
            if session.username not in (None, names[0]):
                return f"username is not the certificate's common name {names[0]!r}"
            session.username = names[0]
        if policy.passwords is not None:
            if session.username is None or session.password is None:
                return "no username and password"
            # PBKDF2 takes a tenth of a second: not on the loop that moves every message
            if not await asyncio.to_thread(policy.password_ok, session.username, str(session.password)):
                return "wrong username or password"
        elif not policy.client_certificates and not policy.allow_anonymous:
            return "no way to authenticate"
        if session.will_flag and session.will_topic and policy.acl is not None \
                and not policy.acl.allowed(session.username, session.client_id, session.will_topic, "write"):
            return f"a last will on {session.will_topic}, which it may not publish"
        return None


class AclPlugin(BaseTopicPlugin):  # type: ignore[misc,valid-type]
    """An amqtt topic plugin that enforces the policy's ACL (Mosquitto's rules) on every
    publish, subscription and delivery."""

    @dataclass
    class Config:
        policy: Any = None

    async def topic_filtering(self, *, session=None, topic: str | None = None, action=None) -> bool:
        acl = self.config.policy.acl
        if acl is None:
            return True
        if session is None or topic is None:
            return False
        user, client = session.username, session.client_id
        if action == Action.PUBLISH:
            allowed = acl.allowed(user, client, topic, "write")
        elif action == Action.SUBSCRIBE:
            allowed = acl.may_subscribe(user, client, topic)
        else:  # RECEIVE: a message that matched a subscription; refusals here are routine
            return acl.allowed(user, client, topic, "read")
        if not allowed:
            logger.warning("broker: refused %s of %r (user %r) on %s", "a publish" if action == Action.PUBLISH else "a subscription",
                           client, user, topic)
        return allowed


class MessageTooLarge(Exception):
    """A packet longer than the broker's limit: the connection is closed before it is read."""


class _LimitedReader:
    """amqtt's stream adapter with a size limit: a packet part longer than ``limit`` (a
    publish's payload is read in one piece) closes the connection before a byte of it is
    buffered, so a 50 MB publish costs the broker nothing."""

    def __init__(self, reader: asyncio.StreamReader, limit: int, peer: str) -> None:
        from amqtt.adapters import StreamReaderAdapter

        self._inner = StreamReaderAdapter(reader)
        self.limit, self.peer = limit, peer

    async def read(self, n: int = -1) -> bytes:
        if n < 0 or n > self.limit:
            logger.warning("broker: closed the connection of %s: a packet of %s bytes (limit %d)", self.peer, "unbounded" if n < 0 else n, self.limit)
            raise MessageTooLarge(n)
        return await self._inner.read(n)

    def feed_eof(self) -> None:
        self._inner.feed_eof()


def _broker_class():
    import amqtt
    from amqtt.adapters import StreamWriterAdapter
    from amqtt.broker import Broker
    from amqtt.errors import AMQTTError, MQTTError, NoDataError
    from amqtt.mqtt.protocol.broker_handler import BrokerProtocolHandler
    from amqtt.utils import gen_client_id

    # the methods below replace amqtt 0.12's own; were they renamed, the policy would not hold
    missing = [name for name in ("_initialize_client_session", "_handle_message_delivery", "_publish_retained_messages_for_subscription",
                                 "stream_connected", "_create_ssl_context", "_authenticate", "_client_connected") if not hasattr(Broker, name)]
    if missing:
        raise ExecutionError(f"amqtt {getattr(amqtt, '__version__', '?')} is not the amqtt 0.12 attnplan broker was written "
                             f"for (no Broker.{missing[0]}); install amqtt 0.12")

    class SecureBroker(Broker):
        """amqtt's broker with the policy's size limit, retained rule and ACL on retained
        deliveries (amqtt sends retained messages without asking the topic plugins)."""

        policy: BrokerPolicy
        client_ca: str | None = None

        async def _initialize_client_session(self, reader, writer, remote_address: str, remote_port: int):
            """amqtt's, with the client authenticated first: amqtt cleared the session of the
            same client id (its subscriptions), or rewrote it (username, will), before checking
            the credentials, so anyone could cut an AGV off its orders by naming its client id.
            A refused client, or one of another user than the session's, now touches nothing."""
            try:
                handler, session = await BrokerProtocolHandler.init_from_connect(reader, writer, self.plugins_manager)
            except (AMQTTError, NoDataError) as exc:
                raise AMQTTError(exc) from exc
            except MQTTError:
                await writer.close()
                raise
            why = await self._refusal(session)
            if why is not None:  # AuthPlugin has logged why
                handler.attach(session, reader, writer)
                with contextlib.suppress(Exception):
                    await handler.mqtt_connack_authorize(False)
                await writer.close()
                raise AMQTTError(f"refused client {session.client_id!r} from {remote_address}:{remote_port}: {why}")
            # from here on as amqtt 0.12.1 does it
            if session.clean_session:
                if session.client_id:
                    await self._delete_session(session.client_id)
                else:
                    session.client_id = gen_client_id()
                session.parent = 0
            elif session.client_id in self._sessions:
                existing, _ = self._sessions[session.client_id]
                for name in ("will_flag", "will_message", "will_topic", "will_qos", "keep_alive", "username", "password"):
                    setattr(existing, name, getattr(session, name))
                session = existing
                session.parent = 1
            else:
                session.parent = 0
            delay = self.config.get("timeout-disconnect-delay", 0)
            if session.keep_alive > 0 and isinstance(delay, int):
                session.keep_alive += delay
            return handler, session

        async def _refusal(self, session) -> str | None:
            if not await self._authenticate(session, None):
                return "not authenticated"
            existing = self._sessions.get(session.client_id) if session.client_id else None
            if self.policy.acl is not None and existing is not None and existing[0].username != session.username:
                logger.warning("broker: refused client %r (user %r): its client id is a session of another user", session.client_id, session.username)
                return "its client id is a session of another user"
            return None

        async def stream_connected(self, reader, writer, listener_name: str) -> None:
            peer = "{}:{}".format(*(writer.get_extra_info("peername") or ("?", "?"))[:2])
            try:
                await self._client_connected(listener_name, _LimitedReader(reader, self.policy.max_message_size, peer), StreamWriterAdapter(writer))
            except MessageTooLarge:  # in CONNECT; later ones end amqtt's reader loop
                writer.close()

        def _create_ssl_context(self, listener):  # type: ignore[override]
            context = Broker._create_ssl_context(listener)
            if self.client_ca is not None:  # no certificate, no TLS handshake
                context.verify_mode = ssl.CERT_REQUIRED
            return context

        async def _handle_message_delivery(self, client_session, handler, wait_deliver) -> bool:
            message = wait_deliver.result()
            packet = getattr(message, "publish_packet", None)
            if packet is not None and packet.retain_flag and message.topic and not retain_allowed(message.topic):
                # refused whole: no VDA 5050 party retains these, and a retained order or
                # instant action would steer every later mission
                logger.warning("broker: refused a retained message of %r (user %r) on %s (only connection and factsheet are retained)",
                               client_session.client_id, client_session.username, message.topic)
                return True
            return await super()._handle_message_delivery(client_session, handler, wait_deliver)

        async def _publish_retained_messages_for_subscription(self, subscription, session) -> None:
            topic_filter, qos = subscription
            # amqtt also calls this for every client's subscriptions when a client connects:
            # only a subscription of this session's own gets retained messages
            if not any(s is session for s, _ in list(self._subscriptions.get(topic_filter, ()))):
                return
            acl = self.policy.acl
            handler = self._get_handler(session)
            tasks = [asyncio.ensure_future(handler.mqtt_publish(m.topic, m.data, min(qos, m.qos or qos), retain=True))
                     for topic, m in list(self._retained_messages.items())
                     if handler and self._matches(topic, topic_filter) and (acl is None or acl.allowed(session.username, session.client_id, topic, "read"))]
            if tasks:
                await asyncio.wait(tasks)

    return SecureBroker


def _check_tls_files(tls: tuple[str, str], client_ca: str | None) -> None:
    """The certificate, key and CA load, or an InputError naming them (not amqtt's traceback)."""
    context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    try:
        context.load_cert_chain(tls[0], tls[1])
    except (OSError, ssl.SSLError) as exc:
        raise InputError(f"{tls[0]}, {tls[1]}: not a PEM certificate and its key ({getattr(exc, 'reason', None) or exc.strerror or exc})") from None
    if client_ca is not None:
        try:
            context.load_verify_locations(cafile=client_ca)
        except (OSError, ssl.SSLError) as exc:
            raise InputError(f"{client_ca}: not a PEM CA certificate ({getattr(exc, 'reason', None) or exc.strerror or exc})") from None


async def serve_broker(host: str, port: int, *, policy: BrokerPolicy, drop: float = 0.0, seed: int = 0,
                       tls: tuple[str, str] | None = None, client_ca: str | None = None,
                       on_listening: Callable[[str, int], None] | None = None, stop: asyncio.Event | None = None) -> dict[str, int]:
    """Run an MQTT 3.1.1 broker (amqtt) on ``host:port`` until ``stop`` is set, enforcing
    ``policy`` (authentication, ACL, retained rule, size limit); ``tls`` (certificate, key)
    makes it TLS, ``client_ca`` then requires client certificates signed by that CA. With
    ``drop`` it loses that share of the QoS 0 messages. Returns the drop counts."""
    if port == 0:
        port = free_port(host)
    plugins: dict[str, Any] = {f"{__name__}.AuthPlugin": {"policy": policy}, f"{__name__}.AclPlugin": {"policy": policy}}
    if drop > 0:
        plugins[f"{__name__}.DropPlugin"] = {"rate": drop, "seed": seed}
    listener: dict[str, Any] = {"type": "tcp", "bind": f"{host}:{port}"}
    if tls is not None:
        _check_tls_files(tls, client_ca)
        listener.update(ssl=True, certfile=tls[0], keyfile=tls[1], cafile=client_ca)
    broker = _broker_class()({"listeners": {"default": listener}, "plugins": plugins})
    broker.policy, broker.client_ca = policy, client_ca
    if isinstance(getattr(broker, "_subscriptions", None), dict) and not broker._subscriptions:
        broker._subscriptions = _SnapshotSubscriptions()
    amqtt_logger = logging.getLogger("amqtt.broker")
    level = amqtt_logger.level
    amqtt_logger.setLevel(logging.CRITICAL)  # it logs a failed start with a traceback; the error below says it in one line
    try:
        await broker.start()
    except Exception as exc:  # amqtt wraps the OSError of a taken port
        cause = exc.__cause__ or exc
        raise InputError(f"cannot listen on {host}:{port}: {getattr(cause, 'strerror', None) or cause}") from None
    finally:
        amqtt_logger.setLevel(level)
    try:
        if on_listening is not None:
            on_listening(host, port)
        await (stop or asyncio.Event()).wait()
    finally:
        dropper = broker.plugins_manager.get_plugin("DropPlugin") if drop > 0 else None
        with contextlib.suppress(Exception):
            await broker.shutdown()
    return {"dropped": dropper.dropped, "passed": dropper.passed} if dropper is not None else {"dropped": 0, "passed": 0}
