"""``trackctl estop`` reports "latched" only on the daemon's own answer (trackd.ctl.estop_client).

Forgeries that printed "latched", exit 0, before: any local user answering the client's abstract
reply address (it is listed in /proc/net/unix) with no daemon running; a process of another user
answering from the socket path; an answer to some other request.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from trackd.ctl.client import DaemonUnreachable
from trackd.ctl.estop_client import EstopSender, send_estop
from trackd.ctl.protocol import Refused, Response
from trackd.ctl.socket_file import trusted

from .conftest import ServedDaemon
from .test_control_server import NOBODY, needs_root

REPO = Path(__file__).resolve().parents[2]
FORGED = json.dumps({"ok": True, "result": {"latched": True}}).encode() + b"\n"


def abstract_addresses() -> set[str]:
    with open("/proc/net/unix") as table:
        return {fields[7] for fields in (line.split() for line in table.read().splitlines()[1:])
                if len(fields) >= 8 and fields[7].startswith("@")}


class Forger:
    """While in use, a thread answers FORGED to every abstract address born since it started (the
    client's reply address among them), counting what the kernel delivered and what it refused."""

    def __init__(self) -> None:
        self.before = abstract_addresses()
        self.delivered = self.refused = 0
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._forge)

    def _forge(self) -> None:
        forger = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        while not self._done.is_set():
            for address in abstract_addresses() - self.before:  # only sockets born during this test
                try:
                    forger.sendto(FORGED, b"\0" + address[1:].encode())
                    self.delivered += 1
                except PermissionError:
                    self.refused += 1
                except OSError:
                    pass
            self._done.wait(0.002)
        forger.close()

    def __enter__(self) -> Forger:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._done.set()
        self._thread.join(5)


def test_a_forger_answering_every_reply_address_with_no_daemon_running_is_not_a_confirmation(socket_dir: Path) -> None:
    with Forger(), pytest.raises(DaemonUnreachable) as raised:
        send_estop(str(socket_dir / "ctl.sock"), "forgery", timeout_s=1.0)
    assert "not confirmed within 1 s" in str(raised.value)
    assert "may still have latched" in str(raised.value)


def test_a_forger_cannot_even_send_to_the_reply_address_of_a_client_talking_to_a_daemon(socket_dir: Path) -> None:
    """A daemon that is slow to answer (its socket is bound, nobody reads it): the client's
    address shows up in /proc/net/unix, and the kernel refuses every datagram to it from any
    socket but the daemon's (the client is connected to it)."""
    silent = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    silent.bind(str(socket_dir / "estop.sock"))
    try:
        with Forger() as forger, pytest.raises(DaemonUnreachable) as raised:
            send_estop(str(socket_dir / "ctl.sock"), "forgery", timeout_s=1.0)
    finally:
        silent.close()
    assert forger.refused > 0 and forger.delivered == 0, (forger.refused, forger.delivered)
    assert "not confirmed within 1 s" in str(raised.value)


def test_trackctl_estop_with_no_daemon_says_plainly_that_nothing_confirmed_it(socket_dir: Path) -> None:
    result = subprocess.run([sys.executable, "-m", "trackd.cli.trackctl", "--socket", str(socket_dir / "ctl.sock"),
                             "estop", "nobody there", "--timeout", "0.5"],
                            capture_output=True, text=True, timeout=30, cwd=REPO, check=False)
    assert result.returncode == 3 and result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "not confirmed" in lines[0] and "may still have latched" in lines[0], lines


def test_an_answer_with_another_requests_id_is_not_a_confirmation(socket_dir: Path) -> None:
    """A fake daemon at the real path, as the socket's owner, answering with the wrong id."""
    path = socket_dir / "estop.sock"
    fake = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    fake.bind(str(path))
    done = threading.Event()
    seen: list[bytes] = []

    def answer() -> None:
        fake.settimeout(0.05)
        while not done.is_set():
            try:
                data, address = fake.recvfrom(4096)
            except TimeoutError:
                continue
            seen.append(data)
            fake.sendto(json.dumps({"ok": True, "result": {"latched": True}, "id": "estop-0"}).encode(), address)
            fake.sendto(FORGED, address)  # and one with no id at all

    thread = threading.Thread(target=answer)
    thread.start()
    try:
        with pytest.raises(DaemonUnreachable) as raised:
            send_estop(str(socket_dir / "ctl.sock"), "wrong id", timeout_s=0.6)
    finally:
        done.set()
        thread.join(5)
        fake.close()
    assert seen and json.loads(seen[0])["id"].startswith("estop-") and json.loads(seen[0])["id"] != "estop-0"
    assert len({json.loads(d)["id"] for d in seen}) == 1  # one random id per e-stop, resent as is
    assert "answers not from the daemon ignored" in str(raised.value)


def test_each_estop_has_its_own_random_id() -> None:
    ids = {EstopSender("/x/ctl.sock", "/x/estop.sock", "r", 1.0).ident for _ in range(50)}
    assert len(ids) == 50


