"""The web view's server: who may view, who may control, and what a slow page costs."""

from __future__ import annotations

import asyncio
import json
import socket
import time

import aiohttp

from trackd.web.token import TOKEN_HEADER


def _url(view, path: str) -> str:
    return f"http://127.0.0.1:{view.port}{path}"


async def _post(view, path: str, headers: dict[str, str] | None = None, body: object = None) -> tuple[int, dict]:
    async with aiohttp.ClientSession() as session:
        async with session.post(_url(view, path), headers=headers or {}, json=body) as r:
            return r.status, json.loads(await r.text())


async def test_viewing_needs_no_token(view):
    async with aiohttp.ClientSession() as session:
        async with session.get(_url(view, "/")) as r:
            assert r.status == 200 and "E-STOP" in await r.text()
            assert "frame-ancestors 'none'" in r.headers["Content-Security-Policy"]
        async with session.get(_url(view, "/api/status")) as r:
            assert (await r.json())["estop"] == {"latched": False, "reason": None}


async def test_an_estop_without_the_token_is_refused_and_latches_nothing(view):
    status, body = await _post(view, "/api/estop")
    assert status == 401 and "X-Trackd-Token" in body["error"] and "web.token" in body["error"]
    status, _ = await _post(view, "/api/estop", {TOKEN_HEADER: "guess"})
    assert status == 401
    assert not view.fake.latched
    assert view.stats()["refused_token"] == 2


async def test_an_estop_with_the_token_latches_before_the_answer(view):
    status, body = await _post(view, "/api/estop", {TOKEN_HEADER: view.token.token})
    assert status == 200 and body["estop"]["latched"] is True and view.fake.latched


async def test_an_estop_with_a_body_that_is_not_json_still_latches(view):
    async with aiohttp.ClientSession() as session:
        async with session.post(_url(view, "/api/estop"), headers={TOKEN_HEADER: view.token.token}, data=b"\xff{") as r:
            assert r.status == 200
    assert view.fake.latched


async def test_a_request_from_another_origin_is_refused_even_with_the_token(view):
    token = {TOKEN_HEADER: view.token.token}
    status, body = await _post(view, "/api/estop", {**token, "Origin": "http://evil.example"})
    assert status == 403 and "evil.example" in body["error"]
    status, _ = await _post(view, "/api/estop", {**token, "Sec-Fetch-Site": "cross-site"})
    assert status == 403
    assert not view.fake.latched and view.stats()["refused_origin"] == 2
    # The page's own origin passes.
    status, _ = await _post(view, "/api/estop", {**token, "Origin": f"http://127.0.0.1:{view.port}", "Sec-Fetch-Site": "same-origin"})
    assert status == 200 and view.fake.latched


async def test_a_rebound_host_name_is_refused_for_viewing_and_control(view):
    # A page on evil.example whose name now resolves to 127.0.0.1 sends Host: evil.example.
    async with aiohttp.ClientSession() as session:
        async with session.get(_url(view, "/events"), headers={"Host": f"evil.example:{view.port}"}) as r:
            assert r.status == 403
    status, _ = await _post(view, "/api/estop", {TOKEN_HEADER: view.token.token, "Host": "evil.example"})
    assert status == 403 and not view.fake.latched and view.stats()["refused_host"] == 2


async def test_each_refusal_is_logged_once_per_peer_and_counted(view, monkeypatch):
    from trackd.web import guard

    logged = []
    monkeypatch.setattr(guard.log, "warning", lambda *a, **k: logged.append(k))
    for _ in range(3):
        await _post(view, "/api/resume")
    assert [entry["reason"] for entry in logged] == ["token"] and logged[0]["peer"] == "127.0.0.1"
    assert view.stats()["refused_token"] == 3


async def test_resume_and_mode_go_to_the_daemon_and_its_refusal_comes_back(view):
    token = {TOKEN_HEADER: view.token.token}
    status, body = await _post(view, "/api/resume", token)
    assert status == 409 and body["error"] == "no e-stop is latched"
    status, _ = await _post(view, "/api/mode", token, {"mode": "hold"})
    assert status == 200 and view.fake.modes == ["hold"]
    status, body = await _post(view, "/api/mode", token, {"mode": "fly"})
    assert status == 400 and "auto, teleop, hold" in body["error"] and view.fake.modes == ["hold"]


async def _read_event(reader: asyncio.StreamReader) -> dict:
    while True:
        line = await reader.readline()
        if line.startswith(b"data: "):
            return json.loads(line[6:])


async def test_a_page_gets_the_history_then_frames(view):
    from trackd.model.records import Tick

    view.write(Tick(1.0, 1, "mobility", [1.0, 2.0, 3.0, 40.0], [0.0] * 4, 4, 5, "teleop"))
    view.publish()  # nobody watching: only the history grows
    reader, writer = await asyncio.open_connection("127.0.0.1", view.port)
    writer.write(f"GET /events HTTP/1.1\r\nHost: 127.0.0.1:{view.port}\r\n\r\n".encode())
    init = await asyncio.wait_for(_read_event(reader), 5)
    assert init["type"] == "init" and init["ticks"] == [[1.0, 1, 1.0, 2.0, 3.0, 40.0, 4, 5, "teleop", "mobility"]]
    view.write(Tick(1.1, 2, "mobility", [1.5, 2.0, 3.0, 39.0], [0.0] * 4, 4, 5, "teleop"))
    view.publish()
    frame = await asyncio.wait_for(_read_event(reader), 5)
    assert frame["type"] == "frame" and [t[1] for t in frame["ticks"]] == [2] and frame["status"]["estop"]["latched"] is False
    writer.close()


