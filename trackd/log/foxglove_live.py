"""The ``foxglove`` frame sink: the running daemon's records, live, on foxglove-sdk's WebSocket server.

The channels, schemas and messages are the MCAP export's (:mod:`trackd.log.channels`): a
layout made on an exported log works live, and the reverse. This is the only module that
imports ``foxglove`` (the ``foxglove`` extra), and only the sink's factory imports it, so a
daemon without ``"foxglove"`` in ``[log] sinks`` never loads the SDK.

What the control loop does is :meth:`FoxgloveLive.write`: one append to a bounded deque (the
oldest record dropped, and counted, when it is full). A sender thread drains it every
:data:`SEND_PERIOD_S`, encodes each record of a channel someone subscribed to and hands it to
the SDK, whose own threads (Rust, no GIL) write it to each client from a bounded backlog per
client that drops its oldest message when the client reads too slowly. So neither a slow client
nor the encoding is ever on the tick's path.
"""

from __future__ import annotations

import asyncio
import logging
import re
import threading
from collections import deque
from typing import Any

import foxglove

from trackd.errors import TrackdError
from trackd.log.channels import MESSAGE_ENCODING, SCHEMA_ENCODING, message_data, schema_data, schema_name, time_ns, topic
from trackd.logsetup import get_logger
from trackd.model.records import RECORD_TYPES, Record

log = get_logger("trackd.foxglove")

#: How often the sender drains the queue: a batch per ~2 IMU samples, far under a person's eye
#: (and under a tick), without waking the sender for every record the loop writes.
SEND_PERIOD_S = 0.02
#: Seconds between two checks of the drop counter by :meth:`FoxgloveLive.run`.
REPORT_PERIOD_S = 1.0
#: Kinds of SDK log line remembered; past this, every line is only counted.
SDK_LOG_KINDS = 100


