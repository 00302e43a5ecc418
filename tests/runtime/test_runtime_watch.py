"""The runtime directory's watch (trackd.runtime.runtime_watch) and the lock it re-takes.

A daemon whose runtime directory is removed under it (``rm -rf /run/trackd``) gets its lock and
sockets back, and ``trackctl estop`` reaches it again; when another process got there first, it
latches its own e-stop, because no operator can reach it any more. The end-to-end case, with
``trackd run`` on the simulator, is tests/ctl/test_estop_reaches_driver.py.
"""

from __future__ import annotations

import asyncio
import fcntl
import os
import shutil
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from trackd.config import ControlSection
from trackd.ctl.client import ControlClient
from trackd.ctl.estop_client import send_estop
from trackd.errors import TrackdError
from trackd.runtime.control_server import ControlServer
from trackd.runtime.lock import RuntimeLock
from trackd.runtime.runtime_watch import RuntimeWatch


@pytest.fixture
def run_dir() -> Iterator[Path]:
    base = Path(tempfile.mkdtemp(prefix="trackd-watch-", dir="/tmp"))  # short: AF_UNIX paths
    yield base / "run"
    shutil.rmtree(base, ignore_errors=True)


# -- the lock ------------------------------------------------------------------------------------


def test_a_removed_lock_file_is_seen_and_retaken_so_a_second_daemon_is_refused_again(run_dir: Path) -> None:
    first = RuntimeLock(str(run_dir))
    first.acquire()
    try:
        assert first.intact()
        shutil.rmtree(run_dir)
        assert not first.intact()  # the flock is still held, on a file no path names
        first.retake()
        assert first.intact()
        with pytest.raises(TrackdError, match=rf"another trackd \(pid {os.getpid()}\)"):
            RuntimeLock(str(run_dir)).acquire()
    finally:
        first.release()


def test_a_lock_file_another_process_holds_is_not_retaken(run_dir: Path) -> None:
    first = RuntimeLock(str(run_dir))
    first.acquire()
    second = RuntimeLock(str(run_dir))
    try:
        shutil.rmtree(run_dir)
        second.acquire()  # what a second daemon could do before the first notices
        with pytest.raises(TrackdError, match="another trackd"):
            first.retake()
        assert not first.intact() and first.held  # the old lock is kept, and no claim to the new one
    finally:
        second.release()
        first.release()


def test_a_replaced_lock_file_nobody_holds_is_taken(run_dir: Path) -> None:
    lock = RuntimeLock(str(run_dir))
    lock.acquire()
    try:
        os.unlink(lock.path)
        Path(lock.path).write_text("999999\n")  # left by a daemon that was refused and exited
        assert not lock.intact()
        lock.retake()
        assert lock.intact() and Path(lock.path).read_text() == f"{os.getpid()}\n"
    finally:
        lock.release()


# -- the watch, on a real control server -----------------------------------------------------------


class WatchedDaemon:
    """What the watch uses of a daemon: its config, lock, control server and e-stop."""

    def __init__(self, run_dir: Path) -> None:
        from tests.ctl.conftest import FakeDaemon

        self.control = FakeDaemon()
        self.config = SimpleNamespace(
            daemon=SimpleNamespace(runtime_dir=str(run_dir)),
            control=ControlSection(socket=str(run_dir / "ctl.sock"), group="", mode=0o660),
        )
        self.lock = RuntimeLock(str(run_dir))
        self.control_server: Any = None
        self.controller = SimpleNamespace(arbiter=SimpleNamespace(estopped=False))
        self.state = SimpleNamespace(value="running")
        self.cleanups = SimpleNamespace(push=lambda name, undo: self.closes.append(undo))
        self.closes: list[Any] = []
        self.stops: list[str] = []

    def estop_now(self, reason: str) -> None:
        self.stops.append(reason)
        self.controller.arbiter.estopped = True

    async def start(self) -> RuntimeWatch:
        self.lock.acquire()
        os.chmod(self.config.daemon.runtime_dir, 0o750)
        self.control_server = ControlServer(self.control, self.config.control)
        await self.control_server.start()
        return RuntimeWatch(self)  # type: ignore[arg-type]

    async def stop(self) -> None:
        for close in reversed(self.closes):
            await close()
        await self.control_server.close()
        self.lock.release()


def watched(run_dir: Path, scenario: Any) -> Any:
    async def main() -> Any:
        daemon = WatchedDaemon(run_dir)
        watch = await daemon.start()
        try:
            return await scenario(daemon, watch)
        finally:
            await daemon.stop()

    return asyncio.run(main())


