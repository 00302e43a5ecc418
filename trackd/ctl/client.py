"""A blocking client of the control socket, for ``trackctl`` and scripts.

Errors carry ``trackctl``'s exit statuses: :class:`DaemonUnreachable` (3) when nothing answers on
the socket, :class:`~trackd.ctl.protocol.Refused` (1) when the daemon declines or the caller may
not use it, :class:`~trackd.errors.UsageError` (2) when the daemon calls the request invalid.
"""

from __future__ import annotations

import errno
import os
import selectors
import socket
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from trackd.ctl.protocol import (
    E_BAD_ARGS,
    E_BUSY,
    E_FORBIDDEN,
    E_REFUSED,
    E_UNKNOWN,
    ProtocolError,
    Refused,
    clean_reason,
    decode_response,
    encode_request,
    estop_path_for,
)
from trackd.errors import TrackdError, UsageError

DEFAULT_SOCKET = "/run/trackd/ctl.sock"
ENV_SOCKET = "TRACKD_SOCKET"
#: A response is a status dict at most; anything longer is not our daemon.
MAX_RESPONSE_BYTES = 1 << 20


class DaemonUnreachable(TrackdError):
    exit_code = 3


def resolve_socket(flag: str | None = None, config_file: str | None = None, environ: Mapping[str, str] | None = None) -> str:
    """``--socket``, else ``$TRACKD_SOCKET``, else ``--config``'s ``[control] socket``, else the default."""
    environ = os.environ if environ is None else environ
    if flag:
        return flag
    if environ.get(ENV_SOCKET):
        return environ[ENV_SOCKET]
    if config_file:
        from trackd.config import load_config

        return load_config(config_file).control.socket
    return DEFAULT_SOCKET


def resolve_estop_socket(socket_path: str, config_file: str | None = None) -> str:
    """``--config``'s ``[control] estop_socket`` (or its default), else estop.sock beside the socket."""
    if config_file:
        from trackd.config import load_config

        control = load_config(config_file).control
        if control.socket == socket_path:
            return control.estop_path()
    return estop_path_for(socket_path)


def _unreachable(path: str, why: str) -> DaemonUnreachable:
    return DaemonUnreachable(
        f"cannot reach trackd at {path}: {why}; check that trackd is running (systemctl status trackd) "
        f"and that --socket, ${ENV_SOCKET} or --config name its [control] socket"
    )


