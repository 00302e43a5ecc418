"""The control socket: a filesystem Unix socket that serves :mod:`trackd.ctl.protocol`, and the
e-stop datagram socket beside it (:mod:`trackd.runtime.estop_server`).

Who may connect is decided twice: the socket file's mode and group (``[control] mode``, ``group``)
let the kernel refuse outsiders at connect(), and every accepted connection's peer credentials
(SO_PEERCRED, SO_PEERGROUPS) are checked again, because a mode can be loosened by mistake. Root,
the daemon's own user and members of the configured group (supplementary groups included) pass.

Each connection is its own task and every target method is a quick, synchronous call on the loop,
so an e-stop never waits behind another client's request; past ``max_clients`` connections a new
one may still send an e-stop and nothing else, and past ``max_connections`` it is closed at once,
so that connections alone never exhaust the daemon's file descriptors (``max_connections`` is
claimed from :data:`trackd.runtime.fds.BUDGET`, which the web view shares). The stream socket can
still be crowded out (a connect() loop keeps its backlog full); the datagram socket cannot.

A peer whose groups could not be looked up (SO_PEERGROUPS failed, not a known member of the
group, the databases unreadable) is served like one past ``max_clients``: an e-stop and nothing
else, logged once and counted in ``lookup_failed``. Only a known non-member is refused outright.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import os
import socket
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trackd.ctl.access import (  # noqa: F401  (re-exported: the server's public names)
    SO_PEERGROUPS,
    AccessPolicy,
    GroupCache,
    GroupMembers,
    PeerCredentials,
    account_groups,
    read_peer_credentials,
    resolve_group,
)
from trackd.ctl.protocol import (
    E_BUSY,
    E_FORBIDDEN,
    E_TIMEOUT,
    E_TOO_LARGE,
    ESTOP_MARK_WINDOW,
    ControlTarget,
    ProtocolError,
    Request,
    decode_request,
    encode_error,
    estop_anyway,
    looks_like_estop,
    respond,
)
from trackd.ctl.socket_file import bind_socket_file, unlink_own
from trackd.logsetup import get_logger
from trackd.runtime.estop_server import EstopDatagramServer
from trackd.runtime.fds import BUDGET, FD_RESERVE, raise_fd_limit  # noqa: F401  (re-exported)

if TYPE_CHECKING:
    from trackd.config import ControlSection

log = get_logger("trackd.control")

#: The most an over-long request is read to find out whether it is an e-stop.
OVERLONG_SCAN_BYTES = 1 << 16
#: accept() failing for want of descriptors: stop accepting for this long, then try again.
ACCEPT_PAUSE_S = 0.1
_OUT_OF_FDS = (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM)


class LineFramer:
    """Splits a byte stream into request lines, refusing any line longer than ``max_bytes``."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._buffer = bytearray()

    def feed(self, data: bytes) -> None:
        self._buffer += data

    @property
    def pending(self) -> bool:
        """Part of a request has arrived (its newline has not)."""
        return bool(self._buffer)

    def partial(self) -> bytes:
        """What has arrived of the current request."""
        return bytes(self._buffer)

    def next_line(self) -> bytes | None:
        end = self._buffer.find(b"\n", 0, self.max_bytes)
        if end < 0:
            if len(self._buffer) >= self.max_bytes:
                raise ProtocolError(E_TOO_LARGE, f"a request is at most {self.max_bytes} bytes including its newline")
            return None
        line = bytes(self._buffer[:end])
        del self._buffer[: end + 1]
        return line.rstrip(b"\r")


