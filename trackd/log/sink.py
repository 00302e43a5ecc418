"""The ``msgpack`` frame sink: logs every record of a run without ever holding up a tick.

On the control loop ``write`` only encodes the record (~1 µs) and appends the bytes to a bounded
queue; when the queue is full the record is dropped and counted. A writer thread frames, writes
and fsyncs (at least every ``fsync_interval_s``, at each rotation and at close) and rotates to a
new file by size and by age. A failing disk (ENOSPC, EIO, a vanished directory) puts logging in a
degraded state — records are counted as lost, the write is retried every ``retry_s`` — and control
goes on. A log file deleted under the sink (its link count drops to 0) is noticed at the next
write and the run continues in a new file. What happened is reported as events (``log-dropped``,
``log-error``, ``log-recovered``, ``log-rotated``) through ``emit`` and, held until a write
succeeds, into the log itself.
"""

from __future__ import annotations

import asyncio
import errno
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trackd.errors import TrackdError
from trackd.log.format import RecordEncoder
from trackd.log.sink_options import FILE_SUFFIX, MsgpackLogOptions
from trackd.log.writer import LogWriter, OpenFile, open_new_file
from trackd.logsetup import get_logger
from trackd.model.records import Event, Record

#: Errors creating the first file that a config causes (a path, a name, a permission): the run
#: is refused rather than run with no log. A full or failing disk (ENOSPC, EIO) is not one of
#: them: logging degrades and retries, as it does later in a run.
_CONFIG_ERRNOS = frozenset({errno.ENOENT, errno.ENOTDIR, errno.EISDIR, errno.EACCES, errno.EPERM, errno.EROFS,
                            errno.ENAMETOOLONG, errno.EEXIST, errno.ELOOP})
log = get_logger(__name__)


def _say(level: str, message: str, **fields: Any) -> None:
    """Log to the daemon's log; a broken log stream must not stop the frame log."""
    try:
        getattr(log, level)(message, **fields)
    except Exception:
        pass


@dataclass(frozen=True, slots=True)
class Notice:
    kind: str
    message: str
    data: dict[str, Any]


def segment_due(written_bytes: int, opened_at: float, now: float, rotate_bytes: int, rotate_s: float) -> bool:
    """Whether the current file is old or big enough to start the next one."""
    return (rotate_bytes > 0 and written_bytes >= rotate_bytes) or (rotate_s > 0 and now - opened_at >= rotate_s)


