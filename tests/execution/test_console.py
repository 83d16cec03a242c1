"""The live operator console: HTTP surface (tokens, routes), and its pages in headless Chromium."""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import time
import urllib.error
import urllib.request
from pathlib import Path
from urllib.parse import urlsplit

import pytest

from attnplan.errors import ExecutionError
from attnplan.execution import console as console_module
from attnplan.execution.console import Console, ConsoleThread

from helpers import wait_for

pytestmark = pytest.mark.slow  # real processes, sockets or a browser (pyproject.toml: markers)

FIGURE = Path(__file__).resolve().parents[2] / "docs" / "figures" / "console.png"
TOKENS = {"ana": "token-of-ana", "bo": "token-of-bo"}


def robot(name, length, position, state, segments, in_segment=None, type_=None):
    return {"name": name, "length": length, "position": position, "state": state,
            "segments": segments, "in_segment": in_segment, "type": type_}


def operator(name, watching=None, pending=None, next_=None, skills=(), on_shift=True):
    return {"name": name, "skills": list(skills), "on_shift": on_shift,
            "watching": watching, "pending": pending, "next": next_}


def small_snapshot(*, alarms=(), t=12.5, done=False):
    """Ana watches r1, must confirm r2, and has r3 next."""
    return {
        "t": t, "wall": time.time(), "event": "r2 reached segment 1", "done": done,
        "robots": [robot("r1", 40.0, 12.0, "supervised", [[10, 15], [30, 34]], 0, "drone"),
                   robot("r2", 30.0, 20.0, "confirming", [[5, 8], [20, 26]]),
                   robot("r3", 25.0, 3.0, "moving", [[12, 18]]),
                   robot("r7", 50.0, 17.0, "stalled" if alarms else "moving", [[40, 44]])],
        "operators": [operator("ana", watching={"robot": "r1", "segment": 0, "left": 3.2},
                               pending={"robot": "r2", "segment": 1, "deadline_in": 8.0},
                               next_={"robot": "r3", "segment": 0, "in": 14.0}, skills=["drone"]),
                      operator("bo")],
        "alarms": [{"robot": "r7", "kind": "stalled", "text": "r7 has not moved for 6 s"}] if alarms else [],
    }


@pytest.fixture
def served():
    """Start a console (with the given callback) on a free port; closed after the test."""
    threads = []

    def serve(operators=("ana", "bo"), tokens=TOKENS, on_confirm=None, **options):
        thread = ConsoleThread(Console(list(operators), tokens=tokens, on_confirm=on_confirm, **options), "127.0.0.1", 0)
        threads.append(thread)
        return thread

    yield serve
    for thread in threads:
        thread.close()


def request(url, *, data=None, headers=None, timeout=5):
    """(status, body text) of a GET, or of a POST when ``data`` is given."""
    req = urllib.request.Request(url, data=data, headers=headers or {}, method="POST" if data is not None else "GET")
    try:
        with urllib.request.urlopen(req, timeout=timeout) as response:
            return response.status, response.read().decode()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode()


def post_json(base, path, body, token):
    return request(f"{base}{path}?token={token}", data=json.dumps(body).encode(),
                   headers={"Content-Type": "application/json"})





# --- HTTP, no browser -----------------------------------------------------------------------

@pytest.mark.parametrize("path, post", [("/op/ana", False), ("/op/ana/events", False), ("/op/ana/confirm", True)])
@pytest.mark.parametrize("query", ["", "?token=wrong", f"?token={TOKENS['bo']}", "?token="])
def test_every_route_needs_the_operators_own_token(served, path, post, query):
    calls = []
    console = served(on_confirm=lambda *args: calls.append(args))
    base = f"http://127.0.0.1:{console.port}"
    data = json.dumps({"robot": "r1", "segment": 0}).encode() if post else None
    status, body = request(base + path + query, data=data, headers={"Content-Type": "application/json"})
    assert status == 401
    assert body.startswith("401:") and "\n" not in body.strip()
    assert calls == []


def test_unknown_operators_and_paths(served):
    console = served()
    base = f"http://127.0.0.1:{console.port}"
    assert request(f"{base}/op/zoe?token={TOKENS['ana']}")[0] == 401  # names are not given away
    for path in ["/", "/op", "/op/ana/nothing", "/favicon.ico", "/op/ana/events/x"]:
        assert request(base + path)[0] == 404, path
    assert request(f"{base}/op/ana/confirm?token={TOKENS['ana']}")[0] == 405  # GET on the POST route


