"""``trackctl estop``: both sockets, retried until the daemon itself confirms or the time is up.

A confirmation is believed only when it cannot have come from anyone else:

- the datagram socket is ``connect()``-ed to the daemon's e-stop socket path, so the kernel
  delivers to it only what the socket bound at that path sends (anyone may read our autobind
  address in /proc/net/unix, but a datagram from another socket is refused with EPERM);
- the reply's sender credentials (SCM_CREDENTIALS) and the stream peer's (SO_PEERCRED) must be
  the uid owning the socket file, or root: a socket planted at the path by another user is not
  the daemon;
- the reply must carry the random id of this request (a refusal, sent before the daemon reads
  the request, carries none: it is believed on the credentials alone).

Anything else is ignored and counted; with no real answer by the deadline the e-stop is
reported unconfirmed (exit 3), which does not mean it did not latch.
"""

from __future__ import annotations

import errno
import os
import secrets
import selectors
import socket
import struct
import time
from typing import Any

from trackd.ctl.client import (
    MAX_RESPONSE_BYTES,
    DaemonUnreachable,
    _group_of,
    _unreachable,
)
from trackd.ctl.protocol import (
    E_BUSY,
    E_FORBIDDEN,
    ProtocolError,
    Refused,
    Response,
    clean_reason,
    decode_response,
    encode_request,
    estop_path_for,
)
from trackd.ctl.socket_file import owner_uid, peer_uid, trusted

#: Seconds between datagrams while no answer comes (the last repeats).
DATAGRAM_RETRY_S = (0.02, 0.05, 0.1, 0.2, 0.25)
#: The stream socket is tried too once the datagram has had this long to be answered.
STREAM_AFTER_S = 0.1
STREAM_RETRY_S = (0.05, 0.1, 0.25)
_UCRED = struct.Struct("3i")
_WHY = {errno.ENOENT: "no such socket", errno.ECONNREFUSED: "nothing is listening", errno.EAGAIN: "queue full (EAGAIN)",
        errno.EACCES: "permission denied", errno.EPERM: "permission denied", errno.ECONNRESET: "connection reset",
        errno.EPIPE: "connection closed", errno.ENOTCONN: "not connected"}


def sender_uid(ancdata: list[tuple[int, int, bytes]]) -> int | None:
    """The sender's uid from a datagram's SCM_CREDENTIALS (None when none came)."""
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS and len(data) >= _UCRED.size:
            return _UCRED.unpack_from(data)[1]
    return None


