"""A blocking client of the control socket, for ``trackctl`` and scripts.

Errors carry ``trackctl``'s exit statuses: :class:`DaemonUnreachable` (3) when nothing answers on
the socket, :class:`~trackd.ctl.protocol.Refused` (1) when the daemon declines or the caller may
not use it, :class:`~trackd.errors.UsageError` (2) when the daemon calls the request invalid.
"""

from __future__ import annotations

import errno
import os
import socket
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from trackd.ctl.protocol import (
    E_BAD_ARGS,
    E_REFUSED,
    E_UNKNOWN,
    ProtocolError,
    Refused,
    decode_response,
    encode_request,
    estop_path_for,
)
from trackd.ctl.socket_file import owner_uid, peer_uid, trusted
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
        except TimeoutError:
            sock.close()
            raise _unreachable(self.path, f"no connection within {self.timeout_s:g} s") from None
        except OSError as exc:
            sock.close()
            raise _unreachable(self.path, exc.strerror or str(exc)) from None
        owner, uid = owner_uid(self.path), peer_uid(sock)
        if not trusted(uid, owner):
            sock.close()
            raise _unreachable(self.path, f"it is served by uid {uid}, not by the socket file's owner (uid {owner}), "
                               "so not by trackd")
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
        except TimeoutError:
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
