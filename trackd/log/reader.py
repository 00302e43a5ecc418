"""Reading a log file: typed records, and an account of every byte that could not be read.

The reader trusts a frame only when its marker, length and CRC agree. Anything else — a torn
tail after a crash, a flipped bit, garbage — is skipped by searching for the next marker, and
reported in :attr:`LogReader.skipped` as byte ranges with the reason the first bad frame failed.
Only an unknown format version or a file that is not a log at all is an error
(:class:`trackd.errors.InputError`, one line).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack

from trackd.errors import InputError
from trackd.log.format import (
    FORMAT_VERSION,
    FRAME_HEADER,
    FRAME_HEADER_SIZE,
    HEADER_CODE,
    MAGIC,
    MARKER,
    MAX_PAYLOAD,
    PREAMBLE,
    PREAMBLE_SIZE,
    SUPPORTED_VERSIONS,
    RecordDecoder,
)
from trackd.records import Record

_CRC_LENGTH = struct.Struct("<II")

# Why a frame at some offset was not taken.
TORN_TAIL = "torn tail"  # the last frame ends past the end of the file (a crash mid-write)
BAD_CRC = "crc mismatch"
BAD_LENGTH = "length past end of file"
NO_MARKER = "no frame marker"
UNDECODABLE = "payload does not match its schema"
TORN_PREAMBLE = "file shorter than its preamble"
HEADER_LOST = "header frame missing or damaged"


@dataclass(frozen=True, slots=True)
class SkippedRange:
    """Bytes ``[start, end)`` of the file that held no readable record."""

    start: int
    end: int
    reason: str

    @property
    def size(self) -> int:
        return self.end - self.start

    def __str__(self) -> str:
        return f"bytes {self.start}..{self.end} ({self.size} B): {self.reason}"


class LogReader:
    """``for record in LogReader(path)`` yields :mod:`trackd.records` objects in file order.

    ``header`` is the run's header dict ({} when it was lost; records are then read with this
    version's schema). ``skipped`` lists what the last full iteration could not read.
    """

    def __init__(self, path: str | Path, *, data: bytes | None = None) -> None:
        self.path = Path(path)
        if data is None:
            try:
                data = self.path.read_bytes()
            except FileNotFoundError:
                raise InputError(f"{self.path}: no such log file") from None
            except IsADirectoryError:
                raise InputError(f"{self.path}: is a directory, not a log file") from None
            except OSError as exc:
                raise InputError(f"{self.path}: cannot read log: {exc.strerror}") from None
        self._data = data
        self.size = len(data)
        self.header: dict[str, Any] = {}
        self.format_version = FORMAT_VERSION
        self.skipped: list[SkippedRange] = []
        #: Intact frames of a record type this version does not know (a newer writer's).
        self.unknown_records = 0
        self._start = self._read_preamble_and_header()
        self._header_skips = list(self.skipped)
        self.decoder = RecordDecoder(self.header.get("schema"))

    # -- opening -------------------------------------------------------------------------------

    def _read_preamble_and_header(self) -> int:
        data = self._data
        if len(data) < PREAMBLE_SIZE:
            if MAGIC.startswith(data[: len(MAGIC)]):  # a log torn before its preamble was whole
                if data:
                    self.skipped.append(SkippedRange(0, len(data), TORN_PREAMBLE))
                return len(data)
            raise InputError(f"{self.path}: not a trackd log (no {MAGIC[:7].decode()} preamble at byte 0)")
        magic, version = PREAMBLE.unpack_from(data, 0)
        if magic != MAGIC:
            raise InputError(f"{self.path}: not a trackd log (no {MAGIC[:7].decode()} preamble at byte 0)")
        if version not in SUPPORTED_VERSIONS:
            known = ", ".join(str(v) for v in sorted(SUPPORTED_VERSIONS))
            raise InputError(
                f"{self.path}: log format version {version} (byte 8) is not supported; "
                f"this trackd reads version {known}: use a trackd at least as new as the writer"
            )
        self.format_version = version
        frame_end = self._valid_frame_end(PREAMBLE_SIZE)
        if frame_end is not None:
            try:
                values = msgpack.unpackb(data[PREAMBLE_SIZE + FRAME_HEADER_SIZE : frame_end], raw=False, strict_map_key=False)
            except Exception:
                values = None
            if isinstance(values, list) and len(values) == 2 and values[0] == HEADER_CODE and isinstance(values[1], dict):
                self.header = values[1]
                return frame_end
        end = data.find(MARKER, PREAMBLE_SIZE + 1)
        end = len(data) if end < 0 else end
        # Reported even when empty: a log without its header is not whole.
        self.skipped.append(SkippedRange(PREAMBLE_SIZE, end, HEADER_LOST))
        return end

    def _valid_frame_end(self, pos: int) -> int | None:
        data = self._data
        if not data.startswith(MARKER, pos) or pos + FRAME_HEADER_SIZE > len(data):
            return None
        _, crc, n = FRAME_HEADER.unpack_from(data, pos)
        end = pos + FRAME_HEADER_SIZE + n
        if n > MAX_PAYLOAD or end > len(data):
            return None
        if zlib.crc32(memoryview(data)[pos + 8 : end]) != crc:
            return None
        return end

    # -- reading -------------------------------------------------------------------------------

    def __iter__(self) -> Iterator[Record]:
        return self._scan(False)  # type: ignore[return-value]

    def entries(self) -> Iterator[tuple[int, Record]]:
        """(byte offset of the frame, record) for each readable record."""
        return self._scan(True)  # type: ignore[return-value]

    def _scan(self, with_offsets: bool) -> Iterator[Record | tuple[int, Record]]:
        # One loop for both forms: this is the hot path of every offline tool.
        data = self._data
        end = len(data)
        unpack_crc_length = _CRC_LENGTH.unpack_from
        crc32 = zlib.crc32
        unpackb = msgpack.unpackb
        builders = self.decoder.builders
        self.skipped = list(self._header_skips)
        self.unknown_records = 0
        skip_start = -1
        skip_reason = ""
        pos = self._start
        while pos < end:
            reason = NO_MARKER
            if data.startswith(MARKER, pos):
                if pos + FRAME_HEADER_SIZE > end:
                    reason = TORN_TAIL
                else:
                    crc, n = unpack_crc_length(data, pos + 4)
                    stop = pos + FRAME_HEADER_SIZE + n
                    if n > MAX_PAYLOAD or stop > end:
                        reason = BAD_LENGTH
                    elif crc32(data[pos + 8 : stop]) != crc:
                        reason = BAD_CRC
                    else:
                        try:
                            values = unpackb(data[pos + FRAME_HEADER_SIZE : stop], raw=False, strict_map_key=False)
                            build = builders.get(values[0])
                            record = build(values) if build is not None else None
                        except Exception:
                            reason = UNDECODABLE
                        else:
                            if skip_start >= 0:
                                self.skipped.append(SkippedRange(skip_start, pos, skip_reason))
                                skip_start = -1
                            if record is None:
                                self.unknown_records += 1
                            elif with_offsets:
                                yield pos, record
                            else:
                                yield record
                            pos = stop
                            continue
            elif end - pos < len(MARKER) and MARKER.startswith(data[pos:end]):
                reason = TORN_TAIL
            if skip_start < 0:
                skip_start, skip_reason = pos, reason
            nxt = data.find(MARKER, pos + 1)
            pos = end if nxt < 0 else nxt
        if skip_start >= 0:
            if skip_reason == BAD_LENGTH:  # a frame cut short by the end of the file
                skip_reason = TORN_TAIL
            self.skipped.append(SkippedRange(skip_start, end, skip_reason))

    def read_all(self) -> list[Record]:
        return list(self)

    @property
    def skipped_bytes(self) -> int:
        return sum(s.size for s in self.skipped)


def read_log(path: str | Path) -> tuple[dict[str, Any], list[Record], list[SkippedRange]]:
    """Header, records and skipped ranges of one file, in one call."""
    reader = LogReader(path)
    records = reader.read_all()
    return reader.header, records, reader.skipped