class EstopSender:
    """One ``trackctl estop``: :meth:`run` returns the daemon's result or raises (see module doc)."""

    def __init__(self, path: str, estop_path: str, reason: str, timeout_s: float) -> None:
        self.path, self.estop_path, self.timeout_s = path, estop_path, timeout_s
        self.ident = f"estop-{secrets.token_hex(8)}"
        self.request = encode_request("estop", {"reason": reason}, self.ident)
        self.selector = selectors.DefaultSelector()
        self.start = time.monotonic()
        self.deadline = self.start + timeout_s
        self.dgram: socket.socket | None = None
        self.dgram_owner: int | None = None
        self.dgram_next, self.dgram_tries = self.start, 0
        self.stream: socket.socket | None = None
        self.stream_next, self.stream_tries = self.start + STREAM_AFTER_S, 0
        self.stream_buffer = b""
        self.notes = {"datagram": "not sent", "stream": "not tried"}
        #: Answers not believed: from a sender that does not own the socket, or with another id.
        self.ignored = 0

    def run(self) -> dict[str, Any]:
        try:
            self._open_datagram()
            while True:
                now = time.monotonic()
                if now >= self.deadline:
                    raise self._unconfirmed()
                if now >= self.dgram_next:
                    self._send_datagram(now)
                if self.stream is None and now >= self.stream_next:
                    self._connect_stream(now)
                wake = [self.deadline, self.dgram_next,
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

    def _unconfirmed(self) -> DaemonUnreachable:
        ignored = f"; {self.ignored} answers not from the daemon ignored" if self.ignored else ""
        return _unreachable(
            self.path, f"the e-stop was not confirmed within {self.timeout_s:g} s ({self.estop_path}: "
            f"{self.notes['datagram']}; stream: {self.notes['stream']}{ignored}); a datagram that was sent may "
            "still have latched it: check trackctl status, or stop the robot another way")

    def _believe(self, response: Response, uid: int | None, owner: int | None, where: str) -> dict[str, Any] | None:
        """The result of a genuine confirmation; raises Refused on a genuine refusal."""
        if not trusted(uid, owner):
            self.ignored += 1
            self.notes[where] = f"an answer from uid {uid}, not the socket's owner (uid {owner}): ignored"
            return None
        if response.id != self.ident and not (response.id is None and response.code in (E_FORBIDDEN, E_BUSY)):
            self.ignored += 1
            self.notes[where] = "an answer to another request: ignored"
            return None
        if response.ok:
            return response.result
        if response.code == E_FORBIDDEN:
            raise Refused(f"the daemon refused estop: {response.message}")
        self.notes[where] = f"{response.code}: {response.message}"
        return None

    # -- the datagram ----------------------------------------------------------------------------

    def _open_datagram(self) -> None:
        """The first datagram goes out at once; the socket is made when it is sent."""
        self.dgram_next = self.start

    def _connected_datagram(self) -> socket.socket:
        """A socket connected to the daemon's e-stop socket before it has an address: from the
        moment anyone could learn its address, only that socket may send to it."""
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
            sock.connect(self.estop_path)  # with SO_PASSCRED set, Linux autobinds it here
            if not sock.getsockname():
                sock.bind("")  # an abstract address of our own, so the daemon can answer
        except OSError:
            sock.close()
            raise
        self.dgram_owner = owner_uid(self.estop_path)
        self.selector.register(sock, selectors.EVENT_READ)
        return sock

    def _send_datagram(self, now: float) -> None:
        self.dgram_next = now + DATAGRAM_RETRY_S[min(self.dgram_tries, len(DATAGRAM_RETRY_S) - 1)]
        self.dgram_tries += 1
        try:
            if self.dgram is None:
                self.dgram = self._connected_datagram()
            self.dgram.send(self.request)
            self.notes["datagram"] = f"no answer to {self.dgram_tries} datagrams"
        except OSError as exc:
            self.notes["datagram"] = f"{_WHY.get(exc.errno or 0, exc.strerror or str(exc))} ({self.dgram_tries} tries)"
            if exc.errno in (errno.ENOENT, errno.ECONNREFUSED, errno.EACCES, errno.EPERM):
                self.stream_next = min(self.stream_next, now)  # no point waiting for an answer
            if exc.errno == errno.EAGAIN:
                self.dgram_next = now + 0.005
            else:
                # The daemon's socket is gone (or was never there): a socket no longer connected
                # would take datagrams from anyone; the next try connects a fresh one.
                self._drop_datagram()

    def _drop_datagram(self) -> None:
        if self.dgram is not None:
            self.selector.unregister(self.dgram)
            self.dgram.close()
            self.dgram = None

    def _datagram_answer(self) -> dict[str, Any] | None:
        assert self.dgram is not None
        try:
            data, ancdata, _flags, _address = self.dgram.recvmsg(MAX_RESPONSE_BYTES, socket.CMSG_SPACE(_UCRED.size))
        except OSError:
            return None
        try:
            response = decode_response(data.strip())
        except ProtocolError:
            self.ignored += 1
            self.notes["datagram"] = "an answer that is not JSON"
            return None
        return self._believe(response, sender_uid(ancdata), self.dgram_owner, "datagram")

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
                owner, uid = owner_uid(self.path), peer_uid(sock)
                if not trusted(uid, owner):
                    # Not told the reason: whoever this is, it is not the daemon.
                    self.ignored += 1
                    self.notes["stream"] = f"served by uid {uid}, not the socket's owner (uid {owner}): not used"
                    self._drop_stream()
                    return None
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
            if len(self.stream_buffer) > MAX_RESPONSE_BYTES:
                self.notes["stream"] = "an answer too long to be the daemon's"
                self._drop_stream()
            return None
        line = self.stream_buffer.split(b"\n", 1)[0]
        self._drop_stream()
        try:
            response = decode_response(line)
        except ProtocolError:
            self.notes["stream"] = "an answer that is not JSON"
            return None
        # The peer was checked at connect; the id is checked as for a datagram.
        result = self._believe(response, 0, 0, "stream")
        if result is None and response.code != E_BUSY:
            self.stream_next = time.monotonic() + STREAM_RETRY_S[-1]
        return result

    def _drop_stream(self) -> None:
        if self.stream is not None:
            self.selector.unregister(self.stream)
            self.stream.close()
            self.stream = None


def send_estop(socket_path: str, reason: str, *, timeout_s: float = 3.0, estop_socket: str | None = None) -> dict[str, Any]:
    """Latch the daemon's e-stop and return its confirmation (what ``trackctl estop`` does).

    A datagram goes to the e-stop socket first (it needs no accept(): a full backlog or a daemon
    out of file descriptors cannot stop it); if no answer comes within
    :data:`STREAM_AFTER_S`, the stream socket is tried too. Both are
    retried until the daemon itself confirms (its socket's owner, this request's id) or ``timeout_s`` is up: :class:`DaemonUnreachable` (exit 3),
    one line saying what each socket answered. :class:`~trackd.ctl.protocol.Refused` (exit 1)
    when the daemon refuses this user.
    """
    return EstopSender(socket_path, estop_socket or estop_path_for(socket_path), clean_reason(reason), timeout_s).run()