async def test_a_page_that_stops_reading_is_dropped_and_never_holds_the_loop(view):
    # A client that connects, asks for the stream and then reads nothing (a tiny receive buffer
    # so the kernel cannot hide it). The loop must keep its pace while frames pile up for it.
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", view.port))
    sock.sendall(f"GET /events HTTP/1.1\r\nHost: 127.0.0.1:{view.port}\r\n\r\n".encode())
    sock.setblocking(False)
    for _ in range(100):
        if len(view.clients):
            break
        await asyncio.sleep(0.01)
    assert len(view.clients) == 1
    big = b"data: " + b"x" * 65536 + b"\n\n"
    worst_gap, last = 0.0, time.perf_counter()
    for _ in range(2000):
        view.clients.broadcast(big)
        await asyncio.sleep(0.001)
        now = time.perf_counter()
        worst_gap, last = max(worst_gap, now - last), now
        if not len(view.clients):
            break
    assert not len(view.clients) and view.stats()["dropped_slow"] == 1
    # One 1 ms sleep per round: a page awaited by the loop would show as a gap of a whole
    # send timeout (0.5 s here) or more.
    assert worst_gap < 0.4, worst_gap
    sock.close()


async def test_pages_beyond_max_clients_are_answered_busy(view):
    view.clients.max_clients = 1
    reader, writer = await asyncio.open_connection("127.0.0.1", view.port)
    writer.write(f"GET /events HTTP/1.1\r\nHost: 127.0.0.1:{view.port}\r\n\r\n".encode())
    await asyncio.wait_for(_read_event(reader), 5)
    async with aiohttp.ClientSession() as session:
        async with session.get(_url(view, "/events")) as r:
            assert r.status == 503
    writer.close()


async def test_closing_the_view_ends_its_streams_and_removes_the_token(tmp_path):
    import os

    from tests.web.conftest import FakeControl
    from trackd.web.options import WebOptions
    from trackd.web.server import WebView
    from trackd.web.token import TokenFile

    control = FakeControl()
    view = WebView(WebOptions(port=0), TokenFile(tmp_path / "web.token", os.getegid(), ""), control=control,
                   estop=control.estop, clock=time.monotonic)
    await view.start()
    reader, writer = await asyncio.open_connection("127.0.0.1", view.port)
    writer.write(f"GET /events HTTP/1.1\r\nHost: 127.0.0.1:{view.port}\r\n\r\n".encode())
    await asyncio.wait_for(_read_event(reader), 5)
    started = time.perf_counter()
    await asyncio.wait_for(view.close(), 5)
    assert time.perf_counter() - started < 2.0 and not (tmp_path / "web.token").exists()
    writer.close()


async def test_a_port_in_use_is_one_line_naming_the_setting(tmp_path, view):
    import os

    import pytest

    from trackd.errors import TrackdError
    from trackd.web.options import WebOptions
    from trackd.web.server import WebView
    from trackd.web.token import TokenFile

    other = WebView(WebOptions(port=view.port), TokenFile(tmp_path / "other.token", os.getegid(), ""), clock=time.monotonic)
    with pytest.raises(TrackdError, match=rf"cannot listen on 127.0.0.1:{view.port}: Address already in use; choose another \[log.options.web\] port"):
        await other.start()
    assert not (tmp_path / "other.token").exists()


def test_a_status_with_nan_in_it_still_makes_a_frame_the_page_can_parse():
    from trackd.web.server import status_snapshot

    snapshot = status_snapshot({"tasks": {"imu": {"rate_hz": float("nan"), "target_hz": 30.0, "overruns": 0}},
                                "policy": {"name": "lstm", "latency_ms": float("inf")}, "mode": "auto"})
    text = json.dumps(snapshot, allow_nan=False)
    assert json.loads(text)["tasks"]["imu"]["rate_hz"] is None and snapshot["policy"]["latency_ms"] is None


async def test_a_page_whose_socket_stalls_is_dropped_after_the_send_timeout(view):
    view.clients.queue_frames = 10_000  # its queue never fills: the send timeout must drop it
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", view.port))
    sock.sendall(f"GET /events HTTP/1.1\r\nHost: 127.0.0.1:{view.port}\r\n\r\n".encode())
    for _ in range(100):
        if len(view.clients):
            break
        await asyncio.sleep(0.01)
    (client,) = view.clients.active
    started = time.perf_counter()
    while len(view.clients) and time.perf_counter() - started < 20:
        view.clients.broadcast(b"data: " + b"y" * 262144 + b"\n\n")
        await asyncio.sleep(0.05)
    assert not len(view.clients) and client.reason == "a frame took over 0.5 s to send"
    assert view.stats()["dropped_slow"] == 1
    sock.close()
