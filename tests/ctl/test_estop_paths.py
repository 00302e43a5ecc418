"""The e-stop cannot be blocked: the datagram socket, trackctl's retries, requests too long or
broken to parse, a daemon out of file descriptors, a crowded socket, and shutdown."""

from __future__ import annotations

import json
import logging
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from trackd.cli.trackctl import main
from trackd.ctl.client import ControlClient
from trackd.ctl.estop_client import send_estop
from trackd.ctl.protocol import E_FORBIDDEN, encode_request

from .conftest import ServedDaemon
from .test_control_server import (
    NOBODY,
    needs_root,
    raw_connection,
    read_all,
    still_serves,
)

REPO = Path(__file__).resolve().parents[2]


def datagram(path: str, payload: bytes, *, bound: bool = True, timeout: float = 2.0) -> dict | None:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        if bound:
            sock.bind("")
        sock.settimeout(timeout)
        sock.sendto(payload, path)
        return json.loads(sock.recv(4096)) if bound else None
    finally:
        sock.close()


def estops(daemon: ServedDaemon) -> list[str]:
    return [reason for cmd, reason in daemon.target.calls if cmd == "estop"]


# -- the datagram socket ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (encode_request("estop", {"reason": "from a script"}), "from a script"),
        (b'{"reason": "json reason"}', "json reason"),
        (b"plain text\n", "plain text"),
        (b"", "e-stop datagram"),
        (b"\xff\xfe not utf-8 {", "\ufffd\ufffd not utf-8 {"),
        (encode_request("status"), "e-stop datagram"),  # any datagram at all is an e-stop
        (b"x" * 9000, "x" * 200),
    ],
)
def test_any_datagram_latches_the_estop_and_is_answered(served: ServedDaemon, payload: bytes, reason: str) -> None:
    answer = datagram(str(served.server.estop_path), payload)
    assert answer is not None and answer["ok"] and answer["result"]["latched"]
    assert estops(served) == [reason]
    assert served.server.counters["estop_datagrams"] == 1


def test_an_unbound_sender_still_latches(served: ServedDaemon) -> None:
    datagram(str(served.server.estop_path), b"fire and forget", bound=False)
    deadline = time.monotonic() + 2
    while not estops(served) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert estops(served) == ["fire and forget"]


def test_the_estop_socket_has_the_control_sockets_mode_and_group_and_goes_at_close(socket_dir: Path) -> None:
    with ServedDaemon(socket_dir) as daemon:
        path = daemon.server.estop_path
        assert path == socket_dir / "estop.sock"
        st = os.stat(path)
        assert oct(st.st_mode & 0o777) == oct(0o660) and st.st_gid == os.getegid()
    assert not path.exists()


@needs_root
def test_a_datagram_from_a_forbidden_peer_is_refused_answered_and_counted(socket_dir: Path) -> None:
    with ServedDaemon(socket_dir, mode=0o666) as daemon:
        read_end, write_end = os.pipe()
        pid = os.fork()
        if pid == 0:
            outcome = "crashed"
            try:
                os.setgroups([])
                os.setgid(NOBODY)
                os.setuid(NOBODY)
                outcome = json.dumps(datagram(str(daemon.server.estop_path), b"let me stop it"))
            finally:
                os.write(write_end, outcome.encode())
                os._exit(0)
        os.close(write_end)
        os.waitpid(pid, 0)
        with os.fdopen(read_end, "rb") as pipe:
            answer = json.loads(pipe.read())
        assert answer["ok"] is False and answer["error"]["code"] == E_FORBIDDEN and f"uid {NOBODY}" in answer["error"]["message"]
        assert estops(daemon) == []
        assert daemon.server.counters["estop_refused_peers"] == 1
        assert daemon.server.counters["estop_datagrams"] == 0


def test_passed_descriptors_are_closed_not_kept(served: ServedDaemon) -> None:
    before = len(os.listdir("/proc/self/fd"))
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("")
    sock.settimeout(2)
    files = [os.open("/dev/null", os.O_RDONLY) for _ in range(8)]
    for _ in range(20):
        sock.sendmsg([b"with fds"], [(socket.SOL_SOCKET, socket.SCM_RIGHTS, bytes(memoryview(bytearray().join(
            f.to_bytes(4, sys.byteorder) for f in files))))], 0, str(served.server.estop_path))
        assert json.loads(sock.recv(4096))["ok"]
    for f in files:
        os.close(f)
    sock.close()
    assert len(os.listdir("/proc/self/fd")) <= before  # the server (this process) kept none


