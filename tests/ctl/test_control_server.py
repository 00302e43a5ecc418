"""The control server on a real Unix socket: hostile input, limits, peer credentials, lifecycle."""

from __future__ import annotations

import asyncio
import grp
import json
import os
import socket
import stat
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trackd.config import ControlSection
from trackd.ctl.client import ControlClient, DaemonUnreachable
from trackd.ctl.protocol import E_BUSY, E_FORBIDDEN, E_TIMEOUT, E_TOO_LARGE, Refused, encode_request
from trackd.errors import TrackdError
from trackd.runtime.control_server import AccessPolicy, ControlServer, LineFramer, PeerCredentials, resolve_group

from .conftest import FakeDaemon, ServedDaemon


def raw_connection(path: str) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(5)
    sock.connect(path)
    return sock


def read_all(sock: socket.socket) -> list[dict]:
    """Every response line until the server closes the connection."""
    data = b""
    while chunk := sock.recv(65536):
        data += chunk
    return [json.loads(line) for line in data.splitlines()]


def still_serves(path: str) -> bool:
    with ControlClient(path) as client:
        return client.request("status")["mode"] in ("auto", "teleop", "hold")


# -- the socket file -------------------------------------------------------------------------


def test_socket_file_has_the_configured_mode_and_is_removed_on_close(socket_dir: Path) -> None:
    with ServedDaemon(socket_dir) as daemon:
        st_ = os.stat(daemon.path)
        assert stat.S_ISSOCK(st_.st_mode)
        assert stat.S_IMODE(st_.st_mode) == 0o660
        assert st_.st_gid == os.getegid()  # group "" is the daemon's own
    assert not os.path.exists(daemon.path)


def test_a_stale_socket_left_by_a_crash_is_replaced(socket_dir: Path) -> None:
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(socket_dir / "ctl.sock"))
    stale.close()  # the file stays, nobody listens
    with ServedDaemon(socket_dir) as daemon:
        assert still_serves(daemon.path)


def test_a_second_daemon_on_the_same_socket_is_refused(served: ServedDaemon) -> None:
    other = ControlServer(FakeDaemon(), served.config)
    with pytest.raises(TrackdError, match="already serves"):
        asyncio.run(other.start())
    assert still_serves(served.path)


def test_a_regular_file_at_the_socket_path_is_not_deleted(socket_dir: Path) -> None:
    (socket_dir / "ctl.sock").write_text("precious")
    server = ControlServer(FakeDaemon(), ControlSection(socket=str(socket_dir / "ctl.sock"), group=""))
    with pytest.raises(TrackdError, match="not a socket"):
        asyncio.run(server.start())
    assert (socket_dir / "ctl.sock").read_text() == "precious"


def test_an_unknown_group_is_a_clear_error() -> None:
    with pytest.raises(TrackdError, match=r"group 'no-such-group-x' does not exist"):
        resolve_group("no-such-group-x")


def test_a_socket_path_too_long_for_af_unix_says_so(socket_dir: Path) -> None:
    long_dir = socket_dir / ("d" * 120)
    server = ControlServer(FakeDaemon(), ControlSection(socket=str(long_dir / "ctl.sock"), group=""))
    with pytest.raises(TrackdError, match="shorter"):
        asyncio.run(server.start())


# -- hostile and broken requests -------------------------------------------------------------


@pytest.mark.parametrize(
    ("payload", "code"),
    [
        (b"this is not json\n", "malformed"),
        (b'{"v": 1, "cmd": "self_destruct"}\n', "unknown-command"),
        (b'{"v": 7, "cmd": "status"}\n', "version"),
        (b'{"v": 1, "cmd": "mode", "args": {"name": "warp"}}\n', "bad-args"),
    ],
)
def test_bad_requests_get_an_error_then_the_connection_closes(served: ServedDaemon, payload: bytes, code: str) -> None:
    sock = raw_connection(served.path)
    sock.sendall(payload + encode_request("estop"))  # the second request must not be served
    assert [r["error"]["code"] for r in read_all(sock)] == [code]
    assert ("estop", "trackctl estop") not in served.target.calls
    assert still_serves(served.path)


