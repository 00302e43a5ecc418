"""One daemon per runtime directory: an advisory lock taken before anything is opened.

A second ``trackd run`` on the same config would otherwise open the same serial port and knock
the running daemon's link down. The lock is ``flock`` on ``<runtime_dir>/trackd.lock``: the
kernel drops it when the process dies, however it dies, so a stale file never blocks a start.
trackd never unlinks the file (unlinking a lock file races with the next daemon taking it).

Someone else may unlink it (``rm -rf /run/trackd``): the daemon still holds the flock, but on an
inode no path names, so a second daemon would create a fresh file and lock it as if none ran.
:meth:`RuntimeLock.intact` tells that the path no longer names the held file, and
:meth:`RuntimeLock.retake` locks a fresh one at the path, or fails when another process got
there first (:mod:`trackd.runtime.runtime_watch` does both).
"""

from __future__ import annotations

import fcntl
import os

from trackd.errors import TrackdError

LOCK_NAME = "trackd.lock"


class RuntimeLock:
    def __init__(self, runtime_dir: str) -> None:
        self.path = os.path.join(runtime_dir, LOCK_NAME)
        self._fd: int | None = None
        self._inode: tuple[int, int] | None = None

    def acquire(self) -> None:
        """Take the lock or raise TrackdError naming the daemon that holds it."""
        self._fd, self._inode = self._lock_at_path()

    def intact(self) -> bool:
        """The path still names the file whose lock we hold (False when not held)."""
        if self._inode is None:
            return False
        try:
            st = os.lstat(self.path)
        except OSError:
            return False
        return (st.st_dev, st.st_ino) == self._inode

    def retake(self) -> None:
        """Lock the file now at the path (creating it and its directory) in place of the held
        one; the old lock is kept until the new one is held. Raises TrackdError naming the
        process that holds the new file, if one does."""
        fd, inode = self._lock_at_path()
        old, self._fd, self._inode = self._fd, fd, inode
        if old is not None:
            os.close(old)

    def release(self) -> None:
        fd, self._fd, self._inode = self._fd, None, None
        if fd is not None:
            os.close(fd)

    @property
    def held(self) -> bool:
        return self._fd is not None

    def _lock_at_path(self) -> tuple[int, tuple[int, int]]:
        for _ in range(3):
            fd = self._open()
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = _read_pid(fd)
                os.close(fd)
                who = f"pid {holder}" if holder else "another process"
                raise TrackdError(
                    f"another trackd ({who}) is running with runtime directory {os.path.dirname(self.path)!r} "
                    f"(lock {self.path}); stop it first (trackctl status; systemctl stop trackd), "
                    "or give this one its own [daemon] runtime_dir"
                ) from None
            st = os.fstat(fd)
            try:
                here = os.lstat(self.path)
            except OSError:
                here = None
            if here is not None and (here.st_dev, here.st_ino) == (st.st_dev, st.st_ino):
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())
                return fd, (st.st_dev, st.st_ino)
            os.close(fd)  # unlinked or replaced between open and flock: that lock guards nothing
        raise TrackdError(f"lock {self.path}: the file keeps being replaced while it is locked; "
                          "check what else writes to [daemon] runtime_dir")

    def _open(self) -> int:
        try:
            os.makedirs(os.path.dirname(self.path) or ".", exist_ok=True)
            return os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o640)
        except OSError as exc:
            raise TrackdError(
                f"lock {self.path}: {exc.strerror or exc}; check [daemon] runtime_dir and its permissions"
            ) from None


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        return int(text) if text.isdigit() else None
    except OSError:
        return None
