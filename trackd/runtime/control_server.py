"""The control socket: a filesystem Unix socket that serves :mod:`trackd.ctl.protocol`.

Who may connect is decided twice: the socket file's mode and group (``[control] mode``, ``group``)
let the kernel refuse outsiders at connect(), and every accepted connection's peer credentials
(SO_PEERCRED, SO_PEERGROUPS) are checked again, because a mode can be loosened by mistake. Root,
the daemon's own user and members of the configured group (supplementary groups included) pass.

Each connection is its own task and every target method is a quick, synchronous call on the loop,
so an e-stop never waits behind another client's request; past ``max_clients`` connections a new
one may still send an e-stop and nothing else.
"""

from __future__ import annotations

import asyncio
import contextlib
import grp
import os
import pwd
import socket
import stat
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trackd.ctl.protocol import (
    E_BUSY,
    E_FORBIDDEN,
    E_TIMEOUT,
    E_TOO_LARGE,
    ControlTarget,
    ProtocolError,
    Request,
    decode_request,
    encode_error,
    respond,
)
from trackd.errors import TrackdError
from trackd.logsetup import get_logger

if TYPE_CHECKING:
    from trackd.config import ControlSection

log = get_logger("trackd.control")

# Linux's SO_PEERGROUPS (since 4.13); the socket module does not name it.
SO_PEERGROUPS = getattr(socket, "SO_PEERGROUPS", 59)
# CPython caps getsockopt's buffer at 1024 bytes: 256 groups; more falls back to the passwd database.
_MAX_PEER_GROUPS = 256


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

    def refusal(self, peer: PeerCredentials, account_groups: tuple[int, ...] = ()) -> str | None:
        """None when the peer may use the socket, else why not (one line, for the peer)."""
        if peer.uid == 0 or peer.uid == self.daemon_uid:
            return None
        groups = peer.groups if peer.groups is not None else account_groups
        if peer.gid == self.gid or self.gid in groups:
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
    """Serves one :class:`~trackd.ctl.protocol.ControlTarget` on ``config.socket``."""

    def __init__(self, target: ControlTarget, config: ControlSection) -> None:
        self.target = target
        self.config = config
        self.path = Path(config.socket).absolute()
        self.request_timeout_s = float(getattr(config, "request_timeout_s", 2.0))
        self.idle_timeout_s = float(getattr(config, "idle_timeout_s", 60.0))
        self.max_clients = int(getattr(config, "max_clients", 16))
        self._server: asyncio.AbstractServer | None = None
        self._clients: set[asyncio.Task[Any]] = set()
        self._inode: tuple[int, int] | None = None
        self.access: AccessPolicy | None = None
        #: Connections refused, requests answered with an error: shown in the daemon's status.
        self.counters = {"connections": 0, "refused_peers": 0, "errors": 0, "requests": 0}
        self._view = _WithServerCounters(target, self)

    # -- lifecycle -----------------------------------------------------------------------------

    async def start(self) -> None:
        gid, group_name = resolve_group(self.config.group)
        self.access = AccessPolicy(os.geteuid(), gid, group_name)
        sock = self._bind(gid)
        self._server = await asyncio.start_unix_server(self._serve_connection, sock=sock)
        log.info("control socket listening", path=str(self.path), mode=oct(self.config.mode), group=group_name)

    def _bind(self, gid: int) -> socket.socket:
        path = self.path
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise TrackdError(f"cannot create {path.parent} for the control socket: {exc.strerror}") from None
        self._remove_stale(path)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            sock.bind(str(path))
            # The file exists with the umask's mode for an instant; the peer check covers it.
            os.chmod(path, self.config.mode)
            try:
                os.chown(path, -1, gid)
            except PermissionError:
                path.unlink(missing_ok=True)
                sock.close()
                raise TrackdError(
                    f"cannot give the control socket {path} to group {self.config.group!r}: the daemon's user "
                    "must be a member of it (or run as root); or set [control] group = \"\""
                ) from None
            st = path.stat()
            self._inode = (st.st_dev, st.st_ino)
        except OSError as exc:
            sock.close()
            hint = "use a shorter [control] socket path (at most 107 bytes)" if len(str(path)) > 107 else "check its directory"
            raise TrackdError(f"cannot serve the control socket {path}: {exc.strerror or exc}; {hint}") from None
        sock.setblocking(False)
        return sock

    @staticmethod
    def _remove_stale(path: Path) -> None:
        try:
            st = path.lstat()
        except FileNotFoundError:
            return
        if not stat.S_ISSOCK(st.st_mode):
            raise TrackdError(f"{path} exists and is not a socket; remove it or change [control] socket")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        probe.settimeout(0.5)
        try:
            probe.connect(str(path))
        except OSError:
            path.unlink(missing_ok=True)  # nobody listens: left behind by a crash
            return
        finally:
            probe.close()
        raise TrackdError(f"another process already serves {path}; stop it first (is trackd running twice?)")

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for task in list(self._clients):
            task.cancel()
        if self._clients:
            await asyncio.gather(*self._clients, return_exceptions=True)
        if self._server is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 1.0)
            self._server = None
        self._unlink_own_socket()

    def _unlink_own_socket(self) -> None:
        try:
            st = self.path.lstat()
        except OSError:
            return
        if (st.st_dev, st.st_ino) == self._inode:  # never remove a successor's socket
            self.path.unlink(missing_ok=True)
        self._inode = None

    # -- one connection ------------------------------------------------------------------------

    async def _serve_connection(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._clients.add(task)
        self.counters["connections"] += 1
        try:
            await self._converse(reader, writer, estop_only=len(self._clients) > self.max_clients)
        except (ConnectionError, asyncio.TimeoutError, asyncio.IncompleteReadError):
            pass  # the peer went away or stopped reading: nothing to answer
        finally:
            self._clients.discard(task)
            writer.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(writer.wait_closed(), 0.5)

    async def _converse(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, *, estop_only: bool) -> None:
        peer = read_peer_credentials(writer.get_extra_info("socket"))
        assert self.access is not None
        refusal = self.access.refusal(peer, account_groups(peer.uid) if peer.groups is None else ())
        if refusal is not None:
            self.counters["refused_peers"] += 1
            log.warning("control connection refused", uid=peer.uid, gid=peer.gid, pid=peer.pid)
            await self._send(writer, encode_error(E_FORBIDDEN, refusal))
            return
        framer = LineFramer(self.config.max_request_bytes)
        while True:
            try:
                line = await self._next_line(reader, framer)
            except ProtocolError as exc:
                self.counters["errors"] += 1
                await self._send(writer, encode_error(exc.code, exc.message))
                return
            if line is None:
                return
            self.counters["requests"] += 1
            if estop_only and not _is_estop(line):
                self.counters["errors"] += 1
                await self._send(writer, encode_error(E_BUSY, f"{self.max_clients} clients connected; only estop is served"))
                return
            reply = respond(self._view, line, self._on_crash)
            if not reply.ok:
                self.counters["errors"] += 1
            await self._send(writer, reply.data)
            if not reply.keep_open:
                return

    async def _next_line(self, reader: asyncio.StreamReader, framer: LineFramer) -> bytes | None:
        """The next request line; None at a clean end of the connection or after an idle spell."""
        loop = asyncio.get_running_loop()
        deadline: float | None = None
        while True:
            line = framer.next_line()
            if line is not None:
                return line
            if framer.pending and deadline is None:
                deadline = loop.time() + self.request_timeout_s
            timeout = self.idle_timeout_s if deadline is None else deadline - loop.time()
            try:
                data = await asyncio.wait_for(reader.read(4096), max(timeout, 0.0))
            except asyncio.TimeoutError:
                if deadline is None:
                    raise ProtocolError(E_TIMEOUT, f"no request for {self.idle_timeout_s:g} s; closing") from None
                raise ProtocolError(E_TIMEOUT, f"request not complete within {self.request_timeout_s:g} s") from None
            if not data:
                return None  # EOF; a partial line without its newline is dropped
            framer.feed(data)

    async def _send(self, writer: asyncio.StreamWriter, data: bytes) -> None:
        writer.write(data)
        # A client that never reads must not hold this task (and its buffer) forever.
        await asyncio.wait_for(writer.drain(), self.request_timeout_s)

    def _on_crash(self, request: Request, exc: BaseException) -> None:
        log.error("control request crashed", cmd=request.cmd, error=f"{type(exc).__name__}: {exc}", exc_info=exc)


class _WithServerCounters:
    """The target as the protocol sees it: its status also tells how the socket is doing."""

    def __init__(self, target: ControlTarget, server: ControlServer) -> None:
        self._target = target
        self._server = server

    def status(self) -> dict[str, Any]:
        status = dict(self._target.status())
        status.setdefault("control", {**self._server.counters, "clients": len(self._server._clients)})
        return status

    def __getattr__(self, name: str) -> Any:
        return getattr(self._target, name)


def _is_estop(line: bytes) -> bool:
    try:
        return decode_request(line).cmd == "estop"
    except ProtocolError:
        return False