class ControlClient:
    """One connection; ``request`` may be called many times (``trackctl watch`` does)."""

    def __init__(self, path: str | os.PathLike[str], timeout_s: float = 3.0) -> None:
        self.path = str(path)
        self.timeout_s = timeout_s
        self._sock: socket.socket | None = None
        self._buffer = b""
        self._next_id = 1

    def __enter__(self) -> ControlClient:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def connect(self) -> None:
        if self._sock is not None:
            return
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(self.timeout_s)
        try:
            sock.connect(self.path)
        except FileNotFoundError:
            sock.close()
            raise _unreachable(self.path, "no such socket") from None
        except ConnectionRefusedError:
            sock.close()
            raise _unreachable(self.path, "nothing is listening (a socket left by a stopped daemon?)") from None
        except PermissionError:
            sock.close()
            group = _group_of(self.path)
            raise Refused(f"permission denied on {self.path}: only root, the daemon's user and group {group!r} may use it") from None
        except socket.timeout:
            sock.close()
            raise _unreachable(self.path, f"no connection within {self.timeout_s:g} s") from None
        except OSError as exc:
            sock.close()
            raise _unreachable(self.path, exc.strerror or str(exc)) from None
        self._sock = sock
        self._buffer = b""

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def request(self, cmd: str, args: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Send one request and return its result; raises on an error response (see module doc)."""
        self.connect()
        assert self._sock is not None
        ident = self._next_id
        self._next_id += 1
        try:
            try:
                self._sock.sendall(encode_request(cmd, args, ident))
            except (BrokenPipeError, ConnectionResetError):
                pass  # a server that refuses us answers first and closes: read why
            line = self._read_line()
        except socket.timeout:
            self.close()
            raise _unreachable(self.path, f"no answer within {self.timeout_s:g} s (daemon stuck?)") from None
        except OSError as exc:
            self.close()
            if exc.errno in (errno.EPIPE, errno.ECONNRESET):
                raise _unreachable(self.path, "the daemon closed the connection") from None
            raise _unreachable(self.path, exc.strerror or str(exc)) from None
        try:
            response = decode_response(line)
        except ProtocolError as exc:
            self.close()
            raise _unreachable(self.path, exc.message) from None
        if response.ok:
            return response.result
        if response.code in (E_BAD_ARGS, E_UNKNOWN):
            raise UsageError(f"the daemon rejected {cmd}: {response.message}")
        if response.code == E_REFUSED:
            raise Refused(f"the daemon refused {cmd}: {response.message}")
        raise Refused(f"{cmd} failed: {response.message} ({response.code})")

    def _read_line(self) -> bytes:
        assert self._sock is not None
        while b"\n" not in self._buffer:
            if len(self._buffer) > MAX_RESPONSE_BYTES:
                raise OSError(errno.EMSGSIZE, "response too long")
            chunk = self._sock.recv(65536)
            if not chunk:
                raise OSError(errno.ECONNRESET, "the daemon closed the connection")
            self._buffer += chunk
        line, _, self._buffer = self._buffer.partition(b"\n")
        return line


def _group_of(path: str) -> str:
    import grp

    try:
        gid = Path(path).stat().st_gid
        return grp.getgrgid(gid).gr_name
    except (OSError, KeyError):
        return "?"


# ---------------------------------------------------------------------------------------------
# The e-stop: both sockets, retried until the daemon confirms or the time is up

#: Seconds between datagrams while no answer comes (the last repeats).
DATAGRAM_RETRY_S = (0.02, 0.05, 0.1, 0.2, 0.25)
#: The stream socket is tried too once the datagram has had this long to be answered.
STREAM_AFTER_S = 0.1
STREAM_RETRY_S = (0.05, 0.1, 0.25)
_WHY = {errno.ENOENT: "no such socket", errno.ECONNREFUSED: "nothing is listening", errno.EAGAIN: "queue full (EAGAIN)",
        errno.EACCES: "permission denied", errno.EPERM: "permission denied", errno.ECONNRESET: "connection reset",
        errno.EPIPE: "connection closed"}


def send_estop(socket_path: str, reason: str, *, timeout_s: float = 3.0, estop_socket: str | None = None) -> dict[str, Any]:
    """Latch the daemon's e-stop and return its confirmation (what ``trackctl estop`` does).

    A datagram goes to the e-stop socket first (it needs no accept(): a full backlog or a daemon
    out of file descriptors cannot stop it); if no answer comes within :data:`STREAM_AFTER_S`,
    the stream socket is tried too. Both are retried until one confirms or ``timeout_s`` is up:
    :class:`DaemonUnreachable` (exit 3), one line saying what each socket answered.
    :class:`~trackd.ctl.protocol.Refused` (exit 1) when the daemon refuses this user.
    """
    return _Estop(socket_path, estop_socket or estop_path_for(socket_path), clean_reason(reason), timeout_s).run()


class _Estop:
    def __init__(self, path: str, estop_path: str, reason: str, timeout_s: float) -> None:
        self.path, self.estop_path, self.timeout_s = path, estop_path, timeout_s
        self.request = encode_request("estop", {"reason": reason}, f"estop-{os.getpid()}")
        self.selector = selectors.DefaultSelector()
        self.start = time.monotonic()
        self.deadline = self.start + timeout_s
        self.dgram: socket.socket | None = None
        self.dgram_next, self.dgram_tries = self.start, 0
        self.stream: socket.socket | None = None
        self.stream_next, self.stream_tries = self.start + STREAM_AFTER_S, 0
        self.stream_buffer = b""
        self.notes = {"datagram": "not sent", "stream": "not tried"}

    def run(self) -> dict[str, Any]:
        try:
            self._open_datagram()
            while True:
                now = time.monotonic()
                if now >= self.deadline:
                    raise _unreachable(self.path, f"the e-stop was not confirmed within {self.timeout_s:g} s "
                                       f"({self.estop_path}: {self.notes['datagram']}; stream: {self.notes['stream']})")
                if self.dgram is not None and now >= self.dgram_next:
                    self._send_datagram(now)
                if self.stream is None and now >= self.stream_next:
                    self._connect_stream(now)
                wake = [self.deadline, self.dgram_next if self.dgram is not None else self.deadline,
                        self.stream_next if self.stream is None else self.deadline]
                for key, mask in self.selector.select(max(0.0, min(wake) - time.monotonic())):
                    result = self._datagram_answer() if key.fileobj is self.dgram else self._stream_event(mask)
                    if result is not None:
                        return result
        finally:
            for sock in (self.dgram, self.stream):
                if sock is not None:
                    sock.close()
            self.selector.close()

    # -- the datagram ----------------------------------------------------------------------------

    def _open_datagram(self) -> None:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            sock.bind("")  # an abstract address of our own, so the daemon can answer
        except OSError as exc:
            sock.close()
            self.notes["datagram"] = f"cannot bind a reply address: {exc.strerror}"
            self.stream_next = self.start
            return
        sock.setblocking(False)
        self.dgram = sock
        self.selector.register(sock, selectors.EVENT_READ)

    def _send_datagram(self, now: float) -> None:
        assert self.dgram is not None
        self.dgram_next = now + DATAGRAM_RETRY_S[min(self.dgram_tries, len(DATAGRAM_RETRY_S) - 1)]
        self.dgram_tries += 1
        try:
            self.dgram.sendto(self.request, self.estop_path)
            self.notes["datagram"] = f"no answer to {self.dgram_tries} datagrams"
        except OSError as exc:
            self.notes["datagram"] = f"{_WHY.get(exc.errno or 0, exc.strerror or str(exc))} ({self.dgram_tries} tries)"
            if exc.errno in (errno.ENOENT, errno.ECONNREFUSED, errno.EACCES, errno.EPERM):
                self.stream_next = min(self.stream_next, now)  # no point waiting for an answer
            if exc.errno == errno.EAGAIN:
                self.dgram_next = now + 0.005

    def _datagram_answer(self) -> dict[str, Any] | None:
        assert self.dgram is not None
        try:
            data = self.dgram.recv(MAX_RESPONSE_BYTES)
        except OSError:
            return None
        try:
            response = decode_response(data.strip())
        except ProtocolError:
            self.notes["datagram"] = "an answer that is not JSON"
            return None
        if response.ok:
            return response.result
        if response.code == E_FORBIDDEN:
            raise Refused(f"the daemon refused estop: {response.message}")
        self.notes["datagram"] = f"{response.code}: {response.message}"
        return None

    # -- the stream socket -----------------------------------------------------------------------

    def _connect_stream(self, now: float) -> None:
        self.stream_next = now + STREAM_RETRY_S[min(self.stream_tries, len(STREAM_RETRY_S) - 1)]
        self.stream_tries += 1
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.setblocking(False)
        code = sock.connect_ex(self.path)
        if code in (errno.EACCES, errno.EPERM):
            sock.close()
            raise Refused(f"permission denied on {self.path}: only root, the daemon's user and group "
                          f"{_group_of(self.path)!r} may use it")
        if code not in (0, errno.EINPROGRESS):
            sock.close()
            self.notes["stream"] = f"{_WHY.get(code, os.strerror(code))} ({self.stream_tries} tries)"
            return
        self.stream, self.stream_buffer = sock, b""
        self.selector.register(sock, selectors.EVENT_WRITE)

    def _stream_event(self, mask: int) -> dict[str, Any] | None:
        sock = self.stream
        assert sock is not None
        try:
            if mask & selectors.EVENT_WRITE:
                error = sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
                if error:
                    raise OSError(error, os.strerror(error))
                sock.send(self.request)  # a few hundred bytes: one send on a fresh socket
                self.selector.modify(sock, selectors.EVENT_READ)
                self.notes["stream"] = "sent, no answer yet"
                return None
            chunk = sock.recv(65536)
            if not chunk:
                raise OSError(errno.EPIPE, "closed")
        except OSError as exc:
            self.notes["stream"] = f"{_WHY.get(exc.errno or 0, exc.strerror or str(exc))} ({self.stream_tries} tries)"
            self._drop_stream()
            return None
        self.stream_buffer += chunk
        if b"\n" not in self.stream_buffer:
            return None
        line = self.stream_buffer.split(b"\n", 1)[0]
        self._drop_stream()
        try:
            response = decode_response(line)
        except ProtocolError:
            self.notes["stream"] = "an answer that is not JSON"
            return None
        if response.ok:
            return response.result
        if response.code == E_FORBIDDEN:
            raise Refused(f"the daemon refused estop: {response.message}")
        self.notes["stream"] = f"{response.code}: {response.message}"
        if response.code != E_BUSY:
            self.stream_next = time.monotonic() + STREAM_RETRY_S[-1]
        return None

    def _drop_stream(self) -> None:
        if self.stream is not None:
            self.selector.unregister(self.stream)
            self.stream.close()
            self.stream = None