def test_an_oversize_request_is_cut_off_without_reading_it_all(served: ServedDaemon) -> None:
    sock = raw_connection(served.path)
    limit = served.config.max_request_bytes
    sock.sendall(b'{"v": 1, "cmd": "mark", "args": {"label": "' + b"x" * limit)
    responses = read_all(sock)
    assert responses[0]["error"]["code"] == E_TOO_LARGE
    assert still_serves(served.path)


def test_a_request_of_exactly_the_limit_is_served(served: ServedDaemon) -> None:
    limit = served.config.max_request_bytes
    head = b'{"v":1,"cmd":"status","args":{},"pad":"'
    request = head + b"p" * (limit - len(head) - 3) + b'"}\n'
    assert len(request) == limit
    sock = raw_connection(served.path)
    sock.sendall(request)
    sock.shutdown(socket.SHUT_WR)
    assert read_all(sock)[0]["ok"] is True


def test_a_slow_loris_is_timed_out_and_others_are_served_meanwhile(served: ServedDaemon) -> None:
    loris = raw_connection(served.path)
    loris.sendall(b'{"v": 1, "cmd": "sta')  # and never the rest
    with ControlClient(served.path) as client:  # not blocked behind it
        client.request("estop", {"reason": "while a loris hangs"})
    assert ("estop", "while a loris hangs") in served.target.calls
    responses = read_all(loris)  # the server ends it after request_timeout_s
    assert responses[0]["error"]["code"] == E_TIMEOUT
    assert still_serves(served.path)


def test_a_client_may_send_many_requests_on_one_connection_and_pipeline_them(served: ServedDaemon) -> None:
    sock = raw_connection(served.path)
    sock.sendall(encode_request("status", ident=1) + encode_request("mode", {"name": "hold"}, ident=2) + encode_request("hello", ident=3))
    sock.shutdown(socket.SHUT_WR)
    responses = read_all(sock)
    assert [r["id"] for r in responses] == [1, 2, 3] and all(r["ok"] for r in responses)
    assert responses[2]["result"]["protocol"] == 1


def test_estop_is_served_even_with_every_client_slot_taken(socket_dir: Path) -> None:
    with ServedDaemon(socket_dir, max_clients=2, request_timeout_s=5.0) as daemon:
        hogs = [raw_connection(daemon.path) for _ in range(2)]
        for hog in hogs:
            hog.sendall(encode_request("hello"))
            hog.recv(4096)  # held open, served
        busy = raw_connection(daemon.path)
        busy.sendall(encode_request("status"))
        assert read_all(busy)[0]["error"]["code"] == E_BUSY
        with ControlClient(daemon.path) as client:
            client.request("estop", {"reason": "crowded"})
        assert ("estop", "crowded") in daemon.target.calls
        for hog in hogs:
            hog.close()


def test_a_client_that_disconnects_mid_request_leaves_the_server_unaffected(served: ServedDaemon) -> None:
    for _ in range(5):
        sock = raw_connection(served.path)
        sock.sendall(b'{"v": 1, "cm')
        sock.close()
    assert still_serves(served.path)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(min_size=1, max_size=300))
def test_fuzz_bytes_on_the_wire_never_hurt_the_server(served: ServedDaemon, raw: bytes) -> None:
    sock = raw_connection(served.path)
    sock.sendall(raw)
    sock.shutdown(socket.SHUT_WR)
    for response in read_all(sock):
        assert isinstance(response["ok"], bool)
    assert still_serves(served.path)


# -- peer credentials ------------------------------------------------------------------------