def test_page_with_query_or_bearer_token_is_self_contained(served):
    console = served()
    url = console.url("ana")
    assert url == f"http://127.0.0.1:{console.port}/op/ana?token={TOKENS['ana']}"
    status, page = request(url)
    assert status == 200 and 'id="confirm"' in page and 'id="lanes"' in page
    assert "<script src" not in page and "<link rel=\"stylesheet\"" not in page and "http" not in page.replace("http://www.w3.org/2000/svg", "")
    bearer = request(f"http://127.0.0.1:{console.port}/op/ana", headers={"Authorization": f"Bearer {TOKENS['ana']}"})
    assert bearer[0] == 200
    assert request(f"http://127.0.0.1:{console.port}/op/ana", headers={"Authorization": f"Bearer {TOKENS['bo']}"})[0] == 401
    with urllib.request.urlopen(url) as response:
        assert "default-src 'none'" in response.headers["Content-Security-Policy"]
        assert response.headers["Referrer-Policy"] == "no-referrer"
        assert "Access-Control-Allow-Origin" not in response.headers


def test_names_are_quoted_in_urls_and_escaped_in_pages(served):
    names = ["Ana María", "<b>&x", "a/b"]
    console = served(operators=names, tokens={name: f"t{i}" for i, name in enumerate(names)})
    assert console.url("<b>&x").endswith("/op/%3Cb%3E%26x?token=t1")
    for name in names:
        status, page = request(console.url(name))
        assert status == 200 and "<b>" not in page, name
    with pytest.raises(KeyError):
        console.url("zoe")


def test_generated_tokens_are_distinct_and_long():
    console = Console(["a", "b", "c"])
    assert len(set(console.tokens.values())) == 3
    assert all(len(token) >= 20 for token in console.tokens.values())


def test_confirm_calls_back_and_answers(served):
    calls, refusals = [], {"r9": "r9 already left its segment"}

    def on_confirm(name, robot_name, segment):
        calls.append((name, robot_name, segment))
        return refusals.get(robot_name)

    console = served(on_confirm=on_confirm)
    base = f"http://127.0.0.1:{console.port}/op/ana"
    assert post_json(base, "/confirm", {"robot": "r2", "segment": 1}, TOKENS["ana"]) == (200, '{"ok": true}')
    status, body = post_json(base, "/confirm", {"robot": "r9", "segment": 0}, TOKENS["ana"])
    assert status == 409 and json.loads(body) == {"ok": False, "reason": "r9 already left its segment"}
    for bad in [{"robot": "r2"}, {"robot": "", "segment": 0}, {"robot": "r2", "segment": -1},
                {"robot": "r2", "segment": True}, {"robot": 3, "segment": 0}, ["r2", 1], {"robot": "r2", "segment": 1.5}]:
        assert post_json(base, "/confirm", bad, TOKENS["ana"])[0] == 400, bad
    assert request(f"{base}/confirm?token={TOKENS['ana']}", data=b"{not json", headers={"Content-Type": "application/json"})[0] == 400
    assert request(f"{base}/confirm?token={TOKENS['ana']}", data=b'{"robot": "r2", "segment": 1}')[0] == 400  # form type
    assert calls == [("ana", "r2", 1), ("ana", "r9", 0)]


def read_event(stream):
    """The next ``data:`` event of an open event stream, parsed (comments skipped)."""
    while True:
        line = stream.readline()
        if not line:
            return None
        if line.startswith(b"data: "):
            return json.loads(line[6:])


def test_events_stream_latest_first_then_each_publish_and_close_on_stop():
    console = Console(["ana"], tokens={"ana": "t"})
    thread = ConsoleThread(console)
    try:
        thread.publish({"t": 1.0, "n": 1})
        assert wait_for(lambda: console.latest == {"t": 1.0, "n": 1})
        stream = urllib.request.urlopen(f"http://127.0.0.1:{thread.port}/op/ana/events?token=t", timeout=5)
        assert stream.headers["Content-Type"] == "text/event-stream"
        assert read_event(stream) == {"t": 1.0, "n": 1}
        for n in (2, 3, 4):
            thread.publish({"t": float(n), "n": n})
        assert [read_event(stream)["n"] for _ in range(3)] == [2, 3, 4]
    finally:
        thread.close()
    assert read_event(stream) is None  # the server ended the stream (a socket timeout would raise)


