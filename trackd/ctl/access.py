"""Who may use the control sockets: root, the daemon's own user, and members of one group.

The stream socket learns its peer from SO_PEERCRED and SO_PEERGROUPS; the e-stop datagram socket
from each datagram's SCM_CREDENTIALS (uid, gid, pid). A peer whose groups the kernel did not give
is admitted when its uid is in :class:`GroupMembers` (the group's members, resolved ahead of time
and refreshed off the loop, so that the check needs no descriptor and no lookup), else by the
groups /proc/<pid>/status shows (hidden under ProtectProc=invisible) or the passwd/group
databases give. :meth:`AccessPolicy.decide` has three answers: admitted, refused (the peer's
groups are known and lack the group) and unknown (every lookup failed: no descriptor free, NSS
down, no passwd entry). An e-stop is latched on "unknown" (stopping is the safe side); anything
that can move the robot needs "admitted".
"""

from __future__ import annotations

import asyncio
import grp
import os
import pwd
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass

from trackd.errors import TrackdError

# Linux's SO_PEERGROUPS (since 4.13); the socket module does not name it.
SO_PEERGROUPS = getattr(socket, "SO_PEERGROUPS", 59)
# CPython caps getsockopt's buffer at 1024 bytes: 256 groups; more falls back to the passwd database.
_MAX_PEER_GROUPS = 256
#: How long a uid's groups from the databases are reused: a datagram flood must not turn into
#: an NSS lookup per datagram.
ACCOUNT_CACHE_S = 5.0
#: How often the group's members are resolved again (in a thread, never on the e-stop's path).
MEMBERS_REFRESH_S = 30.0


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
        return self._not_a_member(peer)

    def decide(self, peer: PeerCredentials, members: frozenset[int] = frozenset(),
               groups_of: Callable[[PeerCredentials], tuple[int, ...] | None] | None = None) -> Decision:
        """Admitted, refused or unknown. The kernel's groups (SO_PEERGROUPS) decide when it gave
        them; else a uid among ``members`` is admitted, and ``groups_of`` (a lookup that may fail:
        None) decides the rest."""
        if self.admits_without_groups(peer):
            return ADMITTED
        if peer.groups is None and peer.uid in members:
            return ADMITTED
        groups = peer.groups if peer.groups is not None else (groups_of(peer) if groups_of is not None else None)
        if groups is None:
            return Decision(None, f"the groups of uid {peer.uid} could not be looked up")
        return ADMITTED if self.gid in groups else Decision(False, self._not_a_member(peer))

    def _not_a_member(self, peer: PeerCredentials) -> str:
        return f"uid {peer.uid} is not root, the daemon's user or a member of group {self.group_name!r}"


@dataclass(frozen=True, slots=True)
class Decision:
    """``admitted`` True or False, or None when it could not be decided (``why`` says what failed)."""

    admitted: bool | None
    why: str = ""


ADMITTED = Decision(True)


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
    return lookup_account_groups(uid) or ()


def lookup_account_groups(uid: int) -> tuple[int, ...] | None:
    """:func:`account_groups`, or None when the databases could not say: no passwd entry, or
    none could be read (out of descriptors, NSS down; Python reports both as KeyError)."""
    try:
        entry = pwd.getpwuid(uid)
        return tuple(os.getgrouplist(entry.pw_name, entry.pw_gid))
    except (KeyError, OSError):
        return None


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
    """:func:`lookup_account_groups` per uid (a failure too), reused for :data:`ACCOUNT_CACHE_S`."""

    def __init__(self) -> None:
        self._entries: dict[int, tuple[float, tuple[int, ...] | None]] = {}

    def get(self, uid: int) -> tuple[int, ...] | None:
        now = time.monotonic()
        hit = self._entries.get(uid)
        if hit is not None and now - hit[0] < ACCOUNT_CACHE_S:
            return hit[1]
        groups = lookup_account_groups(uid)
        if len(self._entries) > 1024:
            self._entries.clear()
        self._entries[uid] = (now, groups)
        return groups


class GroupMembers:
    """The uids of the group's members (its member list, and the users whose primary group it
    is), resolved from the databases before any e-stop needs them: :meth:`refresh` at start and
    every :data:`MEMBERS_REFRESH_S` in a thread. A lookup that fails keeps what was known."""

    def __init__(self, gid: int) -> None:
        self.gid = gid
        self.uids: frozenset[int] = frozenset()
        self._by_name: dict[str, int] = {}
        self._primary: frozenset[int] = frozenset()

    def refresh(self) -> str | None:
        """Resolve again; returns what failed (one line), or None."""
        try:
            names = grp.getgrgid(self.gid).gr_mem
        except (KeyError, OSError):
            return f"group {self.gid} could not be read from the group database; kept the {len(self.uids)} members known"
        by_name, failed = {}, []
        for name in names:
            try:
                by_name[name] = pwd.getpwnam(name).pw_uid
            except (KeyError, OSError):
                if name in self._by_name:
                    by_name[name] = self._by_name[name]
                failed.append(name)
        try:
            self._primary = frozenset(entry.pw_uid for entry in pwd.getpwall() if entry.pw_gid == self.gid)
        except OSError:
            failed.append("(the passwd database)")
        self._by_name = by_name
        self.uids = frozenset(by_name.values()) | self._primary
        if failed:
            return f"group {self.gid}: no passwd entry could be read for {', '.join(failed[:5])}"
        return None

    async def keep_fresh(self, on_result: Callable[[str | None], None]) -> None:
        """:meth:`refresh` every :data:`MEMBERS_REFRESH_S` in a thread (a slow NSS source never
        holds the loop, and an e-stop never waits for a lookup); ``on_result`` gets each outcome."""
        while True:
            await asyncio.sleep(MEMBERS_REFRESH_S)
            try:
                failure = await asyncio.to_thread(self.refresh)
            except RuntimeError as exc:  # no thread could be started (out of resources)
                failure = f"no thread for the lookup: {exc}"
            on_result(failure)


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
