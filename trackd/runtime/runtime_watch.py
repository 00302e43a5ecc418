"""The runtime directory's watch: the lock and the control sockets kept where operators find them.

``rm -rf /run/trackd`` under a running daemon leaves it driving with a lock and two sockets that
no path names any more: ``trackctl`` cannot reach it, and a second ``trackd run`` would take a
fresh lock and the socket paths and answer the operator's e-stop in its place. So every
:data:`PERIOD_S` (off the tick's path: a few lstat() calls in a task of its own) the daemon
checks that its runtime directory, its lock file, ``ctl.sock`` and ``estop.sock`` are still the
ones it made, and when one has vanished or been replaced:

- it re-creates the directories (with the mode and group they had), locks a fresh lock file
  (the flock on the unlinked one guards nothing: nobody else can see it) and re-binds both
  sockets by restarting the control server; one warning line says what was restored;
- it cannot (another process holds the new lock file or serves a socket path): it latches the
  e-stop, because no operator can reach it to stop it, and says why in one error line. It keeps
  the e-stop latched and keeps trying; once it has its lock and sockets back it says so, and the
  e-stop stays latched until an operator resumes (``trackctl resume``).
"""

from __future__ import annotations

import asyncio
import os
import socket
import stat
from pathlib import Path
from typing import TYPE_CHECKING

from trackd.ctl.socket_file import is_served
from trackd.errors import TrackdError
from trackd.logsetup import get_logger

if TYPE_CHECKING:
    from trackd.runtime.daemon import Daemon

log = get_logger("trackd.runtime")

#: Seconds between checks: a vanished socket is back, or the e-stop latched, within about this.
PERIOD_S = 0.5


class RuntimeWatch:
    """Checks and restores ``daemon``'s runtime files; :meth:`check` is one round."""

    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon
        config = daemon.config
        self.sockets: dict[Path, int] = {}
        if daemon.control_server is not None:
            self.sockets = {Path(config.control.socket).absolute(): socket.SOCK_STREAM,
                            Path(config.control.estop_path()).absolute(): socket.SOCK_DGRAM}
        dirs = {Path(config.daemon.runtime_dir).absolute(), *(path.parent for path in self.sockets)}
        #: Each directory's (mode, gid) as the daemon found it, to re-create it the same.
        self.dirs = {path: _mode_and_gid(path) for path in sorted(dirs)}
        self.inodes = {path: _inode(path) for path in self.sockets}
        #: What was restored and what could not be, for the daemon's status and the tests.
        self.counters = {"restores": 0, "failures": 0, "errors": 0}
        self.failing: str | None = None
        self._warned_error = False

    # -- one round -------------------------------------------------------------------------------

    def damage(self) -> list[str]:
        """What has vanished or been replaced, in words; empty when all is in place."""
        gone = [f"directory {path}" for path in self.dirs if not path.is_dir()]
        if not self.daemon.lock.intact():
            gone.append(f"lock {self.daemon.lock.path}")
        gone += [f"socket {path}" for path, inode in self.inodes.items() if _inode(path) != inode]
        return gone

    async def check(self) -> None:
        if self.daemon.state.value not in ("starting", "running"):
            return  # stopping: the daemon removes its own files now
        damage = self.damage()
        if not damage:
            return
        try:
            await self._restore()
        except TrackdError as exc:
            self._unreachable(damage, str(exc))
            return
        except OSError as exc:
            self._unreachable(damage, exc.strerror or str(exc))
            return
        log.warning("runtime files restored (they had vanished or been replaced); operators reach this daemon again",
                    restored=", ".join(damage), estop_latched=self._estopped())
        self.counters["restores"] += 1
        self.failing = None

    async def _restore(self) -> None:
        for path, (mode, gid) in self.dirs.items():
            _make_dir(path, mode, gid)
        lock = self.daemon.lock
        if not lock.intact():
            lock.retake()
        if self.sockets and any(_inode(path) != inode for path, inode in self.inodes.items()):
            for path, kind in self.sockets.items():
                if _inode(path) != self.inodes[path] and is_served(path, kind):
                    raise TrackdError(f"another process serves {path}")
            await self._restart_control_server()

    async def _restart_control_server(self) -> None:
        from trackd.runtime.control_server import ControlServer

        daemon = self.daemon
        old = daemon.control_server
        if old is not None:
            await old.close()  # removes only files that are still its own
        server = ControlServer(daemon.control, daemon.config.control)
        try:
            await server.start()
        except OSError as exc:
            raise TrackdError(f"cannot serve {server.path}: {exc.strerror or exc}") from None
        daemon.control_server = server
        daemon.cleanups.push("control socket", server.close)  # closed at shutdown like the first
        self.inodes = {path: _inode(path) for path in self.sockets}

    def _unreachable(self, damage: list[str], why: str) -> None:
        """No operator can reach this daemon: its motors stop, latched, and it says why once."""
        self.counters["failures"] += 1
        reason = f"runtime files lost ({', '.join(damage)}) and not restored: {why}"
        if not self._estopped():
            self.daemon.estop_now("unreachable: " + why)
        if reason != self.failing:
            self.failing = reason
            log.error(f"e-stop latched: {reason}; no trackctl can reach this daemon. "
                      "Stop the other process (or restore the directory), then trackctl resume; or restart trackd")

    def _estopped(self) -> bool:
        controller = self.daemon.controller
        return bool(controller is not None and controller.arbiter.estopped)

    # -- the task --------------------------------------------------------------------------------

    async def run(self) -> None:
        while True:
            await asyncio.sleep(PERIOD_S)
            try:
                await self.check()
            except Exception as exc:  # a bug here must not end the watch, nor the daemon
                self.counters["errors"] += 1
                if not self._warned_error:
                    self._warned_error = True
                    log.error("runtime watch failed (further failures are only counted)",
                              error=f"{type(exc).__name__}: {exc}", exc_info=exc)



def watch_runtime(daemon: Daemon) -> RuntimeWatch:
    """Start the watch as a daemon task (cancelled with the others at shutdown)."""
    watch = RuntimeWatch(daemon)
    daemon.tasks.spawn("runtime-watch", watch.run())
    return watch


def _inode(path: Path) -> tuple[int, int] | None:
    try:
        st = path.lstat()
    except OSError:
        return None
    return (st.st_dev, st.st_ino) if stat.S_ISSOCK(st.st_mode) else None


def _mode_and_gid(path: Path) -> tuple[int, int]:
    try:
        st = path.stat()
    except OSError:
        return 0o750, -1
    return stat.S_IMODE(st.st_mode), st.st_gid


def _make_dir(path: Path, mode: int, gid: int) -> None:
    if path.is_dir():
        return
    try:
        path.mkdir(parents=True)
    except FileExistsError:
        if not path.is_dir():
            raise TrackdError(f"{path} exists and is not a directory") from None
        return  # someone made it first: keep theirs (the lock and sockets decide who is there)
    except OSError as exc:
        raise TrackdError(f"cannot re-create {path}: {exc.strerror or exc}") from None
    try:
        os.chmod(path, mode)
        if gid >= 0:
            os.chown(path, -1, gid)
    except OSError as exc:
        log.warning("re-created runtime directory without its mode or group", path=str(path), error=exc.strerror)