def test_a_datagram_and_status_flood_does_not_starve_trackctls_estop(served: ServedDaemon) -> None:
    stop = threading.Event()

    def flood_datagrams() -> None:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.setblocking(False)
        while not stop.is_set():
            try:
                sock.sendto(b"noise", str(served.server.estop_path))
            except BlockingIOError:
                time.sleep(0)
        sock.close()

    def flood_status() -> None:
        with ControlClient(served.path) as client:
            while not stop.is_set():
                client.request("status")

    threads = [threading.Thread(target=f) for f in (flood_datagrams, flood_datagrams, flood_status, flood_status)]
    for t in threads:
        t.start()
    try:
        time.sleep(0.2)
        for _ in range(5):
            assert send_estop(served.path, "under a flood", timeout_s=3.0)["latched"]
    finally:
        stop.set()
        for t in threads:
            t.join(5)
    # Each wake-up latches once, with its first datagram's reason, and answers every sender.
    assert estops(served) and served.server.counters["estop_datagrams"] >= 5


# -- trackctl estop: both paths, retried -------------------------------------------------------


def _stuck_sockets(directory: Path) -> list[socket.socket]:
    """A control socket whose backlog is full and an e-stop socket whose queue is full: what a
    connect() loop and a datagram flood leave; nothing ever reads either."""
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(str(directory / "ctl.sock"))
    listener.listen(0)
    held = [listener]
    for _ in range(64):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.setblocking(False)
        try:
            s.connect(str(directory / "ctl.sock"))
        except BlockingIOError:
            s.close()
            break
        held.append(s)
    receiver = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    receiver.bind(str(directory / "estop.sock"))
    held.append(receiver)
    sender = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sender.setblocking(False)
    while True:
        try:
            sender.sendto(b"x", str(directory / "estop.sock"))
        except BlockingIOError:
            break
    held.append(sender)
    return held