class ControlServer:
    """Serves one :class:`~trackd.ctl.protocol.ControlTarget` on ``config.socket`` and its e-stop
    datagram socket (``config.estop_path()``)."""

    def __init__(self, target: ControlTarget, config: ControlSection) -> None:
        self.target = target
        self.config = config
        self.path = Path(config.socket).absolute()
        self.estop_path = Path(config.estop_path()).absolute()
        self.request_timeout_s = float(getattr(config, "request_timeout_s", 2.0))
        self.idle_timeout_s = float(getattr(config, "idle_timeout_s", 60.0))
        self.max_clients = int(getattr(config, "max_clients", 16))
        self.max_connections = max(self.max_clients, int(getattr(config, "max_connections", 256)))
        self._listener: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._clients: set[asyncio.Task[Any]] = set()
        self._inode: tuple[int, int] | None = None
        self._datagrams: EstopDatagramServer | None = None
        self._resume_accepting: asyncio.TimerHandle | None = None
        self._warned: set[str] = set()
        #: uids whose refused connection was logged; later ones are only counted, so a forbidden
        #: local user cannot flood the journal.
        self._warned_uids: set[int] = set()
        self.access: AccessPolicy | None = None
        self.members: GroupMembers | None = None
        self._groups = GroupCache()
        self._refresher: asyncio.Task[None] | None = None
        #: Shown in the daemon's status: connections, refused peers, requests, errors, connections
        #: closed at once over ``max_connections``, accept() failures, and the datagram socket's.
        self.counters = {"connections": 0, "refused_peers": 0, "errors": 0, "requests": 0,
                         "over_limit": 0, "accept_errors": 0, "lookup_failed": 0, "member_refresh_errors": 0}
        self._view = _WithServerCounters(target, self)

    # -- lifecycle -----------------------------------------------------------------------------

    async def start(self) -> None:
        gid, group_name = resolve_group(self.config.group)
        self.access = AccessPolicy(os.geteuid(), gid, group_name)
        self.members = GroupMembers(gid)
        self._refreshed(self.members.refresh())
        self.max_connections = BUDGET.claim(self, "control socket", self.max_connections)
        soft = BUDGET.soft_limit
        self._loop = asyncio.get_running_loop()
        self._listener, self._inode = bind_socket_file(self.path, socket.SOCK_STREAM, self.config.mode, gid, group_name, "control socket")
        self._listener.listen(min(socket.SOMAXCONN, 4096))
        datagrams = EstopDatagramServer(self.estop_path, self.target.estop, self.access, self.counters, self._on_crash,
                                        self.members)
        try:
            datagrams.start(self.config.mode, gid, group_name)
        except BaseException:
            self._close_listener()
            raise
        self._datagrams = datagrams
        self._refresher = self._loop.create_task(self.members.keep_fresh(self._refreshed))
        self._loop.add_reader(self._listener.fileno(), self._accept)
        log.info("control socket listening", path=str(self.path), estop=str(self.estop_path), mode=oct(self.config.mode),
                 group=group_name, max_connections=self.max_connections, fd_limit=soft)

    async def close(self) -> None:
        if self._refresher is not None:
            self._refresher.cancel()
            self._refresher = None
        BUDGET.release(self)
        self._close_listener()
        if self._datagrams is not None:
            self._datagrams.close()
            self._datagrams = None
        for task in list(self._clients):
            task.cancel()
        if self._clients:
            await asyncio.gather(*self._clients, return_exceptions=True)

    def _close_listener(self) -> None:
        if self._resume_accepting is not None:
            self._resume_accepting.cancel()
            self._resume_accepting = None
        if self._listener is not None:
            if self._loop is not None:
                self._loop.remove_reader(self._listener.fileno())
            self._listener.close()
            self._listener = None
        unlink_own(self.path, self._inode)
        self._inode = None

    # -- accepting -----------------------------------------------------------------------------

    def _accept(self) -> None:
        listener, loop = self._listener, self._loop
        assert loop is not None
        for _ in range(64):  # a bounded batch: a connect() loop must not hold the event loop
            if listener is None:
                return
            try:
                conn, _ = listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.counters["accept_errors"] += 1
                if exc.errno in _OUT_OF_FDS:
                    self._warn_once("accept", "control socket: accept() failed, out of file descriptors; pausing "
                                    "accepts briefly (the e-stop socket still serves; further ones are only counted)",
                                    error=exc.strerror)
                    loop.remove_reader(listener.fileno())
                    self._resume_accepting = loop.call_later(ACCEPT_PAUSE_S, self._accept_again)
                else:
                    self._warn_once(f"accept:{exc.errno}", "control socket: accept() failed (further ones are only counted)",
                                    error=exc.strerror or str(exc))
                return
            if len(self._clients) >= self.max_connections:
                self.counters["over_limit"] += 1
                with contextlib.suppress(OSError):
                    conn.send(encode_error(E_BUSY, f"{self.max_connections} connections open; use the e-stop socket"),
                              socket.MSG_DONTWAIT)
                conn.close()
                continue
            conn.setblocking(False)
            task = loop.create_task(self._serve_socket(conn))
            self._clients.add(task)
            task.add_done_callback(self._clients.discard)

    def _refreshed(self, failure: str | None) -> None:
        if failure is not None:
            self.counters["member_refresh_errors"] += 1
            self._warn_once("members", "control group: its members could not all be resolved; the e-stop still "
                            "latches for anyone it cannot check (further failures are only counted)", why=failure)

    def _accept_again(self) -> None:
        self._resume_accepting = None
        if self._listener is not None and self._loop is not None:
            self._loop.add_reader(self._listener.fileno(), self._accept)

    def _warn_once(self, key: str, message: str, **fields: Any) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning(message, **fields)

    # -- one connection ------------------------------------------------------------------------

    async def _serve_socket(self, conn: socket.socket) -> None:
        self.counters["connections"] += 1
        estop_only = f"{self.max_clients} clients connected; only estop is served" if len(self._clients) > self.max_clients else ""
        try:
            reader, writer = await asyncio.open_unix_connection(sock=conn)
        except (OSError, asyncio.CancelledError):
            conn.close()
            return
        try:
            await self._converse(reader, writer, conn, estop_only=estop_only)
        except (TimeoutError, ConnectionError, asyncio.IncompleteReadError, asyncio.CancelledError):
            pass  # the peer went away or stopped reading, or the daemon is stopping: nothing to answer
        except Exception as exc:  # a bug here must cost one connection, never the socket
            self.counters["errors"] += 1
            log.error("control connection failed", error=f"{type(exc).__name__}: {exc}", exc_info=exc)
        finally:
            writer.close()
            with contextlib.suppress(Exception, asyncio.CancelledError):
                async with asyncio.timeout(0.5):
                    await writer.wait_closed()

    async def _converse(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, conn: socket.socket, *,
                        estop_only: str) -> None:
        """``estop_only``: why this connection may only e-stop ("" when it may do anything)."""
        peer = read_peer_credentials(conn)
        assert self.access is not None
        decision = self.access.decide(peer, self.members.uids if self.members else frozenset(),
                                      lambda p: self._groups.get(p.uid))
        if decision.admitted is False:
            self.counters["refused_peers"] += 1
            if peer.uid not in self._warned_uids and len(self._warned_uids) < 64:
                self._warned_uids.add(peer.uid)
                log.warning("control connection refused (further ones from this uid are only counted)",
                            uid=peer.uid, gid=peer.gid, pid=peer.pid)
            await self._send(writer, encode_error(E_FORBIDDEN, decision.why))
            return
        if decision.admitted is None:  # fail safe: an e-stop from it latches, nothing else is served
            self.counters["lookup_failed"] += 1
            self._warn_once("lookup", "control connection from a peer whose groups could not be looked up: "
                            "it may only e-stop (further ones are only counted)", why=decision.why, uid=peer.uid)
            estop_only = f"{decision.why}; only estop is served"
        framer = LineFramer(self.config.max_request_bytes)
        # Past max_clients a connection gets only as long as one request may take.
        idle_s = self.request_timeout_s if estop_only else self.idle_timeout_s
        while True:
            try:
                line = await self._next_line(reader, framer, idle_s)
            except ProtocolError as exc:
                self.counters["errors"] += 1
                await self._send(writer, await self._failed_request(reader, framer, exc))
                return
            if line is None:
                return
            self.counters["requests"] += 1
            if estop_only and not _is_estop(line):
                self.counters["errors"] += 1
                await self._send(writer, encode_error(E_BUSY if decision.admitted else E_FORBIDDEN, estop_only))
                return
            if self._datagrams is not None:
                self._datagrams.poll()  # a waiting e-stop datagram goes before this request, never after it
            reply = respond(self._view, line, self._on_crash)
            if not reply.ok:
                self.counters["errors"] += 1
            await self._send(writer, reply.data)
            if not reply.keep_open:
                return

    async def _failed_request(self, reader: asyncio.StreamReader, framer: LineFramer, exc: ProtocolError) -> bytes:
        """The answer to a request that could not be framed: an e-stop all the same if it is one."""
        partial = framer.partial()
        if exc.code == E_TOO_LARGE and not looks_like_estop(partial):
            partial = await self._scan_overlong(reader, partial)
        if looks_like_estop(partial):
            return estop_anyway(self._view, partial, exc, self._on_crash).data
        return encode_error(exc.code, exc.message)

    async def _scan_overlong(self, reader: asyncio.StreamReader, head: bytes) -> bytes:
        """Read on (to the newline, at most :data:`OVERLONG_SCAN_BYTES`, within the request's
        time) only to learn whether an over-long request is an e-stop; returns the head plus the
        window in which the e-stop's mark was found, or the head alone."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.request_timeout_s
        window, scanned = head[-ESTOP_MARK_WINDOW:], 0
        while scanned < OVERLONG_SCAN_BYTES:
            try:
                chunk = await _read(reader, deadline - loop.time())
            except TimeoutError:
                return head
            if not chunk:
                return head
            end = chunk.find(b"\n")
            window = window[-ESTOP_MARK_WINDOW:] + (chunk if end < 0 else chunk[:end])
            if looks_like_estop(window):
                return head + b" " + window
            if end >= 0:
                return head
            scanned += len(chunk)
        return head

    async def _next_line(self, reader: asyncio.StreamReader, framer: LineFramer, idle_s: float) -> bytes | None:
        """The next request line; None at a clean end of the connection."""
        loop = asyncio.get_running_loop()
        deadline: float | None = None
        while True:
            line = framer.next_line()
            if line is not None:
                return line
            if framer.pending and deadline is None:
                deadline = loop.time() + self.request_timeout_s
            timeout = idle_s if deadline is None else deadline - loop.time()
            try:
                data = await _read(reader, timeout)
            except TimeoutError:
                if deadline is None:
                    raise ProtocolError(E_TIMEOUT, f"no request for {idle_s:g} s; closing") from None
                raise ProtocolError(E_TIMEOUT, f"request not complete within {self.request_timeout_s:g} s") from None
            if not data:
                if framer.pending and looks_like_estop(framer.partial()):
                    raise ProtocolError(E_TIMEOUT, "the connection ended inside the request")
                return None  # EOF; a partial line without its newline is dropped
            framer.feed(data)

    async def _send(self, writer: asyncio.StreamWriter, data: bytes) -> None:
        writer.write(data)
        # A client that never reads must not hold this task (and its buffer) forever.
        async with asyncio.timeout(self.request_timeout_s):
            await writer.drain()

    def _on_crash(self, request: Request, exc: BaseException) -> None:
        log.error("control request crashed", cmd=request.cmd, error=f"{type(exc).__name__}: {exc}", exc_info=exc)


class _WithServerCounters:
    """The target as the protocol sees it: its status also tells how the socket is doing."""

    def __init__(self, target: ControlTarget, server: ControlServer) -> None:
        self._target = target
        self._server = server

    def status(self) -> dict[str, Any]:
        status = dict(self._target.status())
        # Merged, not setdefault: the daemon's own status has a "control" of its counters, and
        # "clients" (connections being served now) is known only here.
        own = status.get("control")
        status["control"] = {**(own if isinstance(own, dict) else {}), **self._server.counters,
                             "clients": len(self._server._clients)}
        return status

    def __getattr__(self, name: str) -> Any:
        return getattr(self._target, name)


async def _read(reader: asyncio.StreamReader, timeout_s: float) -> bytes:
    # asyncio.timeout, not wait_for: Python 3.11's wait_for runs the read as a task of its own,
    # and a cancellation at shutdown could leave the connection's task waiting on it for good.
    async with asyncio.timeout(max(timeout_s, 0.0)):
        return await reader.read(4096)


def _is_estop(line: bytes) -> bool:
    try:
        return decode_request(line).cmd == "estop"
    except ProtocolError:
        return looks_like_estop(line)