def test_keep_alive_comments(monkeypatch):
    monkeypatch.setattr(console_module, "KEEPALIVE_SECONDS", 0.1)
    with ConsoleThread(Console(["ana"], tokens={"ana": "t"})) as thread:
        with urllib.request.urlopen(f"http://127.0.0.1:{thread.port}/op/ana/events?token=t", timeout=5) as stream:
            lines = [stream.readline() for _ in range(4)]
    assert b": keep-alive\n" in lines


def test_an_address_in_use_is_an_execution_error():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(ExecutionError, match=f"127.0.0.1:{port}"):
            ConsoleThread(Console(["ana"]), "127.0.0.1", port)


def test_publish_refuses_what_browsers_cannot_parse():
    console = Console(["ana"])
    with pytest.raises(ValueError):
        console.publish({"t": float("nan")})
    assert console.latest is None


# --- what strangers on the network may send (tests/execution/test_console_attacks.py: on real processes) ---

@pytest.mark.parametrize("options", [{"max_connections": 0}, {"max_connections": True}, {"max_connections": 2.5},
                                     {"idle_timeout": 0}, {"idle_timeout": float("nan")}, {"idle_timeout": float("inf")},
                                     {"idle_timeout": "5"}, {"streams_per_operator": 0}])
def test_limits_are_checked(options):
    with pytest.raises(ValueError):
        Console(["ana"], **options)


def raw_connection(port, data=b""):
    conn = socket.create_connection(("127.0.0.1", port), timeout=5)
    if data:
        conn.sendall(data)
    return conn


def closed_within(conn, seconds):
    """True when the server closes ``conn`` within ``seconds`` (what it sends meanwhile is read)."""
    conn.settimeout(seconds)
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            if not conn.recv(65536):
                return True
    except socket.timeout:
        return False
    except OSError:
        return True
    return False


def open_stream(port, name="ana"):
    stream = urllib.request.urlopen(f"http://127.0.0.1:{port}/op/{name}/events?token={TOKENS[name]}", timeout=5)
    assert stream.readline() == b"retry: 1000\n"
    return stream


def test_a_newcomer_replaces_the_longest_idle_connection(served):
    console = served(max_connections=4, idle_timeout=30)
    idle = []
    for _ in range(10):
        idle.append(raw_connection(console.port))
        time.sleep(0.05)  # one after another (within one accept batch, none is set up enough to be replaced)
    try:
        assert wait_for(lambda: console.console.connections == 4)
        # The six oldest were closed to make room; the four newest are held.
        assert all(closed_within(conn, 2) for conn in idle[:6])
        assert not any(closed_within(conn, 0.2) for conn in idle[6:])
        assert request(console.url("ana"))[0] == 200  # the operator's page takes an idle one's place
        assert console.console.connections <= 4
    finally:
        for conn in idle:
            conn.close()


def test_a_console_full_of_streams_closes_newcomers_at_once(served):
    console = served(max_connections=2)
    console.publish({"t": 1.0})
    streams = [open_stream(console.port), open_stream(console.port, "bo")]
    try:
        assert wait_for(lambda: console.console.connections == 2)
        newcomer = raw_connection(console.port, b"GET /op/ana HTTP/1.1\r\n")
        assert closed_within(newcomer, 2)  # refused: nothing idle to replace
        newcomer.close()
        console.publish({"t": 2.0})
        assert [read_event(stream) for stream in streams] == [{"t": 1.0}, {"t": 1.0}]
        assert [read_event(stream) for stream in streams] == [{"t": 2.0}, {"t": 2.0}]
    finally:
        for stream in streams:
            stream.close()


def test_idle_half_sent_and_slow_bodies_are_closed_after_the_idle_timeout(served):
    console = served(idle_timeout=0.5)
    port = console.port
    silent, half = raw_connection(port), raw_connection(port, b"GET /op/ana?token=token-of-ana HTTP/1.1\r\nHost: x\r\n")
    started = time.monotonic()
    assert closed_within(silent, 3) and closed_within(half, 3)
    assert 0.4 < time.monotonic() - started < 3
    slow = raw_connection(port, f"POST /op/ana/confirm?token={TOKENS['ana']} HTTP/1.1\r\nHost: x\r\n"
                                "Content-Type: application/json\r\nContent-Length: 40\r\n\r\n{".encode())
    slow.settimeout(5)
    answer = slow.recv(4096)
    slow.close()
    assert answer.startswith(b"HTTP/1.1 408") and b"did not arrive within 0.5 s" in answer


