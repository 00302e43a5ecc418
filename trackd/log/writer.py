"""Writing one log file, synchronously: for offline tools, the simulator's recorder and the sink's
writer thread.

``LogWriter(path, header)`` writes the preamble and the header at once; ``write(record)`` frames the
record into a memory buffer that goes to the file every ``buffer_bytes``; ``flush()`` writes the
buffer and fsyncs, so everything written before it survives a crash or a power cut. With
``fsync_interval_s`` set, ``write`` also flushes whenever that long has passed since the last one.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

from trackd.log.format import RecordEncoder, frame, preamble
from trackd.model.records import Record

OpenFile = Callable[[Path], BinaryIO]


#: Owner reads and writes, the group (trackd's, on a robot) reads, others nothing: logs hold the
#: run's config and host details. Set on the file itself, whatever the umask.
LOG_FILE_MODE = 0o640


def _open_with_mode(path: Path, flags: int) -> BinaryIO:
    fd = os.open(path, flags | os.O_WRONLY | os.O_CLOEXEC, LOG_FILE_MODE)
    try:
        os.fchmod(fd, LOG_FILE_MODE)
    except BaseException:
        os.close(fd)
        raise
    return open(fd, "wb", buffering=0)


def open_new_file(path: Path) -> BinaryIO:
    """Unbuffered, so that a write error says exactly which bytes did not reach the file; mode 0640."""
    return _open_with_mode(path, os.O_CREAT | os.O_EXCL)


def open_file_truncating(path: Path) -> BinaryIO:
    return _open_with_mode(path, os.O_CREAT | os.O_TRUNC)


def write_all(f: BinaryIO, data: bytes | bytearray | memoryview) -> None:
    """Write every byte (a raw file may take part of a buffer); OSError on failure."""
    view = memoryview(data)
    while view:
        n = f.write(view)
        if n is None:  # non-blocking file with nothing written: treat as a failure
            raise BlockingIOError("write would block")
        view = view[n:]


def fsync_directory(path: Path) -> None:
    """Make a new file's directory entry durable too (best effort: not every filesystem can)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class LogWriter:
    """A log file being written. Not thread-safe; one writer per file."""

    def __init__(
        self,
        path: str | Path,
        header: Mapping[str, Any],
        *,
        buffer_bytes: int = 64 * 1024,
        fsync_interval_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
        open_file: OpenFile = open_file_truncating,
    ) -> None:
        self.path = Path(path)
        self.header = dict(header)
        self.buffer_bytes = buffer_bytes
        self.fsync_interval_s = fsync_interval_s
        self._clock = clock
        self._encoder = RecordEncoder()
        self._buffer = bytearray()
        self._file: BinaryIO | None = open_file(self.path)
        #: Bytes handed to the file (written or buffered), preamble and header included.
        self.bytes_written = 0
        self.records_written = 0
        #: Records known durable: written before the last successful fsync.
        self.records_synced = 0
        self.opened_at = clock()
        self.last_sync = self.opened_at
        try:
            self._append(preamble() + frame(self._encoder.encode_header(self.header)))
            self.flush()
        except BaseException:
            self._file.close()
            self._file = None
            raise
        fsync_directory(self.path.parent)

    # -- writing -------------------------------------------------------------------------------

    def write(self, record: Record) -> None:
        self.write_payload(self._encoder.encode(record))

    def write_payload(self, payload: bytes) -> None:
        """Append one already-encoded record (see :class:`trackd.log.format.RecordEncoder`)."""
        self._append(frame(payload))
        self.records_written += 1
        if self.fsync_interval_s is not None and self._clock() - self.last_sync >= self.fsync_interval_s:
            self.flush()

    def write_payloads(self, payloads: list[bytes]) -> None:
        """Append a batch of encoded records in one file write (the sink's thread uses this)."""
        self._append(b"".join([frame(p) for p in payloads]))
        self.records_written += len(payloads)

    def _append(self, data: bytes) -> None:
        self._buffer += data
        self.bytes_written += len(data)
        if len(self._buffer) >= self.buffer_bytes:
            self._drain()

    def _drain(self) -> None:
        if self._file is None:
            raise ValueError(f"{self.path}: log already closed")
        if self._buffer:
            data, self._buffer = self._buffer, bytearray()
            write_all(self._file, data)  # on failure those bytes are gone: the reader skips the torn frame

    def flush(self) -> None:
        """Write what is buffered and fsync: everything written so far becomes durable."""
        self._drain()
        assert self._file is not None
        self._file.flush()
        os.fsync(self._file.fileno())
        self.records_synced = self.records_written
        self.last_sync = self._clock()

    def close(self) -> None:
        if self._file is None:
            return
        try:
            self.flush()
        finally:
            self._file.close()
            self._file = None

    @property
    def closed(self) -> bool:
        return self._file is None

    def unlinked(self) -> bool:
        """Whether the open file no longer has a name (it, or its directory, was deleted): what is
        written from now on reaches no file anyone can read."""
        if self._file is None:
            return False
        return os.fstat(self._file.fileno()).st_nlink == 0

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
