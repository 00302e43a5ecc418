"""Who may use the control sockets: root, the daemon's own user, and members of one group.

The stream socket learns its peer from SO_PEERCRED and SO_PEERGROUPS; the e-stop datagram socket
from each datagram's SCM_CREDENTIALS (uid, gid, pid), with the supplementary groups read from
/proc/<pid>/status when the daemon may see it, else from the passwd/group databases.
"""

from __future__ import annotations

import grp
import os
import pwd
import socket
import struct
import time
from dataclasses import dataclass

from trackd.errors import TrackdError

# Linux's SO_PEERGROUPS (since 4.13); the socket module does not name it.
SO_PEERGROUPS = getattr(socket, "SO_PEERGROUPS", 59)
# CPython caps getsockopt's buffer at 1024 bytes: 256 groups; more falls back to the passwd database.
_MAX_PEER_GROUPS = 256
#: How long a uid's groups from the databases are reused: a datagram flood must not turn into
#: an NSS lookup per datagram.
ACCOUNT_CACHE_S = 5.0


@dataclass(frozen=True, slots=True)
class PeerCredentials:
    pid: int
    uid: int
    gid: int
    #: Supplementary groups of the connecting process; None where the kernel could not say.
    groups: tuple[int, ...] | None = None


@dataclass(frozen=True, slots=True)
class AccessPolicy:
    """Root, the daemon's user, and members of one group (primary or supplementary)."""

    daemon_uid: int
    gid: int
    group_name: str

    def admits_without_groups(self, peer: PeerCredentials) -> bool:
        """Decided by uid and primary gid alone (no lookup, no file descriptor needed)."""
        return peer.uid == 0 or peer.uid == self.daemon_uid or peer.gid == self.gid

    def refusal(self, peer: PeerCredentials, account_groups: tuple[int, ...] = ()) -> str | None:
        """None when the peer may use the socket, else why not (one line, for the peer)."""
        if self.admits_without_groups(peer):
            return None
        groups = peer.groups if peer.groups is not None else account_groups
        if self.gid in groups:
            return None
        return f"uid {peer.uid} is not root, the daemon's user or a member of group {self.group_name!r}"


def read_peer_credentials(sock: socket.socket) -> PeerCredentials:
    pid, uid, gid = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i")))
    groups: tuple[int, ...] | None
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, SO_PEERGROUPS, 4 * _MAX_PEER_GROUPS)
        groups = struct.unpack(f"{len(raw) // 4}I", raw[: len(raw) // 4 * 4])
    except OSError:
        groups = None
    return PeerCredentials(pid, uid, gid, groups)


def account_groups(uid: int) -> tuple[int, ...]:
    """The groups the passwd/group databases give a user (fallback when the kernel cannot say)."""
    try:
        entry = pwd.getpwuid(uid)
        return tuple(os.getgrouplist(entry.pw_name, entry.pw_gid))
    except (KeyError, OSError):
        return ()


def process_groups(pid: int, uid: int) -> tuple[int, ...] | None:
    """A process's supplementary groups from /proc, or None when it cannot be read (hidden by
    ProtectProc=, gone, or its real uid is not ``uid``: the pid was reused)."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii", errors="replace") as status:
            fields = dict(line.split(":", 1) for line in status if ":" in line)
        if int(fields["Uid"].split()[0]) != uid:
            return None
        return tuple(int(g) for g in fields["Groups"].split())
    except (OSError, KeyError, ValueError, IndexError):
        return None


class GroupCache:
    """:func:`account_groups` per uid, reused for :data:`ACCOUNT_CACHE_S`."""

    def __init__(self) -> None:
        self._entries: dict[int, tuple[float, tuple[int, ...]]] = {}

    def get(self, uid: int) -> tuple[int, ...]:
        now = time.monotonic()
        hit = self._entries.get(uid)
        if hit is not None and now - hit[0] < ACCOUNT_CACHE_S:
            return hit[1]
        groups = account_groups(uid)
        if len(self._entries) > 1024:
            self._entries.clear()
        self._entries[uid] = (now, groups)
        return groups


def resolve_group(name: str) -> tuple[int, str]:
    """``[control] group`` → (gid, name); "" is the daemon's own group."""
    if not name:
        gid = os.getegid()
        try:
            return gid, grp.getgrgid(gid).gr_name
        except KeyError:
            return gid, str(gid)
    try:
        return grp.getgrnam(name).gr_gid, name
    except KeyError:
        raise TrackdError(
            f"[control] group {name!r} does not exist; create it (systemd-sysusers, groupadd) "
            "or set group = \"\" for the daemon's own group"
        ) from None