def test_the_newest_streams_of_an_operator_replace_the_oldest(served):
    console = served(streams_per_operator=2)
    console.publish({"t": 1.0})
    first, second, other = open_stream(console.port), open_stream(console.port), open_stream(console.port, "bo")
    third = open_stream(console.port)
    try:
        lines = first.read().split(b"\n")  # to its end: the server closes the replaced stream
        assert b"event: replaced" in lines
        console.publish({"t": 2.0})
        for stream in (second, other, third):
            assert read_event(stream) == {"t": 1.0} and read_event(stream) == {"t": 2.0}
    finally:
        for stream in (first, second, other, third):
            stream.close()


def test_a_page_that_reads_nothing_is_dropped(served, monkeypatch):
    monkeypatch.setattr(console_module, "SEND_TIMEOUT", 0.3)
    console = served()
    reader = raw_connection(console.port, f"GET /op/ana/events?token={TOKENS['ana']} HTTP/1.1\r\nHost: x\r\n\r\n".encode())
    reader.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # it reads nothing: the server's buffer fills
    try:
        assert wait_for(lambda: console.console.connections == 1)
        big = {"t": 1.0, "pad": "x" * 200_000}
        assert wait_for(lambda: console.publish(big) or console.console.connections == 0, timeout=20)
        assert console.console._streams["ana"] == []
    finally:
        reader.close()


def send_raw(port, data):
    with raw_connection(port, data) as conn:
        answer = b""
        while chunk := conn.recv(65536):
            answer += chunk
    return answer


def test_malformed_requests_get_400_and_leave_no_traceback(served, caplog):
    caplog.set_level(logging.DEBUG)
    console = served(on_confirm=lambda *args: None)
    port, token = console.port, TOKENS["ana"].encode()
    deep = b"[" * 2000 + b"]" * 2000
    for data in [
        b"GET /op/ana HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer \xff\xfe\r\nConnection: close\r\n\r\n",
        b"GET /op/ana HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer " + token + b"\xe9\r\nConnection: close\r\n\r\n",
        b"GET /op/ana HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer\r\nConnection: close\r\n\r\n",
        b"POST /op/ana/confirm?token=" + token + b" HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: "
        + str(len(deep)).encode() + b"\r\nConnection: close\r\n\r\n" + deep,
        b"\x16\x03\x01\x00\xa5\x01\x00\x00\xa1\x03\x03\r\n\r\n",
        b"GET /op/\xff HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n",
    ]:
        answer = send_raw(port, data)
        assert answer.split(b" ")[1] == b"400", (data[:60], answer[:200])
    assert send_raw(port, b"GET /op/ana HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer " + token + b"\r\nConnection: close\r\n\r\n").startswith(b"HTTP/1.1 200")
    assert "Traceback" not in caplog.text and all(record.exc_info is None for record in caplog.records)
    assert all(record.levelno < logging.WARNING for record in caplog.records)  # the network's noise, not ours


def test_the_json_depth_scanner():
    assert console_module._nesting('{"robot": "[[[[[[", "segment": 1}') == 1
    assert console_module._nesting('{"a": "\\"[[["}') == 1
    assert console_module._nesting("[[[]], {}]") == 3
    assert console_module._parse_json(b'{"robot": "r1", "segment": 0}') == {"robot": "r1", "segment": 0}
    invalid = console_module._INVALID
    assert console_module._parse_json(b"[[[[[1]]]]]") is invalid and console_module._parse_json(b'"\xff"') is invalid
    assert console_module._parse_json(b"null") is None and console_module._parse_json(b"{nope") is invalid


@pytest.mark.parametrize("debug", [False, True])
def test_a_failing_callback_is_one_log_line(served, caplog, monkeypatch, debug):
    def on_confirm(*args):
        raise RuntimeError("controller bug")

    if debug:
        monkeypatch.setenv("ATTNPLAN_DEBUG", "1")
    else:
        monkeypatch.delenv("ATTNPLAN_DEBUG", raising=False)
    console = served(on_confirm=on_confirm)
    status, body = post_json(f"http://127.0.0.1:{console.port}/op/ana", "/confirm", {"robot": "r1", "segment": 0}, TOKENS["ana"])
    assert status == 500 and "Traceback" not in body and "controller bug" not in body
    (record,) = [r for r in caplog.records if r.name == "attnplan.execution.console"]
    assert "RuntimeError: controller bug" in record.getMessage()
    assert (record.exc_info is not None) == debug


