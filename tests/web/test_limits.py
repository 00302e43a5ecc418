"""The web view's listener limits: connections in all and per peer, the header, idle and
slow-reader timeouts, and malformed requests answered 4xx, logged once per kind and counted."""

from __future__ import annotations

import asyncio
import os
import socket
import time
from pathlib import Path

import pytest

from tests.web.conftest import FakeControl
from trackd.web.options import WebOptions
from trackd.web.server import WebView
from trackd.web.token import TOKEN_HEADER, TokenFile


@pytest.fixture
async def make_view(tmp_path: Path):
    made: list[WebView] = []

    async def make(**options) -> WebView:
        control = FakeControl()
        view = WebView(WebOptions(port=0, **options), TokenFile(tmp_path / f"web{len(made)}.token", os.getegid(), ""),
                       control=control, estop=control.estop, clock=time.monotonic)
        await view.start()
        view.fake = control  # type: ignore[attr-defined]
        made.append(view)
        return view

    yield make
    for view in made:
        await view.close()


async def _exchange(view: WebView, raw: bytes) -> bytes:
    reader, writer = await asyncio.open_connection("127.0.0.1", view.port)
    writer.write(raw)
    try:
        return await asyncio.wait_for(reader.read(), 5)
    finally:
        writer.close()


async def _closed(sock: socket.socket, within_s: float = 10.0) -> bytes | None:
    """What the server sent before closing ``sock``; None if it still holds it after ``within_s``."""
    sock.setblocking(False)
    got = b""
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            data = sock.recv(65536)
        except BlockingIOError:
            await asyncio.sleep(0.02)
            continue
        except ConnectionResetError:
            return got
        if not data:
            return got
        got += data
    return None


def _connect(view: WebView) -> socket.socket:
    return socket.create_connection(("127.0.0.1", view.port))


@pytest.fixture
def logged(monkeypatch):
    from trackd.web import limits, server

    calls: list[tuple[str, str, dict]] = []
    for module in (limits, server):
        for level in ("warning", "error", "exception"):
            monkeypatch.setattr(module.log, level, lambda msg, _l=level, **kw: calls.append((_l, msg, kw)))
    return calls


async def test_a_non_ascii_token_is_refused_401_not_a_traceback(make_view, logged):
    view = await make_view()
    raw = (f"POST /api/estop HTTP/1.1\r\nHost: 127.0.0.1:{view.port}\r\n".encode() + TOKEN_HEADER.encode()
           + b": \xc3\xa9\xff\r\nContent-Length: 0\r\nConnection: close\r\n\r\n")
    for _ in range(3):
        answer = await _exchange(view, raw)
        assert answer.startswith(b"HTTP/1.1 401") and b"not printable ASCII" in answer
    assert not view.fake.latched and view.stats()["refused_token"] == 3
    assert view.stats()["handler_errors"] == 0 and not any(kw.get("exc_info") for _, _, kw in logged)


@pytest.mark.parametrize("headers, kind", [
    (b"Host: 127.0.0.1\r\nHost: evil.example\r\n", "duplicate_host"),
    (b"", "missing_host"),
    (b"Host: 127.0.0.1\r\nX: \x01\x02\r\n", None),
])
async def test_a_malformed_request_is_a_400_logged_once_per_kind_and_counted(make_view, logged, headers, kind):
    view = await make_view()
    for _ in range(4):
        answer = await _exchange(view, b"GET /api/status HTTP/1.1\r\n" + headers + b"\r\n")
        assert answer.startswith((b"HTTP/1.0 400", b"HTTP/1.1 400")), answer[:40]
    stats = view.stats()
    assert stats["bad_requests"] == 4
    if kind is not None:
        assert stats[f"bad_request_{kind}"] == 4
    warnings = [kw for level, msg, kw in logged if "malformed request" in msg]
    assert len(warnings) == 1 and (kind is None or warnings[0]["kind"] == kind)
    assert not any(kw.get("exc_info") for _, _, kw in logged)


