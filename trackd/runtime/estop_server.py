"""The e-stop datagram socket: an e-stop that needs no accept(), no connection and no free slot.

A stream socket can be kept from serving: a connect() loop fills its listen backlog, idle
connections use up the daemon's file descriptors. A datagram needs neither: the kernel queues it
on the one socket the daemon already holds. So ``estop.sock`` (beside ``ctl.sock``, same mode and
group) latches the e-stop on ANY datagram from a peer that is not positively refused
(SCM_CREDENTIALS, checked as the stream socket checks SO_PEERCRED; a peer whose groups no lookup
could tell is latched all the same, logged once and counted in ``estop_lookup_failed``: stopping
is the safe side); its content is only the reason. The daemon answers the
sender's address, when it has one, with one JSON response line, so a sender can confirm.
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

from trackd.ctl.access import AccessPolicy, Decision, GroupCache, GroupMembers, PeerCredentials, process_groups
from trackd.ctl.protocol import (
    E_FORBIDDEN,
    E_INTERNAL,
    Request,
    clean_reason,
    encode_error,
    encode_ok,
)
from trackd.ctl.socket_file import bind_socket_file, unlink_own
from trackd.logsetup import get_logger

log = get_logger("trackd.control")

#: Bytes of a datagram that are read; the rest is cut off by the kernel (and still latches).
MAX_DATAGRAM = 4096
#: Datagrams read per wake-up, so that a flood cannot hold the event loop.
MAX_PER_WAKEUP = 64
DATAGRAM_REASON = "e-stop datagram"
_UCRED = struct.Struct("3i")
# Room for the credentials and a few passed descriptors (closed at once: a sender must not be
# able to fill our descriptor table). Descriptors beyond this are dropped by the kernel.
_ANCILLARY = socket.CMSG_SPACE(_UCRED.size) + socket.CMSG_SPACE(16 * 4)


def datagram_request(data: bytes) -> tuple[str, int | str | None]:
    """(reason, id) from a datagram: a JSON request like the stream socket's, ``{"reason": ...}``,
    or plain text. Anything at all is an e-stop; only the reason depends on the content."""
    text = data.decode("utf-8", "replace")
    try:
        obj = json.loads(text)
    except (ValueError, RecursionError):
        return clean_reason(text, DATAGRAM_REASON), None
    if not isinstance(obj, dict):
        return clean_reason(text, DATAGRAM_REASON), None
    args = obj.get("args")
    reason = args.get("reason") if isinstance(args, dict) else obj.get("reason")
    ident = obj.get("id")
    if isinstance(ident, bool) or not isinstance(ident, (int, str)) or len(str(ident)) > 64:
        ident = None
    return clean_reason(reason, DATAGRAM_REASON), ident


def parse_ancillary(ancdata: list[tuple[int, int, bytes]]) -> PeerCredentials | None:
    """The sender's credentials; any descriptors passed along are closed here."""
    peer = None
    for level, kind, data in ancdata:
        if level != socket.SOL_SOCKET:
            continue
        if kind == socket.SCM_CREDENTIALS and len(data) >= _UCRED.size:
            pid, uid, gid = _UCRED.unpack_from(data)
            peer = PeerCredentials(pid, uid, gid, None)
        elif kind == socket.SCM_RIGHTS:
            for (fd,) in struct.iter_unpack("i", data[: len(data) // 4 * 4]):
                try:
                    os.close(fd)
                except OSError:
                    pass
    return peer


class EstopDatagramServer:
    """Serves ``path``; ``estop(reason)`` is called at once for the first authorised datagram of
    each wake-up (the rest of that batch are answered too: the e-stop is already latched)."""

    def __init__(self, path: Path, estop: Callable[[str], None], access: AccessPolicy, counters: dict[str, int],
                 on_crash: Callable[[Request, BaseException], None], members: GroupMembers | None = None) -> None:
        self.path = path
        self._members = members
        self._estop = estop
        self._access = access
        self._counters = counters
        self._on_crash = on_crash
        self._groups = GroupCache()
        self._sock: socket.socket | None = None
        self._inode: tuple[int, int] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._warned_uids: set[int] = set()
        self._warned_errors: set[str] = set()
        self._warned_lookup = False
        for key in ("estop_datagrams", "estop_refused_peers", "estop_lookup_failed", "estop_replies_dropped", "estop_errors"):
            counters.setdefault(key, 0)

    def start(self, mode: int, gid: int, group: str) -> None:
        sock, self._inode = bind_socket_file(self.path, socket.SOCK_DGRAM, mode, gid, group, "e-stop socket")
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
        self._sock = sock
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(sock.fileno(), self._readable)

    def close(self) -> None:
        if self._sock is not None:
            if self._loop is not None:
                self._loop.remove_reader(self._sock.fileno())
            self._sock.close()
            self._sock = None
        unlink_own(self.path, self._inode)
        self._inode = None

    # -- a wake-up -------------------------------------------------------------------------------

    def poll(self) -> None:
        """Serve whatever datagrams are queued now (one non-blocking receive when none are)."""
        self._readable()

    def _readable(self) -> None:
        sock = self._sock
        if sock is None:
            return
        latched = False
        for _ in range(MAX_PER_WAKEUP):
            try:
                data, ancdata, _flags, address = sock.recvmsg(MAX_DATAGRAM, _ANCILLARY)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self._error("receive failed", exc)
                return
            peer = parse_ancillary(ancdata)
            decision = self._decide(peer)
            if decision.admitted is False:
                self._counters["estop_refused_peers"] += 1
                self._reply(address, encode_error(E_FORBIDDEN, decision.why))
                continue
            if decision.admitted is None:
                self._lookup_failed(peer, decision.why)
            reason, ident = datagram_request(data)
            self._counters["estop_datagrams"] += 1
            if not latched:
                try:
                    self._estop(reason)
                except Exception as exc:
                    self._counters["estop_errors"] += 1
                    self._on_crash(Request("estop", {"reason": reason}, ident), exc)
                    self._reply(address, encode_error(E_INTERNAL, f"estop failed: {type(exc).__name__}", ident))
                    continue
                latched = True
            self._reply(address, encode_ok({"latched": True}, ident))

    def _decide(self, peer: PeerCredentials | None) -> Decision:
        if peer is None:
            return Decision(None, "no sender credentials came with the datagram")
        members = self._members.uids if self._members is not None else frozenset()
        decision = self._access.decide(peer, members, self._groups_of)
        if decision.admitted is False and peer.uid not in self._warned_uids and len(self._warned_uids) < 64:
            self._warned_uids.add(peer.uid)
            log.warning("e-stop datagram refused (further ones from this uid are only counted)",
                        uid=peer.uid, gid=peer.gid, pid=peer.pid)
        return decision

    def _groups_of(self, peer: PeerCredentials) -> tuple[int, ...] | None:
        groups = process_groups(peer.pid, peer.uid)
        return groups if groups is not None else self._groups.get(peer.uid)

    def _lookup_failed(self, peer: PeerCredentials | None, why: str) -> None:
        """An e-stop nobody could authorise is latched: logged once, counted."""
        self._counters["estop_lookup_failed"] += 1
        if not self._warned_lookup:
            self._warned_lookup = True
            log.warning("e-stop datagram latched although its sender could not be authorised "
                        "(further ones are only counted in estop_lookup_failed)", why=why,
                        uid=peer.uid if peer else None, pid=peer.pid if peer else None)

    def _reply(self, address: Any, data: bytes) -> None:
        if not address or self._sock is None:
            return  # an unbound sender cannot be answered; the e-stop is latched all the same
        try:
            self._sock.sendto(data, address)
        except (BlockingIOError, InterruptedError):
            self._counters["estop_replies_dropped"] += 1  # its queue is full: it does not read
        except OSError:
            self._counters["estop_replies_dropped"] += 1  # gone already

    def _error(self, what: str, exc: OSError) -> None:
        self._counters["estop_errors"] += 1
        key = f"{what}:{exc.errno}"
        if key not in self._warned_errors:
            self._warned_errors.add(key)
            log.warning(f"e-stop socket: {what} (further ones are only counted)", error=exc.strerror or str(exc))