class MsgpackLogSink:
    """A :class:`trackd.interfaces.FrameSink`. ``threaded=False`` leaves the disk work to explicit
    :meth:`pump` calls (lockstep simulation, tests)."""

    def __init__(
        self,
        options: MsgpackLogOptions | None = None,
        *,
        state_dir: str = "/var/lib/trackd",
        emit: Callable[[Event], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        open_file: OpenFile = open_new_file,
        threaded: bool = True,
        poll_s: float = 0.05,
    ) -> None:
        self.options = options or MsgpackLogOptions()
        self.directory = Path(self.options.directory or Path(state_dir) / "logs")
        self._emit = emit
        self._clock = clock
        self._wall_clock = wall_clock
        self._open_file = open_file
        self._threaded = threaded
        self._poll_s = min(poll_s, self.options.fsync_interval_s / 2)
        self._encoders = RecordEncoder().encoders
        self._queue: deque[bytes] = deque()
        self._bound = self.options.queue_records
        self._wake_at = max(1, self._bound // 4)
        self._wake = threading.Event()
        self._lock = threading.Lock()  # the writer's state, shared by pump() and stats()
        self._thread: threading.Thread | None = None
        self._stopping = False
        self._header: dict[str, Any] = {}
        self._writer: LogWriter | None = None
        self._segment = -1
        self.paths: list[Path] = []
        self._notices: deque[Notice] = deque()
        # Counters: the loop writes the first three, the writer thread the rest.
        self.accepted = 0
        self.dropped = 0
        self.encode_errors = 0
        self.written = 0
        #: Records written before the last successful fsync: they survive a power cut.
        self.synced = 0
        self.lost = 0
        self.bytes_closed = 0
        self.error: str | None = None
        self._retry_at = 0.0
        self._reported_drops = 0
        #: ``log-error`` events raised (degraded disk, a deleted file, a failing writer thread).
        self.log_errors = 0
        #: Times a deleted log file was noticed and the run continued in a new one.
        self.reopened = 0
        #: write() calls after close(): ignored (nothing is written), counted.
        self.writes_after_close = 0
        self._closed = False
        # The sink's own events (log-error, log-recovered, ...), encoded: kept until a write of
        # them succeeds, so that an event about a failing disk reaches the log once it works again.
        self._held: deque[bytes] = deque()
        # Those events, by id, while ``emit`` may hand them back to write(): held already.
        self._own: dict[int, Event] = {}
        # Records the open file held at the last check that it still had a name.
        self._checked_records = 0

    # -- on the loop ---------------------------------------------------------------------------

    def open(self, header: Mapping[str, Any]) -> None:
        """Start the run's first file now, so that a run that could keep no log is refused here
        (one line) rather than driving with none; then the writer thread."""
        self._header = dict(header)
        self._header.setdefault("run_id", secrets.token_hex(8))
        with self._lock:
            try:
                self._open_segment()
            except (OSError, ValueError) as exc:
                self._writer = None
                if isinstance(exc, OSError) and exc.errno not in _CONFIG_ERRNOS:
                    self._degrade(exc, self._clock())  # a full disk: degraded and retried, as later on
                else:
                    why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
                    raise TrackdError(
                        f"cannot start the run's log in {self.directory}: {why}"
                        f"{f' ({exc.filename})' if getattr(exc, 'filename', None) else ''}; "
                        "fix [log.options.msgpack] directory or prefix, or the folder's permissions "
                        "(a run is never driven without its log)"
                    ) from None
        if self._threaded and self._thread is None:
            self._thread = threading.Thread(target=self._writer_main, name="trackd-log-writer", daemon=True)
            self._thread.start()

    def write(self, record: Record) -> None:
        if self._closed:  # a sink must survive a caller that goes on after close()
            self.writes_after_close += 1
            return
        if self._own and self._own.pop(id(record), None) is record:
            return  # one of this sink's own events, coming back from emit: held (and counted) already
        try:
            payload = self._encoders[type(record)](record)
        except Exception:  # a record that cannot be encoded must not reach the tick
            self.encode_errors += 1
            return
        queue = self._queue
        n = len(queue)
        if n >= self._bound:
            self.dropped += 1
            return
        queue.append(payload)
        self.accepted += 1
        if n == self._wake_at:  # wake the writer early rather than let the queue fill
            self._wake.set()

    def stats(self) -> Mapping[str, Any]:
        writer = self._writer
        return {
            "path": str(writer.path) if writer is not None else None,
            "segments": len(self.paths),
            "accepted": self.accepted,
            "written": self.written,
            "synced": self.synced,
            "queued": len(self._queue),
            "dropped_queue_full": self.dropped,
            "lost_write_errors": self.lost,
            "encode_errors": self.encode_errors,
            "bytes": self.bytes_closed + (writer.bytes_written if writer is not None else 0),
            "degraded": self.error,
            "log_errors": self.log_errors,
            "reopened": self.reopened,
            "held_events": len(self._held),
            "writes_after_close": self.writes_after_close,
        }

    async def run(self) -> None:
        """Turn what the writer thread noticed into events, until cancelled."""
        interval = max(0.1, min(1.0, self.options.fsync_interval_s))
        while True:
            await asyncio.sleep(interval)
            self.report()

    async def close(self) -> None:
        """As :meth:`close_sync`, with the disk work in a thread and the events emitted on the loop."""
        await asyncio.to_thread(self._stop_writer)
        self.report()  # on the loop: ``emit`` is loop code
        await asyncio.to_thread(self._close_file)

    def report(self) -> None:
        """Emit an event for every notice and for records dropped since the last report."""
        drops = self.dropped
        if drops > self._reported_drops:
            new = drops - self._reported_drops
            self._reported_drops = drops
            self._notices.append(
                Notice("log-dropped", f"frame log queue full: dropped {new} records", {"dropped": new, "total": drops})
            )
        while self._notices:
            notice = self._notices.popleft()
            event = Event(self._clock(), notice.kind, notice.message, dict(notice.data))
            if self._closed:
                continue
            try:
                self._held.append(self._encoders[Event](event))
                self.accepted += 1
            except Exception:
                self.encode_errors += 1
            if self._emit is not None:
                if len(self._own) > 1000:  # emit never handed them back: stop waiting for them
                    self._own.clear()
                self._own[id(event)] = event
                self._emit(event)

    # -- disk work (writer thread, or pump() when not threaded) ----------------------------------

    def pump(self, *, force_sync: bool = False) -> None:
        """Write what is queued; rotate and fsync when due."""
        queue = self._queue
        batch = [queue.popleft() for _ in range(len(queue))]
        with self._lock:
            self._service(batch, self._clock(), force_sync)

    def close_sync(self) -> None:
        """Stop the writer, write everything queued, fsync and close the file (no event loop)."""
        self._stop_writer()
        self.report()  # after the last rotation, so that its notice is logged too
        self._close_file()

    def _stop_writer(self) -> None:
        if self._thread is not None:
            self._stopping = True
            self._wake.set()
            self._thread.join()
            self._thread = None
        self.pump()

    def _close_file(self) -> None:
        self.pump(force_sync=True)
        with self._lock:
            self._close_segment()
        self._closed = True

    def _writer_main(self) -> None:
        failing = False
        while not self._stopping:
            self._wake.wait(self._poll_s)
            self._wake.clear()
            try:
                self.pump()
                failing = False
            except Exception as exc:  # never let the thread die silently: note it (once) and go on
                if not failing:
                    self._log_error(f"frame log writer failed: {type(exc).__name__}: {exc}", {})
                    _say("exception", "frame log writer failed")
                failing = True

    def _service(self, batch: list[bytes], now: float, force_sync: bool) -> None:
        if self._closed:
            return
        if self.error is not None and now < self._retry_at:
            self.lost += len(batch)
            return
        held = list(self._held)
        try:
            writer = self._writer
            if writer is not None and writer.unlinked():
                self._reopen_after_unlink(writer)
                writer = None
            if writer is not None and segment_due(
                writer.bytes_written, writer.opened_at, now, self.options.rotate_bytes, self.options.rotate_s
            ):
                self._close_segment()
                writer = None
            if writer is None:
                writer = self._open_segment()
            if held:
                writer.write_payloads(held)
                self.written += len(held)
                for _ in held:
                    self._held.popleft()
            if batch:
                writer.write_payloads(batch)
                self.written += len(batch)
            if force_sync or (writer.records_written > writer.records_synced and now - writer.last_sync >= self.options.fsync_interval_s):
                writer.flush()
                self.synced = self.written
            if not writer.unlinked():  # checked before and after: a deletion is seen at the next pump
                self._checked_records = writer.records_written
        except OSError as exc:
            self.lost += len(batch)
            self._degrade(exc, now)
            return
        if self.error is not None:
            self._notices.append(Notice("log-recovered", f"frame log writing again after: {self.error}", {"lost": self.lost}))
            _say("warning", "frame log recovered", after=self.error, lost=self.lost)
            self.error = None

    def _degrade(self, exc: OSError, now: float) -> None:
        message = f"{exc.strerror or exc}" + (f" ({exc.filename})" if exc.filename else "")
        self._retry_at = now + self.options.retry_s
        if self.error is None:
            self.error = message
            self._log_error(f"frame log degraded: {message}; control goes on, records are lost until it recovers",
                            {"errno": exc.errno, "retry_s": self.options.retry_s})
            _say("error", "frame log degraded", error=message)

    def _log_error(self, message: str, data: dict[str, Any]) -> None:
        self.log_errors += 1
        self._notices.append(Notice("log-error", message, data))

    def _reopen_after_unlink(self, writer: LogWriter) -> None:
        """The open file lost its name (its directory was deleted, or the file): what went into it
        since the last check is unreadable. Say so once, and go on in a new segment (the
        directory is made again by _open_segment)."""
        lost = writer.records_written - self._checked_records
        self._writer = None
        self.bytes_closed += writer.bytes_written
        try:
            writer.close()
        except OSError:
            pass
        self.written -= lost
        self.synced = min(self.synced, self.written)
        self.lost += lost
        self.reopened += 1
        self._checked_records = 0
        self._log_error(f"frame log file {writer.path} was deleted while open (or its directory), with the "
                        f"{writer.records_written} records written to it ({lost} of them after the deletion); "
                        "continuing in a new file", {"path": str(writer.path), "lost": lost, "deleted": writer.records_written})
        _say("error", "frame log file deleted while open; continuing in a new file", path=str(writer.path), lost=lost)

    def _open_segment(self) -> LogWriter:
        self.directory.mkdir(parents=True, exist_ok=True)
        self._segment += 1
        run_id = str(self._header.get("run_id", ""))
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(self._wall_clock()))
        path = self.directory / f"{self.options.prefix}-{stamp}-{run_id[:8]}-{self._segment:03d}{FILE_SUFFIX}"
        header = dict(self._header, segment=self._segment, previous=self.paths[-1].name if self.paths else None)
        # A segment number that failed to open is not reused: its file may exist.
        self._writer = LogWriter(path, header, buffer_bytes=0, clock=self._clock, open_file=self._open_file)
        self._checked_records = self._writer.records_written
        self.paths.append(path)
        if self._segment > 0:
            self._notices.append(Notice("log-rotated", f"frame log continues in {path.name}", {"path": str(path), "segment": self._segment}))
        return self._writer

    def _close_segment(self) -> None:
        writer, self._writer = self._writer, None
        if writer is None:
            return
        self.bytes_closed += writer.bytes_written
        try:
            writer.close()
            self.synced = self.written
        except OSError as exc:
            self._degrade(exc, self._clock())