async def test_a_request_line_that_is_not_http_is_a_400_without_a_traceback(make_view, logged):
    view = await make_view()
    for raw in (b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03" + b"\x00" * 64, b"GET /" + b"a" * 20000 + b" HTTP/1.1\r\n\r\n"):
        answer = await _exchange(view, raw)
        assert answer.startswith((b"HTTP/1.0 400", b"HTTP/1.1 400")) or answer == b""
    assert not any(kw.get("exc_info") for _, _, kw in logged)


async def test_a_bug_behind_a_route_is_a_500_logged_once_with_its_traceback_then_counted(make_view, logged):
    view = await make_view()

    def broken() -> dict:
        raise RuntimeError("status broke")

    view.fake.status = broken  # type: ignore[method-assign]
    for _ in range(3):
        answer = await _exchange(view, b"GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
        assert answer.startswith(b"HTTP/1.1 500") and b"RuntimeError" in answer
    assert view.stats()["handler_errors"] == 3
    assert len([kw for level, _, kw in logged if level == "error" and kw.get("exc_info")]) == 1


async def test_connections_past_max_connections_are_answered_503_and_closed(make_view):
    view = await make_view(max_connections=9, max_connections_per_peer=9)
    held = [_connect(view) for _ in range(9)]
    await asyncio.sleep(0.1)
    extra = _connect(view)
    answer = await _closed(extra)
    assert answer is not None and answer.startswith(b"HTTP/1.1 503") and b"9 connections open" in answer
    assert view.stats()["refused_full"] == 1 and view.stats()["connections_open"] == 9
    for sock in held:
        sock.close()
    # Their slots come back: a page can be served again.
    answer = await _exchange(view, b"GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
    assert answer.startswith(b"HTTP/1.1 200")
    extra.close()


async def test_one_peer_gets_at_most_max_connections_per_peer(make_view):
    view = await make_view(max_connections=20, max_connections_per_peer=2)
    held = [_connect(view) for _ in range(2)]
    await asyncio.sleep(0.1)
    answer = await _closed(_connect(view))
    assert answer is not None and b"2 connections open from 127.0.0.1" in answer
    assert view.stats()["refused_peer_full"] == 1
    for sock in held:
        sock.close()


async def test_a_connection_that_sends_no_request_loses_its_slot_after_the_header_timeout(make_view):
    view = await make_view(header_timeout_s=0.2)
    silent, slow = _connect(view), _connect(view)
    slow.sendall(b"GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # never the blank line
    assert await _closed(silent) is not None and await _closed(slow) is not None
    assert view.stats()["closed_header_timeout"] == 2 and view.stats()["connections_open"] == 0


async def test_an_idle_keep_alive_connection_is_closed_after_the_idle_timeout(make_view):
    view = await make_view(idle_timeout_s=0.2)
    sock = _connect(view)
    sock.sendall(b"GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
    answer = await _closed(sock)
    assert answer is not None and answer.startswith(b"HTTP/1.1 200")
    assert view.stats()["closed_idle"] == 1
    sock.close()


async def test_a_client_that_never_reads_its_answers_loses_its_slot(make_view):
    view = await make_view(request_timeout_s=0.3)
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", view.port))
    # Pipelined requests for the page's script, none of the answers read: they pile up.
    sock.sendall(b"GET /app.js HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n" * 200)
    await asyncio.sleep(0.1)
    for _ in range(200):
        if not view.stats()["connections_open"]:
            break
        await asyncio.sleep(0.05)
    assert view.stats()["closed_slow"] == 1 and view.stats()["connections_open"] == 0, {k: v for k, v in view.stats().items() if v}
    sock.close()


async def test_a_page_stream_is_never_closed_as_idle(make_view):
    from tests.web.test_server import _read_event

    view = await make_view(idle_timeout_s=0.1, header_timeout_s=0.1, request_timeout_s=0.1)
    reader, writer = await asyncio.open_connection("127.0.0.1", view.port)
    writer.write(f"GET /events HTTP/1.1\r\nHost: 127.0.0.1:{view.port}\r\n\r\n".encode())
    await asyncio.wait_for(_read_event(reader), 5)
    for _ in range(10):
        await asyncio.sleep(0.1)
        view.publish()
        frame = await asyncio.wait_for(_read_event(reader), 5)
        assert frame["type"] == "frame"
    stats = view.stats()
    assert stats["closed_idle"] == stats["closed_slow"] == stats["closed_header_timeout"] == 0
    writer.close()


async def test_the_view_claims_its_connections_from_the_descriptor_budget(make_view, monkeypatch):
    from trackd.runtime import fds

    budget = fds.FdBudget()
    budget._room = 2 * (32 + 10)  # the view may take half: room for 10 beyond the backlog
    monkeypatch.setattr("trackd.web.server.BUDGET", budget)
    view = await make_view(max_connections=64)
    assert view.connections.limits.max_connections == 10
    await view.close()
    assert budget._claims == {}


def test_limits_that_cannot_serve_a_page_are_refused_by_config_check():
    problems = dict(WebOptions(max_connections=8, max_clients=8, max_connections_per_peer=9).check())
    assert "more than max_clients (8)" in problems["max_connections"]
    assert "at most max_connections (8)" in problems["max_connections_per_peer"]
    assert WebOptions().check() == []


def test_the_web_view_never_takes_more_than_half_the_budget_from_the_control_socket():
    from trackd.runtime import fds

    budget = fds.FdBudget()
    budget._room = 100
    web, control = object(), object()
    assert budget.claim(web, "web view", 96, share=0.5) == 50
    assert budget.claim(control, "control socket", 256) == 50
    budget.release(web)
    assert budget.claim(control, "control socket", 256) == 100