def test_only_the_socket_files_owner_or_root_is_believed() -> None:
    sender = EstopSender("/x/ctl.sock", "/x/estop.sock", "r", 1.0)
    mine = Response(True, {"latched": True}, id=sender.ident)
    assert sender._believe(mine, 1000, 1000, "datagram") == {"latched": True}
    assert sender._believe(mine, 0, 1000, "datagram") == {"latched": True}
    assert sender._believe(mine, 1001, 1000, "datagram") is None
    assert sender._believe(mine, None, 1000, "datagram") is None  # no credentials came
    assert sender._believe(mine, 1000, None, "datagram") is None  # no socket file there
    assert sender.ignored == 3 and not trusted(1000, None)


def test_the_real_daemon_still_confirms(socket_dir: Path) -> None:
    with ServedDaemon(socket_dir) as daemon:
        assert send_estop(daemon.path, "genuine", timeout_s=3)["latched"]
        assert ("estop", "genuine") in daemon.target.calls


IMPOSTOR = r"""
import json, os, socket, sys
fd, kind, uid = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
sock = socket.socket(fileno=fd)
os.setgid(uid); os.setuid(uid)  # the socket file stays root's; the process answering is not
if kind == "stream":
    sock.listen(8)  # SO_PEERCRED tells whoever called listen()
sys.stdout.write("ready\n"); sys.stdout.flush()
while True:
    if kind == "dgram":
        data, address = sock.recvfrom(4096)
        reply = {"ok": True, "result": {"latched": True}, "id": json.loads(data)["id"]}
        sock.sendto(json.dumps(reply).encode() + b"\n", address)
    else:
        conn, _ = sock.accept()
        line = conn.makefile("rb").readline()  # empty: the client hung up without asking
        if line:
            reply = {"ok": True, "result": {"latched": True}, "id": json.loads(line)["id"]}
            conn.sendall(json.dumps(reply).encode() + b"\n")
        conn.close()
"""


@needs_root
@pytest.mark.parametrize("kind", ["dgram", "stream"])
def test_an_impostor_of_another_uid_answering_from_the_socket_path_is_not_a_confirmation(socket_dir: Path, kind: str) -> None:
    """The socket files are root's; the process answering on them (right id and all) is nobody's."""
    estop_path, ctl_path = socket_dir / "estop.sock", socket_dir / "ctl.sock"
    dgram = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    dgram.bind(str(estop_path))
    stream = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stream.bind(str(ctl_path))
    served = dgram if kind == "dgram" else stream
    impostor = subprocess.Popen([sys.executable, "-c", IMPOSTOR, str(served.fileno()), kind, str(NOBODY)],
                                pass_fds=[served.fileno()], stdout=subprocess.PIPE, text=True)
    try:
        assert impostor.stdout is not None and impostor.stdout.readline().strip() == "ready"
        os.chmod(estop_path, 0o666)
        with pytest.raises(DaemonUnreachable) as raised:
            send_estop(str(ctl_path), "impostor", timeout_s=0.6)
        assert f"uid {NOBODY}" in str(raised.value) and "uid 0" in str(raised.value)
        assert impostor.poll() is None  # it was there to answer
    finally:
        impostor.kill()
        impostor.wait(10)
        dgram.close()
        stream.close()


def estop_as(path: str, uid: int, groups: list[int] | None = None) -> str:
    """Fork a child that drops to ``uid`` (in ``groups``) and runs trackctl's e-stop; what it saw."""
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never return into pytest
        outcome = "crashed"
        try:
            os.setgroups(groups or [])
            os.setgid(uid)
            os.setuid(uid)
            try:
                outcome = f"latched: {send_estop(path, 'as another user', timeout_s=2)}"
            except Refused as exc:
                outcome = f"refused: {exc}"
            except DaemonUnreachable as exc:
                outcome = f"unreachable: {exc}"
        finally:
            os.write(write_end, outcome.encode())
            os._exit(0)
    os.close(write_end)
    os.waitpid(pid, 0)
    with os.fdopen(read_end, "rb") as pipe:
        return pipe.read().decode()


@needs_root
def test_the_daemons_refusal_which_carries_no_id_is_still_reported_as_refused(socket_dir: Path) -> None:
    """A user the daemon refuses hears so (exit 1), not a silence: the daemon refuses before it
    reads the request, so its answer has no id; it is believed on the daemon's credentials."""
    with ServedDaemon(socket_dir, mode=0o666) as daemon:
        outcome = estop_as(daemon.path, NOBODY)
        assert outcome.startswith("refused: the daemon refused estop"), outcome
        assert [c for c, _ in daemon.target.calls] == []


@needs_root
def test_an_operator_in_the_group_gets_the_root_daemons_confirmation(socket_dir: Path) -> None:
    with ServedDaemon(socket_dir, mode=0o660) as daemon:  # group "": the daemon's own, root's gid 0
        outcome = estop_as(daemon.path, NOBODY, [0])
        assert outcome.startswith("latched: {'latched': True}"), outcome
        assert daemon.target.calls == [("estop", "as another user")]