class _SdkLog(logging.Handler):
    """The SDK's own log (its Rust threads, through Python's ``logging`` as ``foxglove.*``).

    It writes an error line for every message queued to a client that went away, and one per
    failed handshake: a local user could flood the daemon's journal with them, and each costs the
    GIL. So INFO and below are never formatted, and each kind of line (its addresses and numbers
    blanked) is logged once, as a warning; every line is counted (``sdk_log_lines``)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.kinds: set[str] = set()
        self.lines = 0

    def emit(self, record: logging.LogRecord) -> None:
        self.lines += 1
        try:
            message = record.getMessage()
        except Exception:  # a malformed format: the raw text is still worth a line
            message = str(record.msg)
        kind = re.sub(r"\d+", "#", message)
        if kind in self.kinds or len(self.kinds) >= SDK_LOG_KINDS:
            return
        self.kinds.add(kind)
        log.warning(f"foxglove-sdk: {message}", sdk_logger=record.name, sdk_level=record.levelname,
                    note="each kind of line once; all counted in sinks.foxglove.sdk_log_lines")


SDK_LOG = _SdkLog()


def _route_sdk_log() -> None:
    sdk = logging.getLogger("foxglove")
    if SDK_LOG not in sdk.handlers:
        sdk.addHandler(SDK_LOG)
        sdk.setLevel(logging.WARNING)
        sdk.propagate = False


class _Subscribers:
    """The SDK's ``ServerListener``: which client watches which channel. Called on the SDK's
    threads, so it does nothing but set arithmetic (atomic under the GIL)."""

    def __init__(self) -> None:
        self.by_client: dict[int, set[int]] = {}
        self.subscriptions = 0

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.by_client.setdefault(client.id, set()).add(channel.id)
        self.subscriptions += 1

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        channels = self.by_client.get(client.id)
        if channels is not None:
            channels.discard(channel.id)
            if not channels:
                self.by_client.pop(client.id, None)


class FoxgloveLive:
    """The ``foxglove`` frame sink (see :class:`trackd.interfaces.FrameSink`)."""

    def __init__(self, host: str, port: int, *, queue_records: int, client_backlog: int, listen: bool = True,
                 remote: bool = False) -> None:
        self.host, self.port = host, port
        #: ``host`` is not loopback (the config allowed it): said in the log at each start.
        self.remote = remote
        #: Whether :meth:`open` starts the server (the daemon's); outside it nothing listens.
        self.listen = listen
        self.queue_records = queue_records
        self.client_backlog = client_backlog
        self._pending: deque[Record] = deque()
        self.counters = {"handed": 0, "dropped_queue_full": 0, "sent": 0, "unwatched": 0, "errors": 0}
        self._reported_drops = 0
        self._logged: set[str] = set()
        self._subscribers = _Subscribers()
        _route_sdk_log()  # before the SDK's first line (its runtime starts with the context)
        # A context of its own: the SDK's global one would mix in whatever else logs in this process.
        self._context = foxglove.Context()
        self._channels = {
            name: foxglove.Channel(topic(name), message_encoding=MESSAGE_ENCODING, context=self._context,
                                   schema=foxglove.Schema(name=schema_name(name), encoding=SCHEMA_ENCODING,
                                                          data=schema_data(name)))
            for name in RECORD_TYPES
        }
        self._server: Any = None
        self._stop = threading.Event()
        self._sender: threading.Thread | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{'127.0.0.1' if self.host in ('0.0.0.0', '::') else host}:{self.port}"

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Listen (a port in use is one line) and start the sender."""
        if self._server is not None:
            return
        try:
            self._server = foxglove.start_server(
                name="trackd", host=self.host, port=self.port, context=self._context, capabilities=[],
                server_listener=self._subscribers, message_backlog_size=self.client_backlog)
        except (RuntimeError, OSError) as exc:
            why = str(exc).removeprefix("FoxgloveError: ").removeprefix("Failed to bind port: ")
            raise TrackdError(f"foxglove sink: cannot listen on {self.host}:{self.port}: {why}; choose another "
                              "[log.options.foxglove] port (or stop what holds it)") from None
        self.port = self._server.port
        self._sender = threading.Thread(target=self._send_loop, name="foxglove-sender", daemon=True)
        self._sender.start()
        if self.remote:
            log.warning("foxglove server listens beyond loopback: anyone who reaches the port can watch the robot",
                        host=self.host, port=self.port)
        log.info("foxglove server", url=self.url)

    def open(self, header: Any) -> None:
        """Listen at open, not in the factory: a start refused by a sink opened after this one
        closes this one too (the daemon closes what opened), and it is all before READY."""
        if self.listen:
            self.start()

    def write(self, record: Record) -> None:
        """On the control loop, for every record: one append; a full queue loses its oldest."""
        pending = self._pending
        if len(pending) >= self.queue_records:
            try:
                pending.popleft()  # the sender may have taken it meanwhile: then this one is lost
                self.counters["dropped_queue_full"] += 1
            except IndexError:
                pass
        pending.append(record)
        self.counters["handed"] += 1

    def stats(self) -> dict[str, Any]:
        return {"url": self.url, "clients": len(self._subscribers.by_client),
                "subscriptions": self._subscribers.subscriptions, "queued": len(self._pending), **self.counters,
                "sdk_log_lines": SDK_LOG.lines}

    async def run(self) -> None:
        """Say once when records start being dropped (the count stays in the stats), until cancelled."""
        while True:
            await asyncio.sleep(REPORT_PERIOD_S)
            self.report()

    def report(self) -> None:
        drops = self.counters["dropped_queue_full"]
        if drops > self._reported_drops and self._reported_drops == 0:
            log.warning("foxglove sink: its queue was full, the oldest records were dropped (counted in "
                        "trackctl status --json, sinks.foxglove.dropped_queue_full)", dropped=drops,
                        queue_records=self.queue_records)
        self._reported_drops = drops

    async def close(self) -> None:
        self._stop.set()
        sender, self._sender = self._sender, None
        if sender is not None:
            await asyncio.to_thread(sender.join, 5.0)
        server, self._server = self._server, None
        if server is not None:
            await asyncio.to_thread(server.stop)
        for channel in self._channels.values():
            channel.close()

    # -- the sender thread -------------------------------------------------------------------

    def _send_loop(self) -> None:
        while not self._stop.wait(SEND_PERIOD_S):
            self.send_pending()

    def send_pending(self) -> int:
        """Encode and hand the SDK every queued record someone watches; returns how many were sent."""
        sent = 0
        pending = self._pending
        while pending:
            try:
                record = pending.popleft()
            except IndexError:  # the loop dropped the last one as we looked
                break
            channel = self._channels.get(record.TYPE)
            if channel is None or not channel.has_sinks():
                self.counters["unwatched"] += 1
                continue
            try:
                channel.log(message_data(record), log_time=time_ns(record))
            except Exception as exc:  # one bad record must not stop the stream; logged once per kind, counted
                self._error(record.TYPE, exc)
                continue
            sent += 1
        self.counters["sent"] += sent
        return sent

    def _error(self, record_type: str, exc: BaseException) -> None:
        self.counters["errors"] += 1
        key = f"{record_type}:{type(exc).__name__}"
        if key not in self._logged:
            self._logged.add(key)
            log.error("foxglove sink could not send a record", record=record_type,
                      error=f"{type(exc).__name__}: {exc}", exc_info=exc)