# --- in headless Chromium -------------------------------------------------------------------

def open_page(browser, url, *, viewport=(1200, 800)):
    """A page in a fresh context (its own connections: Chromium allows 6 per host) that may only
    reach 127.0.0.1; returns (context, page, foreign requests, page errors)."""
    context = browser.new_context(viewport={"width": viewport[0], "height": viewport[1]})
    foreign, errors = [], []

    def route(route):
        if urlsplit(route.request.url).hostname == "127.0.0.1":
            route.continue_()
        else:
            foreign.append(route.request.url)
            route.abort()

    context.route("**/*", route)
    page = context.new_page()
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    # Chromium logs every 4xx answer as a console error; those are expected (a refusal is a 409).
    page.on("console", lambda message: errors.append(message.text)
            if message.type == "error" and not message.text.startswith("Failed to load resource") else None)
    page.goto(url)
    return context, page, foreign, errors


def test_page_shows_the_snapshot_with_no_network(served, browser):
    console = served()
    console.publish(small_snapshot(alarms=True))
    context, page, foreign, errors = open_page(browser, console.url("ana"))
    try:
        page.wait_for_function("() => window.consoleEvents >= 1", timeout=10_000)
        page.wait_for_selector("#status.live", timeout=10_000)
        watch = page.inner_text("#watch")
        confirm = page.inner_text("#confirm")
        alarms = page.locator("#alarms .alarm").all_inner_texts()
        next_ = page.inner_text("#next")
        lanes = page.locator("#lanes svg .lane").count()
        role = page.get_attribute("#alarms", "role")
        operator_name = page.inner_text("#operator")
    finally:
        context.close()
    assert foreign == [] and errors == []
    assert "r1" in watch and "segment 1" in watch and "drone" in watch
    assert confirm == "Confirm: I'm watching r2"
    assert len(alarms) == 1 and "r7" in alarms[0] and role == "alert"
    assert "r3" in next_ and "segment 1" in next_
    assert lanes == 4 and operator_name == "ana"


def test_confirm_button_calls_back_once_and_shows_the_refusal(served, browser):
    calls = []

    def on_confirm(name, robot_name, segment):
        calls.append((name, robot_name, segment))
        return "r2 is not at its segment yet"

    console = served(on_confirm=on_confirm)
    console.publish(small_snapshot())
    context, page, foreign, errors = open_page(browser, console.url("ana"))
    try:
        page.wait_for_selector("#confirm-panel:not([hidden])", timeout=10_000)
        page.dblclick("#confirm")  # the second click meets a disabled button
        page.wait_for_selector("#confirm-answer.refused", timeout=10_000)
        answer = page.inner_text("#confirm-answer")
        disabled = page.is_disabled("#confirm")
    finally:
        context.close()
    assert calls == [("ana", "r2", 1)]
    assert "r2 is not at its segment yet" in answer and disabled
    assert foreign == [] and errors == []


def test_alarm_appears_and_disappears(served, browser):
    console = served()
    console.publish(small_snapshot())
    context, page, _, errors = open_page(browser, console.url("bo"))
    try:
        page.wait_for_function("() => window.consoleEvents >= 1", timeout=10_000)
        assert page.locator("#alarms .alarm").count() == 0
        console.publish(small_snapshot(alarms=True))
        page.wait_for_selector("#alarms .alarm", timeout=5_000)
        text = page.inner_text("#alarms .alarm")
        console.publish(small_snapshot(done=True))
        page.wait_for_selector("#alarms .alarm", state="detached", timeout=5_000)
        page.wait_for_selector("#complete:not([hidden])", timeout=5_000)
    finally:
        context.close()
    assert "r7" in text and "stalled" in text
    assert errors == []


def test_page_reconnects_after_a_restart(served, browser):
    console = served()
    console.publish(small_snapshot())
    context, page, _, errors = open_page(browser, console.url("ana"))
    try:
        page.wait_for_selector("#status.live", timeout=10_000)
        console.run(console.console.stop())
        page.wait_for_selector("#status.disconnected", timeout=10_000)
        console.run(console.console.start("127.0.0.1", console.port))
        page.wait_for_function("() => window.consoleEvents >= 2", timeout=10_000)  # latest, sent again on reconnect
        page.wait_for_selector("#status.live", timeout=10_000)
    finally:
        context.close()


