"""One daemon per runtime directory: an advisory lock taken before anything is opened.

A second ``trackd run`` on the same config would otherwise open the same serial port and knock
the running daemon's link down. The lock is ``flock`` on ``<runtime_dir>/trackd.lock``: the
kernel drops it when the process dies, however it dies, so a stale file never blocks a start.
The file is never unlinked (unlinking a lock file races with the next daemon taking it).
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

    def acquire(self) -> None:
        """Take the lock or raise TrackdError naming the daemon that holds it."""
        try:
            os.makedirs(os.path.dirname(self.path) or ".", exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o640)
        except OSError as exc:
            raise TrackdError(
                f"lock {self.path}: {exc.strerror or exc}; check [daemon] runtime_dir and its permissions"
            ) from None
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
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)

    @property
    def held(self) -> bool:
        return self._fd is not None


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        return int(text) if text.isdigit() else None
    except OSError:
        return None