def test_trackctl_estop_retries_on_eagain_until_its_timeout_then_exits_3_with_one_line(
        socket_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    held = _stuck_sockets(socket_dir)
    try:
        start = time.monotonic()
        assert main(["--socket", str(socket_dir / "ctl.sock"), "--timeout", "0.5", "estop"]) == 3
        elapsed = time.monotonic() - start
    finally:
        for s in held:
            s.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not confirmed within 0.5 s" in err[0] and "EAGAIN" in err[0], err
    assert elapsed >= 0.45  # it kept trying, rather than failing at the first EAGAIN


def test_trackctl_estop_gets_through_once_the_daemon_is_there(socket_dir: Path) -> None:
    daemon = ServedDaemon(socket_dir)
    starter = threading.Timer(0.3, daemon.__enter__)
    starter.start()
    try:
        assert main(["--socket", daemon.path, "--timeout", "5", "estop", "early"]) == 0
    finally:
        starter.join()
        daemon.__exit__(None, None, None)
    assert "early" in estops(daemon)


def test_trackctl_falls_back_to_the_stream_socket_without_an_estop_socket(served: ServedDaemon) -> None:
    os.unlink(served.server.estop_path)  # e.g. a daemon from before the e-stop socket
    assert main(["--socket", served.path, "--timeout", "2", "estop", "by stream"]) == 0
    assert estops(served) == ["by stream"]


def test_trackctl_shortens_a_long_reason_and_it_latches(served: ServedDaemon, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--socket", served.path, "estop", "r" * 5000]) == 0
    assert estops(served) == ["r" * 200]


# -- stream requests that cannot be parsed but are e-stops -----------------------------------


@pytest.mark.parametrize(
    "payload",
    [
        b'{"v": 1, "cmd": "estop", "args": {"reason": "' + b"r" * 5000 + b'"}}\n',  # the 5,000 characters
        b'{"args": {"reason": "' + b"r" * 5000 + b'"}, "cmd": "estop"}\n',  # the mark after the limit
        b'{"v": 1, "cmd": "estop", "args": {"reason": NaN}}\n',
        b'{"cmd": "estop", "args": {"reason": "half',  # cut off by the end of the connection
    ],
)
def test_an_estop_request_that_cannot_be_parsed_still_latches(served: ServedDaemon, payload: bytes) -> None:
    sock = raw_connection(served.path)
    sock.sendall(payload)
    sock.shutdown(socket.SHUT_WR)
    responses = read_all(sock)
    assert responses[0]["ok"] and responses[0]["result"]["latched"]
    assert len(estops(served)) == 1
    assert still_serves(served.path)


def test_an_estop_cut_off_by_the_request_timeout_still_latches(served: ServedDaemon) -> None:
    sock = raw_connection(served.path)
    sock.sendall(b'{"v": 1, "cmd": "estop", "args": {"reason": "slow')
    responses = read_all(sock)  # request_timeout_s later
    assert responses[0]["ok"] and estops(served) == ["slow"]


def test_an_oversize_request_that_is_not_an_estop_is_still_refused(served: ServedDaemon) -> None:
    sock = raw_connection(served.path)
    sock.sendall(b'{"v": 1, "cmd": "mark", "args": {"label": "' + b"x" * 8000 + b'"}}\n')
    assert read_all(sock)[0]["error"]["code"] == "too-large"
    assert estops(served) == []


# -- crowds, descriptors, shutdown -------------------------------------------------------------


def test_connections_past_max_connections_are_closed_at_once_and_counted(socket_dir: Path) -> None:
    with ServedDaemon(socket_dir, max_clients=2, max_connections=4) as daemon:
        held = [raw_connection(daemon.path) for _ in range(4)]
        time.sleep(0.1)
        extra = raw_connection(daemon.path)
        assert read_all(extra)[0]["error"]["code"] == "busy"
        assert daemon.server.counters["over_limit"] == 1
        assert send_estop(daemon.path, "crowded", timeout_s=2)["latched"]
        for s in held:
            s.close()


def test_closing_with_a_client_connected_prints_no_traceback(socket_dir: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    daemon = ServedDaemon(socket_dir).__enter__()
    client = ControlClient(daemon.path)
    client.request("status")  # connected and idle, as trackctl watch is between refreshes
    daemon.__exit__(None, None, None)
    client.close()
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR or r.exc_info], caplog.text


EMFILE_SERVER = r"""
import asyncio, json, os, resource, sys
from trackd.config import ControlSection
from trackd.logsetup import configure_logging
from trackd.runtime.control_server import ControlServer
sys.path.insert(0, sys.argv[2])
from conftest import FakeDaemon

configure_logging("info")
resource.setrlimit(resource.RLIMIT_NOFILE, (300, 300))

async def main():
    daemon = FakeDaemon()
    server = ControlServer(daemon, ControlSection(socket=sys.argv[1], group="", max_connections=250))
    await server.start()
    ballast = []
    while True:  # the rest of the daemon's descriptors: leave only a few free
        try:
            ballast.append(os.open("/dev/null", os.O_RDONLY))
        except OSError:
            break
    for fd in ballast[-8:]:
        os.close(fd)
    del ballast[-8:]
    print("ready", flush=True)
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader()
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    while line := (await reader.readline()).strip():
        if line == b"free":
            for fd in ballast:
                os.close(fd)
            ballast.clear()
        print(json.dumps({"counters": server.counters, "estops": [r for c, r in daemon.calls if c == "estop"]}), flush=True)
    await server.close()

asyncio.run(main())
"""


def test_a_daemon_out_of_descriptors_logs_once_keeps_the_estop_and_recovers(socket_dir: Path) -> None:
    path = str(socket_dir / "ctl.sock")
    proc = subprocess.Popen([sys.executable, "-c", EMFILE_SERVER, path, str(Path(__file__).parent)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
    assert proc.stdout is not None and proc.stdin is not None
    held: list[socket.socket] = []
    try:
        assert proc.stdout.readline().strip() == b"ready"
        for _ in range(40):  # far more than the few descriptors left
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.setblocking(False)
            try:
                s.connect(path)
            except BlockingIOError:
                s.close()
                break
            held.append(s)
        time.sleep(0.5)
        assert send_estop(path, "out of fds", timeout_s=3)["latched"]
        proc.stdin.write(b"state\n")
        proc.stdin.flush()
        state = json.loads(proc.stdout.readline())
        assert state["counters"]["accept_errors"] >= 1 and "out of fds" in state["estops"]
        for s in held:
            s.close()
        proc.stdin.write(b"free\n")
        proc.stdin.flush()
        proc.stdout.readline()
        time.sleep(0.3)
        assert still_serves(path)
    finally:
        for s in held:
            s.close()
        proc.stdin.close()
        proc.wait(10)
    err = proc.stderr.read().decode() if proc.stderr else ""
    assert "Traceback" not in err, err
    assert err.count("out of file descriptors") == 1, err
