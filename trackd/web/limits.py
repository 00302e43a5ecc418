"""What one TCP connection to the web view may hold, and for how long.

aiohttp has no connection limit and no timeout before a connection's first request, so every
connection passes :class:`Gate` first: past ``max_connections`` in all, or
``max_connections_per_peer`` from one address, it is answered 503 and closed before aiohttp sees
it. :meth:`Connections.sweep` (a few times a second) aborts a connection that sends no whole
request within ``header_timeout_s``, one idle for ``idle_timeout_s`` between requests, one that
spends more than ``request_timeout_s`` on a request or on having its answer read (a client that
never reads loses its slot), but never a page's event stream, which has its own send timeout.

:class:`RequestErrors` is the aiohttp server's logger: a malformed request (a duplicate or
missing Host header, a bad line) is answered 400 by aiohttp and only logged here, once per kind,
without a traceback; every one is counted.
"""

from __future__ import annotations

import asyncio
import fcntl
import struct
import termios
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from trackd.logsetup import get_logger

log = get_logger("trackd.web")

_BUSY = (b"HTTP/1.1 503 Service Unavailable\r\nContent-Type: text/plain; charset=utf-8\r\n"
         b"Connection: close\r\nContent-Length: %d\r\n\r\n%s")


@dataclass(eq=False)
class Connection:
    peer: str
    opened: float
    #: When its last request began or ended; None before its first request.
    active: float | None = None
    in_request: bool = False
    streaming: bool = False
    #: Since when its answer has sat unread in the send buffer.
    unread_since: float | None = None


@dataclass
class Limits:
    max_connections: int
    per_peer: int
    header_timeout_s: float
    idle_timeout_s: float
    request_timeout_s: float


class Connections:
    def __init__(self, limits: Limits, clock: Callable[[], float] = time.monotonic) -> None:
        self.limits = limits
        self.clock = clock
        self.open: dict[asyncio.BaseTransport, Connection] = {}
        self.counters = {"refused_full": 0, "refused_peer_full": 0, "closed_header_timeout": 0,
                         "closed_idle": 0, "closed_slow": 0}

    def admit(self, transport: asyncio.BaseTransport) -> str | None:
        """Track ``transport``; or why not (it is over a limit)."""
        self._forget_closed()
        peername = transport.get_extra_info("peername")
        peer = str(peername[0]) if isinstance(peername, tuple) and peername else "?"
        if len(self.open) >= self.limits.max_connections:
            self.counters["refused_full"] += 1
            return f"{self.limits.max_connections} connections open; try again later"
        if sum(1 for c in self.open.values() if c.peer == peer) >= self.limits.per_peer:
            self.counters["refused_peer_full"] += 1
            return f"{self.limits.per_peer} connections open from {peer}; close some"
        self.open[transport] = Connection(peer, self.clock())
        return None

    def begin(self, transport: Any, *, streaming: bool = False) -> None:
        conn = self.open.get(transport)
        if conn is not None:
            conn.in_request, conn.streaming, conn.active = True, conn.streaming or streaming, self.clock()

    def stream(self, transport: Any) -> None:
        conn = self.open.get(transport)
        if conn is not None:
            conn.streaming = True

    def end(self, transport: Any) -> None:
        conn = self.open.get(transport)
        if conn is not None:
            conn.in_request, conn.streaming, conn.active = False, False, self.clock()

    def sweep(self) -> None:
        """Abort each connection over its time (see the module's doc)."""
        self._forget_closed()
        now, lim = self.clock(), self.limits
        for transport, conn in list(self.open.items()):
            if conn.streaming:
                continue
            why = None
            buffered = _buffered(transport)
            if buffered:
                conn.unread_since = conn.unread_since if conn.unread_since is not None else now
            else:
                conn.unread_since = None
            if conn.active is None:
                why = "closed_header_timeout" if now - conn.opened > lim.header_timeout_s else None
            elif conn.unread_since is not None and now - conn.unread_since > lim.request_timeout_s:
                why = "closed_slow"
            elif conn.in_request:
                why = "closed_slow" if now - conn.active > lim.request_timeout_s else None
            elif not buffered and now - conn.active > lim.idle_timeout_s:
                why = "closed_idle"
            if why is not None:
                self.counters[why] += 1
                del self.open[transport]
                transport.abort()  # type: ignore[attr-defined]

    def close_all(self) -> None:
        for transport in list(self.open):
            transport.abort()  # type: ignore[attr-defined]
        self.open.clear()

    def _forget_closed(self) -> None:
        for transport in [t for t in self.open if t.is_closing()]:
            del self.open[transport]


