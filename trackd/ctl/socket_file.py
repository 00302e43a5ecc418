"""Filesystem Unix sockets owned by the daemon: bound with a mode and group, a stale one
replaced, a live one (another daemon's) never, and only our own removed at the end."""

from __future__ import annotations

import os
import socket
import stat
import struct
from pathlib import Path

from trackd.errors import TrackdError


def bind_socket_file(path: Path, kind: int, mode: int, gid: int, group: str, what: str) -> tuple[socket.socket, tuple[int, int]]:
    """A non-blocking socket of ``kind`` bound at ``path`` with ``mode`` and group ``gid``;
    returns it and the file's (st_dev, st_ino), to recognise it at :func:`unlink_own`."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TrackdError(f"cannot create {path.parent} for the {what}: {exc.strerror}") from None
    remove_stale(path, kind)
    sock = socket.socket(socket.AF_UNIX, kind)
    try:
        sock.bind(str(path))
        # The file exists with the umask's mode for an instant; the peer check covers it.
        os.chmod(path, mode)
        try:
            os.chown(path, -1, gid)
        except PermissionError:
            path.unlink(missing_ok=True)
            raise TrackdError(
                f"cannot give the {what} {path} to group {group!r}: the daemon's user "
                "must be a member of it (or run as root); or set [control] group = \"\""
            ) from None
        st = path.stat()
    except TrackdError:
        sock.close()
        raise
    except OSError as exc:
        sock.close()
        hint = "use a shorter path (at most 107 bytes)" if len(str(path).encode()) > 107 else "check its directory"
        raise TrackdError(f"cannot serve the {what} {path}: {exc.strerror or exc}; {hint}") from None
    sock.setblocking(False)
    return sock, (st.st_dev, st.st_ino)


def remove_stale(path: Path, kind: int) -> None:
    """Remove a socket nobody serves (left by a crash); refuse a live one or a non-socket."""
    try:
        st = path.lstat()
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(st.st_mode):
        raise TrackdError(f"{path} exists and is not a socket; remove it or change [control] socket")
    if not is_served(path, kind):
        path.unlink(missing_ok=True)  # nobody listens: left behind by a crash
        return
    raise TrackdError(f"another process already serves {path}; stop it first (is trackd running twice?)")


def is_served(path: Path, kind: int) -> bool:
    """Some process has a socket of ``kind`` bound at ``path`` now (a connect() succeeds)."""
    probe = socket.socket(socket.AF_UNIX, kind)
    probe.settimeout(0.5)
    try:
        probe.connect(str(path))
    except OSError:
        return False
    finally:
        probe.close()
    return True


def owner_uid(path: str | os.PathLike[str]) -> int | None:
    """The uid owning the socket file at ``path`` (None when it is not a socket), for a client
    to check that the process answering there is the one that made it (or root)."""
    try:
        st = os.lstat(path)
    except OSError:
        return None
    return st.st_uid if stat.S_ISSOCK(st.st_mode) else None


def unlink_own(path: Path, inode: tuple[int, int] | None) -> None:
    """Remove ``path`` only if it is still the file we bound (never a successor's socket)."""
    if inode is None:
        return
    try:
        st = path.lstat()
    except OSError:
        return
    if (st.st_dev, st.st_ino) == inode:
        path.unlink(missing_ok=True)


def peer_uid(sock: socket.socket) -> int | None:
    """The uid of a connected stream socket's peer (SO_PEERCRED)."""
    try:
        creds = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    except OSError:
        return None
    return struct.unpack("3i", creds)[1]


def trusted(uid: int | None, owner: int | None) -> bool:
    """The peer is the socket file's owner, or root: the daemon, not a socket planted at its path."""
    return uid is not None and (uid == 0 or uid == owner)