def test_a_replaced_page_says_so_and_stops_reconnecting(served, browser):
    console = served(streams_per_operator=1)
    console.publish(small_snapshot())
    old = open_page(browser, console.url("ana"))
    try:
        old[1].wait_for_selector("#status.live", timeout=10_000)
        new = open_page(browser, console.url("ana"))
        try:
            new[1].wait_for_selector("#status.live", timeout=10_000)
            old[1].wait_for_selector("#status.replaced", timeout=10_000)
            old[1].wait_for_timeout(1500)  # past the browser's retry (1 s): it has not taken the stream back
            assert new[1].get_attribute("#status", "class") == "live"
            assert old[1].get_attribute("#status", "class") == "replaced"
            assert len(console.console._streams["ana"]) == 1
        finally:
            new[0].close()
    finally:
        old[0].close()
    assert old[2] == [] and old[3] == [] and new[2] == [] and new[3] == []


def realistic_snapshot():
    """Twelve robots in the middle of a mission: ana watches r4, must confirm r9, r7 stalled."""
    drones, kinds = {"r1", "r4", "r6", "r9", "r11"}, {}
    rows = []
    layout = [  # name, length, position, state, segments, in_segment
        ("r1", 48, 30.5, "moving", [[8, 13], [36, 41]], None),
        ("r2", 36, 36.0, "done", [[14, 19]], None),
        ("r3", 52, 21.0, "waiting", [[21, 27], [44, 48]], None),
        ("r4", 44, 17.2, "supervised", [[6, 10], [15, 21], [33, 37]], 1),
        ("r5", 40, 9.8, "moving", [[18, 24]], None),
        ("r6", 50, 41.0, "moving", [[12, 16], [28, 33]], None),
        ("r7", 38, 22.4, "stalled", [[25, 30]], None),
        ("r8", 46, 33.0, "supervised", [[30, 36]], 0),
        ("r9", 42, 26.0, "confirming", [[9, 13], [26, 31]], None),
        ("r10", 34, 4.1, "moving", [[11, 15], [24, 28]], None),
        ("r11", 54, 13.6, "moving", [[20, 25], [40, 46]], None),
        ("r12", 30, 27.9, "moving", [[6, 9], [18, 22]], None),
    ]
    for name, length, position, state, segments, inside in layout:
        kinds[name] = "drone" if name in drones else "rover"
        rows.append(robot(name, float(length), position, state, segments, inside, kinds[name]))
    return {
        "t": 84.3, "wall": time.time(), "event": "r9 reached segment 1: waiting for ana's confirmation", "done": False,
        "robots": rows,
        "operators": [
            operator("ana", watching={"robot": "r4", "segment": 1, "left": 3.8},
                     pending={"robot": "r9", "segment": 1, "deadline_in": 7.5},
                     next_={"robot": "r11", "segment": 0, "in": 16.2}, skills=["drone"]),
            operator("bo", watching={"robot": "r8", "segment": 0, "left": 2.9},
                     next_={"robot": "r3", "segment": 0, "in": 5.0}, skills=["rover"]),
            operator("cy", on_shift=False),
        ],
        "alarms": [{"robot": "r7", "kind": "stalled", "text": "r7 has not moved for 6 s"}],
    }


def test_screenshot_of_an_operator_page(served, browser, tmp_path):
    from PIL import Image

    console = served(operators=("ana", "bo", "cy"), tokens={"ana": "a", "bo": "b", "cy": "c"})
    console.publish(realistic_snapshot())
    shot = tmp_path / "console.png"
    context, page, foreign, errors = open_page(browser, console.url("ana"), viewport=(1200, 800))
    try:
        page.wait_for_selector("#status.live", timeout=10_000)
        page.wait_for_selector("#alarms .alarm", timeout=10_000)
        page.screenshot(path=str(shot))
    finally:
        context.close()
    assert foreign == [] and errors == []
    with Image.open(shot) as image:
        assert image.size == (1200, 800)
    if os.environ.get("ATTNPLAN_UPDATE_SCREENSHOTS") == "1":
        FIGURE.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(shot, FIGURE)