def test_access_policy_admits_root_the_daemon_user_and_group_members() -> None:
    policy = AccessPolicy(daemon_uid=990, gid=991, group_name="trackd")
    assert policy.refusal(PeerCredentials(1, 0, 0, ())) is None
    assert policy.refusal(PeerCredentials(1, 990, 990, ())) is None
    assert policy.refusal(PeerCredentials(1, 1000, 991, ())) is None  # primary group
    assert policy.refusal(PeerCredentials(1, 1000, 1000, (27, 991))) is None  # supplementary
    assert policy.refusal(PeerCredentials(1, 1000, 1000, None), account_groups=(991,)) is None
    refusal = policy.refusal(PeerCredentials(1, 1000, 1000, (27,)))
    assert refusal is not None and "uid 1000" in refusal and "'trackd'" in refusal


needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="dropping to another uid needs root")


def connect_as(path: str, uid: int, gid: int, groups: list[int]) -> str:
    """Fork a child that drops to uid/gid/groups and asks for the status; what it saw."""
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never return into pytest
        outcome = "crashed"
        try:
            os.setgroups(groups)
            os.setgid(gid)
            os.setuid(uid)
            try:
                ControlClient(path, timeout_s=5).request("status")
                outcome = "served"
            except Refused as exc:
                outcome = f"refused: {exc}"
            except DaemonUnreachable as exc:
                outcome = f"unreachable: {exc}"
        finally:
            os.write(write_end, outcome.encode())
            os._exit(0)
    os.close(write_end)
    _, status = os.waitpid(pid, 0)
    with os.fdopen(read_end, "rb") as pipe:
        return pipe.read().decode()


NOBODY = 65534


@needs_root
def test_another_uid_is_refused_by_the_peer_check_even_when_the_mode_lets_it_connect(socket_dir: Path) -> None:
    with ServedDaemon(socket_dir, mode=0o666) as daemon:
        outcome = connect_as(daemon.path, NOBODY, NOBODY, [])
        assert outcome.startswith("refused:") and E_FORBIDDEN in outcome and f"uid {NOBODY}" in outcome
        assert daemon.server.counters["refused_peers"] == 1
        assert [c for c, _ in daemon.target.calls] == []  # nothing reached the daemon
        assert still_serves(daemon.path)


@needs_root
def test_a_forbidden_peer_is_logged_once_and_counted_after_that(socket_dir: Path, capsys: pytest.CaptureFixture) -> None:
    from trackd.logsetup import configure_logging

    configure_logging("warning", json=True)
    with ServedDaemon(socket_dir, mode=0o666) as daemon:
        for _ in range(5):
            assert connect_as(daemon.path, NOBODY, NOBODY, []).startswith("refused:")
        assert daemon.server.counters["refused_peers"] == 5
    assert capsys.readouterr().err.count("control connection refused") == 1


@needs_root
def test_another_uid_is_refused_by_the_socket_mode(socket_dir: Path) -> None:
    with ServedDaemon(socket_dir) as daemon:  # 0660, root's group
        outcome = connect_as(daemon.path, NOBODY, NOBODY, [])
        assert outcome.startswith("refused: permission denied on " + daemon.path)


def _existing_group() -> grp.struct_group:
    for name in ("users", "nogroup", "staff"):
        try:
            entry = grp.getgrnam(name)
        except KeyError:
            continue
        if entry.gr_gid not in (0, NOBODY):
            return entry
    pytest.skip("no spare group on this machine")


@needs_root
def test_a_member_of_the_configured_group_by_supplementary_group_is_served(socket_dir: Path) -> None:
    group = _existing_group()
    with ServedDaemon(socket_dir, group=group.gr_name) as daemon:
        assert os.stat(daemon.path).st_gid == group.gr_gid
        assert connect_as(daemon.path, NOBODY, NOBODY, [group.gr_gid]) == "served"
        assert connect_as(daemon.path, NOBODY, NOBODY, []).startswith("refused:")


