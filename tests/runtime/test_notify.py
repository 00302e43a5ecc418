import os
import socket
import uuid

from trackd.runtime.notify import Notifier, socket_address


def _receiver(address):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.settimeout(5)
    return sock


def test_path_socket_gets_ready_status_watchdog_stopping(tmp_path):
    path = str(tmp_path / "notify")
    receiver = _receiver(path)
    n = Notifier(environ={"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("link up")
    assert receiver.recv(4096).decode().split("\n") == ["READY=1", f"MAINPID={os.getpid()}", "STATUS=link up"]
    n.status("mobility\nlink=up  healthy")
    assert receiver.recv(4096) == b"STATUS=mobility link=up healthy"  # one line, always
    n.watchdog()
    assert receiver.recv(4096) == b"WATCHDOG=1"
    n.stopping("SIGTERM received")
    assert receiver.recv(4096) == b"STOPPING=1\nSTATUS=SIGTERM received"
    assert n.sent == 4 and n.failed == 0
    n.close()
    receiver.close()


def test_abstract_socket_with_at_sign():
    name = f"trackd-test-{uuid.uuid4().hex}"
    assert socket_address("@" + name) == b"\0" + name.encode()
    receiver = _receiver(b"\0" + name.encode())
    n = Notifier(environ={"NOTIFY_SOCKET": "@" + name})
    assert n.watchdog()
    assert receiver.recv(4096) == b"WATCHDOG=1"
    receiver.close()


def test_without_systemd_everything_is_a_no_op():
    n = Notifier(environ={})
    assert not n.enabled
    assert n.ready() is False and n.watchdog() is False
    assert n.watchdog_interval_s() is None


def test_a_vanished_socket_is_counted_not_raised(tmp_path):
    n = Notifier(environ={"NOTIFY_SOCKET": str(tmp_path / "gone")})
    assert n.status("x") is False
    assert n.failed == 1 and "FileNotFoundError" in n.last_error


def test_watchdog_interval_is_half_of_watchdogsec_and_for_this_pid_only():
    assert Notifier(environ={"WATCHDOG_USEC": "3000000"}).watchdog_interval_s() == 1.5
    assert Notifier(environ={"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": str(os.getpid())}).watchdog_interval_s() == 1.5
    assert Notifier(environ={"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": "1"}).watchdog_interval_s() is None
    assert Notifier(environ={"WATCHDOG_USEC": "junk"}).watchdog_interval_s() is None
