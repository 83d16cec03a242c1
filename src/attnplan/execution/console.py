"""The live operator console: one web page per operator, updated by server-sent events.

The console knows nothing about the controller. Whoever runs the mission calls
:meth:`Console.publish` with a snapshot (a JSON-ready dict, schema below) after each of its
events, and receives the operators' confirmations through the ``on_confirm`` callback, in
the event loop. Each operator has a page of their own behind a token of their own::

    GET  /op/{name}?token=T           the page (self-contained HTML: no network needed)
    GET  /op/{name}/events?token=T    text/event-stream, one ``data:`` event per snapshot
    POST /op/{name}/confirm?token=T   {"robot": str, "segment": int} -> on_confirm

The token may also come as ``Authorization: Bearer T``. A snapshot::

    {"t": 12.5, "wall": 1765830000.1, "rate": 1.0, "event": "r3 entered segment 1", "done": false,
     "robots": [{"name", "length", "position", "state", "segments", "in_segment", "type"}],
     "operators": [{"name", "skills", "on_shift", "watching", "pending", "next"}],
     "alarms": [{"robot", "kind", "text"}]}

``wall`` is when the earliest event the snapshot shows happened (the pages measure their lag
from it); ``rate`` the mission seconds per wall second (the pages' countdowns run at it).

The console shares its process with the controller, whose robots need descriptors too, so a
stranger on the network must not be able to take them or the loop: it holds at most
``max_connections`` connections (when full, a newcomer replaces the longest-idle connection
that is not in the middle of an authorized request, or is closed at once); a connection that
sends no complete request for ``idle_timeout`` seconds is closed (also between requests on a
kept-alive one, and a confirmation's body must arrive as quickly); an operator has at most
``streams_per_operator`` event streams, and a newer one replaces the oldest (which receives
a ``replaced`` event: the page stops reconnecting and says so). Malformed requests get a
4xx with a one-line reason (400, 408, 413), and nothing the network sends puts a traceback
in the log.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import errno
import hmac
import html
import json
import logging
import math
import os
import re
import secrets
import socket
import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from importlib import resources
from urllib.parse import quote

from aiohttp import web

from ..errors import ExecutionError

logger = logging.getLogger(__name__)

KEEPALIVE_SECONDS = 15.0  # a comment line this often, so that proxies and dead peers show up
STREAM_BACKLOG = 32  # snapshots queued per page; a page that falls behind loses the oldest
RETRY_MS = 1000  # how soon a browser reconnects after the stream drops (EventSource's retry)
MAX_BODY = 4096  # a confirmation is a few dozen bytes
MAX_JSON_DEPTH = 4  # a confirmation is one flat object; deeper is an attack on the parser
MAX_CONNECTIONS = 256  # well below the usual 1,024 descriptors: the robots' connections need the rest
IDLE_TIMEOUT = 5.0  # seconds a connection may go without a complete request (or body)
STREAMS_PER_OPERATOR = 4  # event streams per operator: a few tabs or devices, not a thousand
SEND_TIMEOUT = 30.0  # a stream whose page reads nothing for this long is dropped (its buffer would grow)
BACKLOG = 64
ACCEPT_BATCH = 16  # accepts per wake-up, so that a flood of connections cannot starve the loop
ACCEPT_RETRY = 1.0  # seconds before accepting again when the process is out of descriptors

_WILDCARD_HOSTS = {"", "0.0.0.0", "::"}
_UNAUTHORIZED = "401: this page needs the operator's own token (?token=... or Authorization: Bearer)"
_TOKEN68 = re.compile(r"[A-Za-z0-9\-._~+/]+=*")  # RFC 6750's b64token
_INVALID = object()  # what _parse_json gives for a body that is no JSON value (None is JSON's null)


class Console:
    """One page per operator, each behind its own token; updates pushed by server-sent events.

    Parameters
    ----------
    operators
        The operators' names, one page each.
    tokens
        Operator name -> token; when None, a fresh ``secrets.token_urlsafe(16)`` per operator.
    on_confirm
        ``on_confirm(operator, robot, segment)``, called in the event loop when an operator
        confirms; returns None when accepted, or a one-line reason when refused.
    max_connections
        Connections held at once (each is one of the process's descriptors).
    idle_timeout
        Seconds a connection may go without a complete request, and a confirmation's body
        may take to arrive.
    streams_per_operator
        Event streams an operator may have open; a newer one replaces the oldest.
    """

    def __init__(self, operators: Sequence[str], *, tokens: Mapping[str, str] | None = None,
                 on_confirm: Callable[[str, str, int], str | None] | None = None,
                 max_connections: int = MAX_CONNECTIONS, idle_timeout: float = IDLE_TIMEOUT,
                 streams_per_operator: int = STREAMS_PER_OPERATOR) -> None:
        names = list(operators)
        if not names or any(not isinstance(n, str) or not n for n in names):
            raise ValueError("the console needs at least one operator, each named by a non-empty string")
        if len(set(names)) != len(names):
            raise ValueError(f"operator names must be unique: {names}")
        for label, value in (("max_connections", max_connections), ("streams_per_operator", streams_per_operator)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{label} must be an integer of 1 or more, not {value!r}")
        if isinstance(idle_timeout, bool) or not isinstance(idle_timeout, (int, float)) or not math.isfinite(idle_timeout) or idle_timeout <= 0:
            raise ValueError(f"idle_timeout must be a positive number of seconds, not {idle_timeout!r}")
        if tokens is None:
            tokens = {name: secrets.token_urlsafe(16) for name in names}
        missing = [n for n in names if not tokens.get(n)]
        if missing:
            raise ValueError(f"no token for operator(s) {', '.join(missing)}")
        self.operators: tuple[str, ...] = tuple(names)
        self.tokens: dict[str, str] = {name: tokens[name] for name in names}
        self.on_confirm = on_confirm
        self.max_connections, self.idle_timeout = max_connections, float(idle_timeout)
        self.streams_per_operator = streams_per_operator
        self.host: str | None = None
        self.port: int | None = None
        self._latest: dict | None = None
        self._latest_text: str | None = None
        self._streams: dict[str, list[_Stream]] = {name: [] for name in names}  # oldest first
        self._runner: web.AppRunner | None = None
        self._closing = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._listeners: list[socket.socket] = []
        self._connections: dict[socket.socket, _Connection] = {}
        self._by_protocol: dict[object, _Connection] = {}
        self._sweeper: asyncio.Task | None = None
        self._tasks: set[asyncio.Task] = set()  # the loop keeps only weak references to tasks
        self._starved = False  # out of descriptors: said once per shortage

    # --- life cycle ---------------------------------------------------------------------

    async def start(self, host: str, port: int) -> None:
        """Serve in the running loop on ``host:port`` (0: any free port, then see ``self.port``)."""
        if self._runner is not None:
            raise RuntimeError("the console is already started")
        app = web.Application(client_max_size=MAX_BODY, middlewares=[self._guard])
        app.router.add_get("/op/{name}", self._page)
        app.router.add_get("/op/{name}/events", self._events)
        app.router.add_post("/op/{name}/confirm", self._confirm)
        app.on_shutdown.append(self._close_streams)
        # No access log: its request line would carry the operators' tokens into the logs.
        # Streams end at once on stop; the short timeout only bounds a stuck peer. aiohttp's
        # own keep-alive timer closes idle connections too (our sweeper does not depend on it).
        runner = web.AppRunner(app, access_log=None, shutdown_timeout=2.0, keepalive_timeout=self.idle_timeout,
                               lingering_time=1.0, logger=_SERVER_LOG)
        await runner.setup()
        loop = asyncio.get_running_loop()
        try:
            # Our own listening sockets and accept loop, not aiohttp's site: asyncio's accepts
            # a whole backlog at once and logs a traceback when descriptors run out.
            listeners = await _listen(loop, host, port)
        except OSError as exc:
            await runner.cleanup()
            raise ExecutionError(f"operator console: cannot listen on {host}:{port}: {exc.strerror or exc}") from None
        self._runner, self._closing, self._loop, self._listeners = runner, False, loop, listeners
        for listener in listeners:
            loop.add_reader(listener.fileno(), self._accept, listener)
        self._sweeper = loop.create_task(self._sweep())
        self.host, self.port = host, listeners[0].getsockname()[1]

    async def stop(self) -> None:
        """Close every event stream, then the server."""
        if self._runner is None:
            return
        runner, self._runner = self._runner, None
        self._closing = True
        for listener in self._listeners:
            self._loop.remove_reader(listener.fileno())
            listener.close()
        self._listeners = []
        if self._sweeper is not None:
            self._sweeper.cancel()
            self._sweeper = None
        await self._close_streams()
        await runner.cleanup()
        for conn in list(self._connections.values()):
            conn.close()
        self._connections.clear()
        self._by_protocol.clear()

    async def _close_streams(self, _app: web.Application | None = None) -> None:
        self._closing = True
        for streams in self._streams.values():
            for stream in streams:
                stream.end("closing")

    # --- connections: a bounded number, none idle for long ------------------------------

    def _accept(self, listener: socket.socket) -> None:
        for _ in range(ACCEPT_BATCH):
            try:
                sock, _address = listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                if exc.errno in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
                    # The process is out of descriptors (the console holds at most its cap): the
                    # waiting connections stay in the kernel's queue; retry later, quietly.
                    if not self._starved:
                        logger.warning("operator console: the process is out of descriptors (%s); new pages wait",
                                       exc.strerror)
                    self._starved = True
                    self._loop.remove_reader(listener.fileno())
                    self._loop.call_later(ACCEPT_RETRY, self._listen_again, listener)
                    return
                continue  # e.g. ECONNABORTED: that peer is gone already
            self._starved = False
            if self._closing or self._runner is None or not self._make_room():
                sock.close()  # full of authorized requests: refused before it costs anything
                continue
            sock.setblocking(False)
            conn = _Connection(sock, self._loop.time() + self.idle_timeout)
            self._connections[sock] = conn
            task = self._loop.create_task(self._serve(conn, self._runner.server))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    def _listen_again(self, listener: socket.socket) -> None:
        if listener in self._listeners:
            self._loop.add_reader(listener.fileno(), self._accept, listener)

    def _prune(self) -> None:
        for sock in [s for s in self._connections if s.fileno() == -1]:
            self._by_protocol.pop(self._connections.pop(sock).protocol, None)

    def _make_room(self) -> bool:
        """True when a new connection fits, after closing the longest-idle one if need be."""
        self._prune()
        if len(self._connections) < self.max_connections:
            return True
        idle = [c for c in self._connections.values() if not c.busy and not c.closing and c.transport is not None]
        if not idle:
            return False
        # The idle one whose deadline comes first is the one that has been idle longest.
        victim = min(idle, key=lambda c: c.deadline)
        victim.close()
        self._prune()
        return len(self._connections) < self.max_connections

    async def _serve(self, conn: _Connection, server: web.Server) -> None:
        try:
            transport, protocol = await self._loop.connect_accepted_socket(server, conn.sock)
        except Exception as exc:  # the peer left first, or the console is stopping
            logger.debug("operator console: connection dropped at accept: %s", _describe(exc))
            conn.closing = True
            conn.sock.close()
            return
        conn.transport, conn.protocol = transport, protocol
        self._by_protocol[protocol] = conn
        if conn.closing or self._closing:
            conn.close()

    async def _sweep(self) -> None:
        """Close connections idle past their deadline (also those that never finished a request)."""
        interval = min(1.0, self.idle_timeout / 4)
        while True:
            await asyncio.sleep(interval)
            now = self._loop.time()
            for conn in list(self._connections.values()):
                if not conn.busy and not conn.closing and conn.transport is not None and now >= conn.deadline:
                    conn.close()
            self._prune()

    @web.middleware
    async def _guard(self, request: web.Request, handler) -> web.StreamResponse:
        """Marks the connection busy while a request is handled; an unexpected error is one log line and a 500."""
        conn = self._by_protocol.get(request.protocol)
        if conn is not None:
            conn.busy += 1
        try:
            return await handler(request)
        except (web.HTTPException, ConnectionError, asyncio.CancelledError):
            raise
        except Exception as exc:
            _log_bug(f"operator console: {request.method} {_printable(request.path)} failed", exc)
            return _answer(500, "internal error in the console; tell the mission's supervisor")
        finally:
            if conn is not None:
                conn.busy -= 1
                conn.deadline = self._loop.time() + self.idle_timeout

    # --- what the controller calls ------------------------------------------------------

    def url(self, operator: str) -> str:
        """The address of ``operator``'s page, token included."""
        if operator not in self.tokens:
            raise KeyError(f"no operator {operator!r} on this console")
        if self.port is None or self.host is None:
            raise RuntimeError("the console is not started")
        host = socket.gethostname() if self.host in _WILDCARD_HOSTS else self.host
        if ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{self.port}/op/{quote(operator, safe='')}?token={quote(self.tokens[operator], safe='')}"

    def publish(self, snapshot: dict) -> None:
        """Send ``snapshot`` to every open page (from the loop's thread; never blocks).

        Raises TypeError or ValueError if the snapshot is not JSON (NaN and infinity
        included: browsers cannot parse them).
        """
        text = json.dumps(snapshot, separators=(",", ":"), allow_nan=False)
        self._latest, self._latest_text = snapshot, text
        for streams in self._streams.values():
            for stream in streams:
                _offer(stream.queue, text)

    @property
    def latest(self) -> dict | None:
        """The last published snapshot (a page that opens later receives it first)."""
        return self._latest

    @property
    def connections(self) -> int:
        """Connections open now (each one descriptor), at most ``max_connections``."""
        # No pruning here: tests read this from another thread than the loop's.
        return sum(1 for sock in list(self._connections) if sock.fileno() != -1)

    # --- HTTP handlers -----------------------------------------------------------------

    def _authorize(self, request: web.Request) -> str:
        name = request.match_info["name"]
        headers = request.headers.getall("Authorization", [])
        bearer = None
        if len(headers) > 1:
            raise _bad_request("more than one Authorization header")
        if headers:
            header = headers[0].strip()
            # aiohttp hands undecodable bytes on as surrogates: refuse them here, before they reach a comparison.
            if not header.isascii() or not header.isprintable():
                raise _bad_request("malformed Authorization header (it must be printable ASCII)")
            scheme, _, value = header.partition(" ")
            if scheme.lower() == "bearer":
                value = value.strip()
                if not _TOKEN68.fullmatch(value):
                    raise _bad_request('malformed Authorization header: expected "Bearer <token>"')
                bearer = value
        given = request.query.get("token", bearer)
        expected = self.tokens.get(name)
        # Unknown operators get the same answer as wrong tokens: the names are not public.
        if expected is None or given is None or not hmac.compare_digest(_utf8(given), _utf8(expected)):
            raise web.HTTPUnauthorized(text=_UNAUTHORIZED, headers={"WWW-Authenticate": 'Bearer realm="attnplan console"'})
        return name

    async def _page(self, request: web.Request) -> web.Response:
        name = self._authorize(request)
        nonce = secrets.token_urlsafe(12)
        config = json.dumps({"operator": name, "token": self.tokens[name], "base": f"/op/{quote(name, safe='')}"})
        # Escaped so that nothing in a name can close the script element.
        config = config.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
        body = (_PAGE.replace("__NONCE__", nonce).replace("__TITLE__", html.escape(name))
                .replace("__CONFIG__", config))
        return web.Response(text=body, content_type="text/html", headers={
            # The page may talk to this server only: no scripts, styles or images from elsewhere.
            "Content-Security-Policy": (f"default-src 'none'; script-src 'nonce-{nonce}'; style-src 'nonce-{nonce}'; "
                                        "connect-src 'self'; img-src data:; base-uri 'none'; form-action 'none'; "
                                        "frame-ancestors 'none'"),
            "Referrer-Policy": "no-referrer",  # the token is in the address
            "Cache-Control": "no-store",
            "X-Content-Type-Options": "nosniff",
        })

    async def _events(self, request: web.Request) -> web.StreamResponse:
        name = self._authorize(request)
        if self._closing:
            raise web.HTTPServiceUnavailable(text="503: the console is shutting down")
        response = web.StreamResponse(headers={
            "Content-Type": "text/event-stream",
            "Cache-Control": "no-store",
            "X-Accel-Buffering": "no",  # a buffering reverse proxy would hold the events back
        })
        response.force_close()  # the connection ends with its stream: an ended stream holds no descriptor
        stream = _Stream()
        # Registered before the first await, so that no snapshot falls between latest and the queue.
        if self._latest_text is not None:
            stream.queue.put_nowait(self._latest_text)
        streams = self._streams[name]
        streams.append(stream)
        # The newest wins: a reloaded page must not be locked out by the half-dead streams it left.
        while len(streams) > self.streams_per_operator:
            streams.pop(0).end("replaced")
        try:
            await response.prepare(request)
            await _send(response, f"retry: {RETRY_MS}\n\n")
            while True:
                try:
                    text = await asyncio.wait_for(stream.queue.get(), KEEPALIVE_SECONDS)
                except asyncio.TimeoutError:
                    await _send(response, ": keep-alive\n\n")
                    continue
                if stream.ended == "replaced":
                    await _send(response, "event: replaced\ndata: {}\n\n")  # the page stops reconnecting
                if stream.ended is not None:
                    break
                await _send(response, f"data: {text}\n\n")
        except ConnectionError:
            pass  # the page went away; its queue goes with it
        except _Stalled:
            if request.transport is not None:
                request.transport.abort()  # the page reads nothing: its buffer must not grow
        finally:
            if stream in streams:
                streams.remove(stream)
        return response

    async def _confirm(self, request: web.Request) -> web.Response:
        name = self._authorize(request)
        # JSON only: a cross-site form cannot send it without a CORS preflight, which fails here.
        if request.content_type != "application/json":
            return _answer(400, "expected a JSON body (Content-Type: application/json)")
        try:
            data = await asyncio.wait_for(request.read(), self.idle_timeout)
        except asyncio.TimeoutError:
            return _answer(408, f"the body did not arrive within {self.idle_timeout:g} s", close=True)
        except web.HTTPRequestEntityTooLarge:
            return _answer(413, f"the body is larger than {MAX_BODY} bytes", close=True)
        except web.RequestPayloadError:
            return _answer(400, "the body is malformed (its length or encoding)", close=True)
        body = _parse_json(data)
        if body is _INVALID:
            return _answer(400, f"the body is not valid JSON (UTF-8, nested at most {MAX_JSON_DEPTH} deep)")
        robot = body.get("robot") if isinstance(body, dict) else None
        segment = body.get("segment") if isinstance(body, dict) else None
        if not isinstance(robot, str) or not robot or isinstance(segment, bool) or not isinstance(segment, int) or segment < 0:
            return _answer(400, 'expected {"robot": "<name>", "segment": <index, 0 or more>}')
        if self.on_confirm is None:
            return _answer(503, "no controller is listening for confirmations")
        try:
            reason = self.on_confirm(name, robot, segment)
        except Exception as exc:  # a bug in the callback must not take the console down
            _log_bug(f"on_confirm failed for operator {_printable(name)}, robot {_printable(robot)}, segment {segment}", exc)
            return _answer(500, "internal error while confirming; tell the mission's supervisor")
        if reason is not None:
            return _answer(409, str(reason).splitlines()[0] if str(reason) else "refused")
        return web.json_response({"ok": True})


class ConsoleThread:
    """A console served from a fresh event loop in a daemon thread (tests, threaded callers).

    ``publish`` may be called from any thread; ``on_confirm`` runs in the console's thread.
    Raises ExecutionError (from :meth:`Console.start`) when the address cannot be bound.
    """

    def __init__(self, console: Console, host: str = "127.0.0.1", port: int = 0, *, timeout: float = 10.0) -> None:
        self.console, self.timeout = console, timeout
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, name="attnplan-console", daemon=True)
        self._thread.start()
        try:
            self.run(console.start(host, port))
        except BaseException:
            self._halt()
            raise

    @property
    def port(self) -> int:
        return self.console.port

    def url(self, operator: str) -> str:
        return self.console.url(operator)

    def publish(self, snapshot: dict) -> None:
        """Hand ``snapshot`` to the console's loop (returns at once)."""
        self.loop.call_soon_threadsafe(self.console.publish, snapshot)

    def close(self) -> None:
        """Stop the console and its loop, and wait for the thread."""
        if self.loop.is_closed():
            return
        try:
            self.run(self.console.stop())
        finally:
            self._halt()

    def run(self, coroutine):
        """Run ``coroutine`` in the console's loop and return its result (e.g. stop, start)."""
        future = asyncio.run_coroutine_threadsafe(coroutine, self.loop)
        try:
            return future.result(self.timeout)
        except concurrent.futures.TimeoutError:
            future.cancel()
            raise ExecutionError(f"operator console: no answer from its thread within {self.timeout:g} s") from None

    def _halt(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(self.timeout)
        if not self._thread.is_alive():
            self.loop.close()

    def __enter__(self) -> ConsoleThread:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Connection:
    """One accepted socket: the console's own account of its descriptors."""

    __slots__ = ("sock", "transport", "protocol", "deadline", "busy", "closing")

    def __init__(self, sock: socket.socket, deadline: float) -> None:
        self.sock, self.deadline = sock, deadline
        self.transport: asyncio.Transport | None = None
        self.protocol: object | None = None
        self.busy = 0  # requests being handled on it now
        self.closing = False

    def close(self) -> None:
        """Drop it now (no lingering: an idle or evicted peer gets nothing more)."""
        self.closing = True
        if self.transport is not None:
            self.transport.abort()
            # The descriptor goes now, not on the loop's next turn, so that the cap is exact.
            self.sock.close()


class _Stream:
    """One page's event stream: its queue of snapshots, and why it ended."""

    __slots__ = ("queue", "ended")

    def __init__(self) -> None:
        self.queue: asyncio.Queue = asyncio.Queue(maxsize=STREAM_BACKLOG)
        self.ended: str | None = None

    def end(self, why: str) -> None:
        self.ended = why
        _offer(self.queue, None)


class _Stalled(Exception):
    """A page that has read nothing for SEND_TIMEOUT seconds."""


async def _send(response: web.StreamResponse, text: str) -> None:
    try:
        await asyncio.wait_for(response.write(text.encode()), SEND_TIMEOUT)
    except asyncio.TimeoutError:
        raise _Stalled from None


async def _listen(loop: asyncio.AbstractEventLoop, host: str, port: int) -> list[socket.socket]:
    """Bound, listening, non-blocking sockets for every address of ``host`` (as asyncio's create_server)."""
    infos = await loop.getaddrinfo(host or None, port, family=socket.AF_UNSPEC, type=socket.SOCK_STREAM,
                                   flags=socket.AI_PASSIVE)
    listeners: list[socket.socket] = []
    seen = set()
    try:
        for family, kind, proto, _, address in infos:
            if (family, address) in seen:
                continue
            seen.add((family, address))
            sock = socket.socket(family, kind, proto)
            listeners.append(sock)
            if os.name == "posix":
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a restart may reuse the port at once
            if family == socket.AF_INET6 and hasattr(socket, "IPPROTO_IPV6"):
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            if port == 0 and len(listeners) > 1:  # every address on the one port the pages are told
                address = (address[0], listeners[0].getsockname()[1], *address[2:])
            sock.bind(address)
            sock.listen(BACKLOG)
            sock.setblocking(False)
    except OSError:
        for sock in listeners:
            sock.close()
        raise
    if not listeners:
        raise OSError(errno.EADDRNOTAVAIL, f"no address for {host}")
    return listeners


def _parse_json(data: bytes) -> object:
    """The body's JSON value, or _INVALID when it is not UTF-8, not JSON, or nested too deep."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return _INVALID
    if _nesting(text) > MAX_JSON_DEPTH:
        return _INVALID  # before the parser: deep nesting costs it a recursion per level
    try:
        return json.loads(text)
    except (ValueError, RecursionError):
        return _INVALID


def _nesting(text: str) -> int:
    """How deep arrays and objects nest in JSON ``text`` (brackets inside strings do not count)."""
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def _bad_request(reason: str) -> web.HTTPBadRequest:
    return web.HTTPBadRequest(text=f"400: {reason}")


def _utf8(text: str) -> bytes:
    # surrogatepass: a token decoded from stray bytes compares (unequal) instead of raising.
    return text.encode("utf-8", "surrogatepass")


def _printable(text: str, limit: int = 200) -> str:
    """``text`` safe for a log line: ASCII, one line, bounded (it may come from the network)."""
    text = text.encode("ascii", "backslashreplace").decode("ascii")
    text = "".join(ch if ch.isprintable() else f"\\x{ord(ch):02x}" for ch in text)
    return text if len(text) <= limit else text[:limit] + "..."


def _describe(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return _printable(f"{type(exc).__name__}: {text}" if text else type(exc).__name__)


def _log_bug(what: str, exc: BaseException) -> None:
    """A bug of ours, one line (as the command line's exit 4); ATTNPLAN_DEBUG=1 adds the traceback."""
    debug = bool(os.environ.get("ATTNPLAN_DEBUG"))
    logger.error("%s: %s%s", what, _describe(exc), "" if debug else " (ATTNPLAN_DEBUG=1 shows the traceback)",
                 exc_info=exc if debug else None)


class _OneLineLog(logging.LoggerAdapter):
    """aiohttp's server log, one line per record and no tracebacks: it reports what strangers
    send (malformed requests, dropped connections), which is no bug of ours and must not fill
    the log, so its errors are demoted to debug."""

    def log(self, level, msg, *args, exc_info=None, stack_info=False, **kwargs):  # noqa: D102
        if not self.isEnabledFor(level):
            return
        if exc_info is True:
            exc_info = sys.exc_info()[1]
        elif isinstance(exc_info, tuple):
            exc_info = exc_info[1]
        try:
            text = str(msg) % args if args else str(msg)
        except (TypeError, ValueError):
            text = f"{msg} {args!r}"
        if isinstance(exc_info, BaseException):
            text = f"{text}: {_describe(exc_info)}"
        kwargs.pop("extra", None)
        self.logger.log(level, "%s", _printable(text, 500), **kwargs)

    def exception(self, msg, *args, exc_info=True, **kwargs):  # noqa: D102
        self.log(logging.DEBUG, msg, *args, exc_info=exc_info, **kwargs)

    def error(self, msg, *args, **kwargs):  # noqa: D102
        self.log(logging.DEBUG, msg, *args, **kwargs)


_SERVER_LOG = _OneLineLog(logging.getLogger("aiohttp.server"), {})


def _offer(queue: asyncio.Queue, item: str | None) -> None:
    """Queue ``item``, dropping the oldest snapshot when the page has fallen behind."""
    if queue.full():
        queue.get_nowait()
    queue.put_nowait(item)


def _answer(status: int, reason: str, *, close: bool = False) -> web.Response:
    response = web.json_response({"ok": False, "reason": reason}, status=status)
    if close:
        response.force_close()  # what is left of the body is not worth reading
    return response


# The operator's page, package data beside this module (console.html). Everything inline (CSP
# nonces), no framework, nothing from the network; its __NONCE__, __TITLE__ and __CONFIG__
# are filled in for each request (Console._page).
_PAGE = resources.files(__package__).joinpath("console.html").read_text(encoding="utf-8")