@needs_root
def test_a_member_by_primary_group_is_served(socket_dir: Path) -> None:
    group = _existing_group()
    with ServedDaemon(socket_dir, group=group.gr_name) as daemon:
        assert connect_as(daemon.path, NOBODY, group.gr_gid, []) == "served"


# -- framing ---------------------------------------------------------------------------------


def test_line_framer_splits_lines_and_bounds_them() -> None:
    framer = LineFramer(8)
    framer.feed(b"ab\r\ncd\nef")
    assert framer.next_line() == b"ab"
    assert framer.next_line() == b"cd"
    assert framer.next_line() is None and framer.pending
    framer.feed(b"123456")
    with pytest.raises(Exception, match="at most 8 bytes"):
        framer.next_line()


def test_closing_leaves_a_successors_socket_alone(socket_dir: Path) -> None:
    first = ServedDaemon(socket_dir).__enter__()
    os.unlink(first.path)  # e.g. removed by hand, and a new daemon started
    os.unlink(first.server.estop_path)
    with ServedDaemon(socket_dir) as second:
        first.__exit__(None, None, None)
        assert os.path.exists(second.path) and still_serves(second.path)
        assert os.path.exists(second.server.estop_path)


def test_an_idle_connection_is_closed_with_a_timeout(socket_dir: Path) -> None:
    with ServedDaemon(socket_dir, idle_timeout_s=0.2) as daemon:
        sock = raw_connection(daemon.path)
        sock.sendall(encode_request("hello"))
        responses = read_all(sock)  # answered, then closed once idle
        assert responses[0]["ok"] and responses[-1]["error"]["code"] == E_TIMEOUT


def test_counters_count_requests_errors_and_refused_peers(served: ServedDaemon) -> None:
    still_serves(served.path)
    sock = raw_connection(served.path)
    sock.sendall(b"nonsense\n")
    read_all(sock)
    counters = served.server.counters
    assert counters["connections"] == 2 and counters["requests"] == 2 and counters["errors"] == 1


@needs_root
def test_a_daemon_outside_the_configured_group_says_so_at_start(socket_dir: Path) -> None:
    group = _existing_group()
    writable = socket_dir / "nobody"
    writable.mkdir()
    os.chmod(writable, 0o777)
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:
        outcome = "crashed"
        try:
            os.setgroups([])
            os.setgid(NOBODY)
            os.setuid(NOBODY)
            server = ControlServer(FakeDaemon(), ControlSection(socket=str(writable / "ctl.sock"), group=group.gr_name))
            try:
                asyncio.run(server.start())
                outcome = "started"
            except TrackdError as exc:
                outcome = str(exc)
        finally:
            os.write(write_end, outcome.encode())
            os._exit(0)
    os.close(write_end)
    os.waitpid(pid, 0)
    with os.fdopen(read_end, "rb") as pipe:
        outcome = pipe.read().decode()
    assert f"group {group.gr_name!r}" in outcome and "must be a member" in outcome
    assert not (writable / "ctl.sock").exists()


def test_status_carries_the_sockets_own_counters(served: ServedDaemon) -> None:
    with ControlClient(served.path) as client:
        control = client.request("status")["control"]
    assert control["connections"] == 1 and control["clients"] == 1 and control["refused_peers"] == 0


def test_clients_is_in_the_status_even_when_the_daemon_reports_its_own_control_counters(socket_dir: Path) -> None:
    # The daemon's status carries the server's counters as "control" already; the live client
    # count must still be added (trackctl status shows it, docs/trackctl.md lists it).
    with ServedDaemon(socket_dir) as daemon:
        plain = daemon.target.status
        daemon.target.status = lambda: {**plain(), "control": dict(daemon.server.counters)}  # type: ignore[method-assign]
        with ControlClient(daemon.path) as client:
            control = client.request("status")["control"]
    assert control["clients"] == 1 and control["connections"] == 1