def test_rm_rf_is_restored_and_trackctl_estop_reaches_this_daemon_again(run_dir: Path) -> None:
    async def scenario(daemon: WatchedDaemon, watch: RuntimeWatch) -> None:
        first_server = daemon.control_server
        shutil.rmtree(run_dir)
        assert len(watch.damage()) == 4  # the directory, the lock, both sockets
        await watch.check()
        assert watch.damage() == [] and watch.counters["restores"] == 1
        assert daemon.control_server is not first_server and daemon.stops == []
        assert daemon.closes == [daemon.control_server.close]  # the new server is closed at shutdown
        assert oct(run_dir.stat().st_mode & 0o777) == oct(0o750)  # re-created as it was
        result = await asyncio.to_thread(send_estop, daemon.config.control.socket, "after rm -rf", timeout_s=3)
        assert result["latched"] and ("estop", "after rm -rf") in daemon.control.calls
        with pytest.raises(TrackdError, match="another trackd"):
            RuntimeLock(str(run_dir)).acquire()

    watched(run_dir, scenario)


def test_nothing_is_touched_while_everything_is_in_place(run_dir: Path) -> None:
    async def scenario(daemon: WatchedDaemon, watch: RuntimeWatch) -> None:
        server = daemon.control_server
        await watch.check()
        assert daemon.control_server is server and watch.counters == {"restores": 0, "failures": 0, "errors": 0}


def test_nothing_is_restored_once_the_daemon_is_stopping(run_dir: Path) -> None:
    async def scenario(daemon: WatchedDaemon, watch: RuntimeWatch) -> None:
        daemon.state.value = "stopping"
        shutil.rmtree(run_dir)  # as if its own shutdown had removed the sockets
        await watch.check()
        assert not run_dir.exists() and watch.counters["restores"] == 0 and daemon.stops == []

    watched(run_dir, scenario)


def test_a_removed_socket_alone_is_rebound(run_dir: Path) -> None:
    async def scenario(daemon: WatchedDaemon, watch: RuntimeWatch) -> None:
        os.unlink(daemon.config.control.estop_path())
        assert watch.damage() == [f"socket {daemon.config.control.estop_path()}"]
        await watch.check()
        assert watch.damage() == []
        result = await asyncio.to_thread(send_estop, daemon.config.control.socket, "one socket", timeout_s=3)
        assert result["latched"]

    watched(run_dir, scenario)


def test_a_lock_taken_by_another_process_latches_the_estop_and_says_why_once(run_dir: Path, capsys: Any) -> None:
    async def scenario(daemon: WatchedDaemon, watch: RuntimeWatch) -> None:
        shutil.rmtree(run_dir)
        run_dir.mkdir()
        other = os.open(run_dir / "trackd.lock", os.O_RDWR | os.O_CREAT, 0o640)
        try:
            fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)  # a second daemon, first
            os.write(other, b"4321\n")
            await watch.check()
            await watch.check()
            assert len(daemon.stops) == 1 and "another trackd (pid 4321)" in daemon.stops[0]
            out = capsys.readouterr()
            said = [line for line in (out.out + out.err).splitlines() if '"level": "error"' in line]
            assert len(said) == 1 and "e-stop latched" in said[0] and "pid 4321" in said[0], said
            assert watch.counters["failures"] == 2 and watch.failing is not None
            assert not (run_dir / "ctl.sock").exists()  # its sockets are not rebound beside another's lock
        finally:
            os.close(other)
        # The other process is gone: the lock and sockets come back; the e-stop stays latched.
        await watch.check()
        assert watch.damage() == [] and watch.failing is None
        assert daemon.controller.arbiter.estopped

    watched(run_dir, scenario)


def test_a_socket_path_served_by_another_process_latches_the_estop(run_dir: Path) -> None:
    async def scenario(daemon: WatchedDaemon, watch: RuntimeWatch) -> None:
        path = daemon.config.control.socket
        os.unlink(path)
        squatter = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        squatter.bind(path)
        squatter.listen(1)
        try:
            await watch.check()
            assert len(daemon.stops) == 1 and f"another process serves {path}" in daemon.stops[0]
            # The e-stop socket, still its own, keeps serving: the old server was not closed.
            result = await asyncio.to_thread(send_estop, "/nonexistent/ctl.sock", "dgram", timeout_s=3,
                                             estop_socket=daemon.config.control.estop_path())
            assert result["latched"]
        finally:
            squatter.close()

    watched(run_dir, scenario)


def test_control_client_refuses_a_socket_served_by_a_user_who_does_not_own_it(run_dir: Path, monkeypatch: Any) -> None:
    async def scenario(daemon: WatchedDaemon, watch: RuntimeWatch) -> None:
        from trackd.ctl import client

        monkeypatch.setattr(client, "owner_uid", lambda path: 4321)  # the file's owner is someone else
        monkeypatch.setattr(client, "peer_uid", lambda sock: 4322)

        def status() -> None:
            with ControlClient(daemon.config.control.socket, 2) as c:
                c.request("status")

        with pytest.raises(TrackdError, match=r"served by uid 4322, not by the socket file's owner \(uid 4321\)"):
            await asyncio.to_thread(status)

    watched(run_dir, scenario)