def _buffered(transport: Any) -> int:
    """Bytes written to the connection that its client has not taken: in the transport's buffer
    and in the kernel's send queue (which on loopback holds megabytes: a client that never reads
    would otherwise look idle)."""
    try:
        pending = int(transport.get_write_buffer_size())
    except (AttributeError, RuntimeError):
        pending = 0
    sock = transport.get_extra_info("socket")
    if sock is not None:
        try:
            pending += struct.unpack("i", fcntl.ioctl(sock.fileno(), termios.TIOCOUTQ, b"\0\0\0\0"))[0]
        except (OSError, ValueError):
            pass
    return pending


class Gate(asyncio.Protocol):
    """The protocol every accepted connection starts with: admitted, it hands the transport to
    aiohttp's handler; refused, it answers 503 and closes."""

    def __init__(self, connections: Connections, handler: Callable[[], asyncio.BaseProtocol]) -> None:
        self._connections = connections
        self._handler = handler

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        refusal = self._connections.admit(transport)
        if refusal is not None:
            body = (refusal + "\n").encode()
            # One small answer into the kernel's buffer, then the descriptor is released at once
            # (abort: nothing waits on a client that never reads).
            transport.write(_BUSY % (len(body), body))  # type: ignore[attr-defined]
            transport.abort()  # type: ignore[attr-defined]
            return
        handler = self._handler()
        transport.set_protocol(handler)
        handler.connection_made(transport)

    def data_received(self, data: bytes) -> None:
        pass  # a refused connection's request: it is closed already

    def connection_lost(self, exc: Exception | None) -> None:
        pass


@dataclass
class RequestErrors:
    """aiohttp's ``logger``: each kind of failure logged once, every one counted."""

    counters: Counter[str] = field(default_factory=Counter)
    _logged: set[str] = field(default_factory=set)

    def exception(self, message: str, *args: Any, exc_info: Any = None, **_: Any) -> None:
        exc = exc_info if isinstance(exc_info, BaseException) else None
        kind, malformed = _kind(exc)
        self.counters["bad_requests" if malformed else "server_errors"] += 1
        self.counters[f"bad_request_{kind}" if malformed else f"server_error_{kind}"] += 1
        if kind in self._logged or len(self._logged) > 64:
            return
        self._logged.add(kind)
        detail = str(getattr(exc, "message", exc) or "").replace("\n", " ").strip()[:160]
        if malformed:
            log.warning("web view: a malformed request was answered 400 (further ones of this kind are only counted)",
                        kind=kind, detail=detail)
        else:
            log.error("web view: a connection failed (further ones of this kind are only counted)",
                      kind=kind, detail=detail, exc_info=exc)

    def error(self, message: str, *args: Any, **kwargs: Any) -> None:
        self.exception(message, *args, **kwargs)

    def warning(self, message: str, *args: Any, **kwargs: Any) -> None:
        self.exception(message, *args, **kwargs)

    def debug(self, *args: Any, **kwargs: Any) -> None:
        pass

    def info(self, *args: Any, **kwargs: Any) -> None:
        pass

    def isEnabledFor(self, level: int) -> bool:  # noqa: N802  (logging.Logger's name)
        return True


#: What a BadHttpMessage's text says, as a kind (aiohttp gives them all one class).
_MESSAGE_KINDS = (("duplicate 'host'", "duplicate_host"), ("missing 'host'", "missing_host"),
                  ("duplicate", "duplicate_header"), ("invalid header", "invalid_header"))


def _kind(exc: BaseException | None) -> tuple[str, bool]:
    """(a short name for ``exc``, whether it is the client's malformed request)."""
    if exc is None:
        return "unknown", False
    try:
        from aiohttp.http_exceptions import HttpProcessingError
    except ImportError:  # pragma: no cover - aiohttp is what calls this
        HttpProcessingError = ()  # type: ignore[assignment]  # noqa: N806
    name = "".join(f"_{c.lower()}" if c.isupper() else c for c in type(exc).__name__).lstrip("_")
    if not isinstance(exc, HttpProcessingError):
        return name, False
    text = str(getattr(exc, "message", "")).lower()
    for phrase, kind in _MESSAGE_KINDS:
        if phrase in text:
            return kind, True
    return name, True
