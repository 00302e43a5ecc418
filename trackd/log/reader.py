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
from trackd.inputfiles import LOG, read_regular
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
from trackd.log.validate import FieldError, describe
from trackd.model.records import Record

_CRC_LENGTH = struct.Struct("<II")

# Why a frame at some offset was not taken.
TORN_TAIL = "torn tail"  # the last frame ends past the end of the file (a crash mid-write)
BAD_CRC = "crc mismatch"
BAD_LENGTH = "length past end of file"
NO_MARKER = "no frame marker"
UNDECODABLE = "payload does not match its schema"
TORN_PREAMBLE = "file shorter than its preamble"
HEADER_LOST = "header frame missing or damaged"
UNCHECKED = "frame spans later frame markers; not checked (this file's resync budget is spent)"

#: Of a candidate frame whose payload holds another frame's marker — no record's payload does,
#: short of a bin value or a number's bytes that happen to spell one — the bytes checked (decode and
#: CRC) in one file, all together, are at most this many per byte of the file plus
#: :data:`_SPANNING_SPARE`. A flood of overlapping candidates, each claiming to run to the end of
#: the file, would otherwise cost the file's size each: quadratic. Beyond the budget such a
#: candidate is skipped unread, as UNCHECKED; a frame whose payload holds no marker is always checked.
_SPANNING_BUDGET_PER_BYTE = 2
_SPANNING_SPARE = 1 << 20


#: Payloads up to this size get a CRC to tell "crc mismatch" from "does not match its schema".
_REASON_CRC_BYTES = 4096
#: Payloads up to this size have their CRC checked before they are decoded.
_CRC_FIRST_BYTES = 512
_UNDECODED = object()
_COPY_BYTES = 4096
_FIRST_BYTES = 256


def _plausible(data: bytes, body: int, n: int, lengths: dict[int, int]) -> bool:
    """Whether a payload's first bytes can start a record: a msgpack array of the length its
    type code's schema gives, led by that code (a code the schema does not name: any length)."""
    if n < 2:
        return False
    head = data[body]
    if 0x91 <= head <= 0x9F:
        count, code = head & 0x0F, data[body + 1]
    elif head == 0xDC and n >= 4:
        count, code = int.from_bytes(data[body + 1 : body + 3], "big"), data[body + 3]
    elif head == 0xDD and n >= 6:
        count, code = int.from_bytes(data[body + 1 : body + 5], "big"), data[body + 5]
    else:
        return False
    if code > 0x7F:  # type codes are small non-negative integers: a positive fixint
        return False
    expected = lengths.get(code)
    return expected is None or count == expected


#: The header keys tools read, and the types they may hold (docs/log-format.md, "The header").
_HEADER_TYPES: dict[str, tuple[type, ...]] = {
    "format_version": (int,), "schema_version": (int,), "segment": (int,), "crc": (str,), "run_id": (str,),
    "salt": (str,), "previous": (str, type(None)), "schema": (dict,), "config": (dict, type(None)),
    "plugins": (dict,), "models": (dict,), "provenance": (dict,), "primitives": (list,), "course": (str, dict),
    "seed": (int,), "edit": (dict,),
}


def _checked_header(header: dict[Any, Any]) -> tuple[dict[str, Any], list[str]]:
    """The header without the known keys whose values have the wrong type, and what was dropped."""
    problems = []
    kept: dict[str, Any] = {}
    for key, value in header.items():
        allowed = _HEADER_TYPES.get(key) if isinstance(key, str) else None
        if allowed is not None and (type(value) is bool or not isinstance(value, allowed)):
            names = " or ".join("nil" if t is type(None) else t.__name__ for t in allowed)
            problems.append(f"header key {key!r}: expected {names}, got {describe(value)}; ignored")
            continue
        kept[str(key)] = value
    return kept, problems


def _decode_long(view: memoryview, body: int, stop: int) -> Any:
    """The one msgpack value filling ``view[body:stop]``, fed in growing chunks: a candidate that
    stops being msgpack (or ends) early costs what was read, not its claimed length — ``unpackb``
    would copy the rest of the payload into its ExtraData error."""
    try:  # most candidates are settled by their first bytes
        msgpack.unpackb(view[body : body + _FIRST_BYTES], raw=False, strict_map_key=False)
    except (msgpack.ExtraData, msgpack.FormatError, msgpack.StackError):
        raise
    except ValueError:  # incomplete: the value runs on past the first bytes, as it should
        pass
    else:  # complete within the first bytes, so shorter than the payload
        raise ValueError("payload holds more than one value")
    unpacker = msgpack.Unpacker(raw=False, strict_map_key=False, max_buffer_size=MAX_PAYLOAD)
    fed, chunk = body, 4 * _FIRST_BYTES
    while True:
        upto = min(stop, fed + chunk)
        unpacker.feed(view[fed:upto])
        fed, chunk = upto, chunk * 2
        try:
            value = unpacker.unpack()
        except msgpack.OutOfData:
            if fed >= stop:
                raise ValueError("payload ends inside its value") from None
            continue
        if unpacker.tell() != stop - body:
            raise ValueError("payload holds more than one value")
        return value


@dataclass(frozen=True, slots=True)
class BadRecord:
    """A frame whose CRC holds but whose fields do not (see :mod:`trackd.log.validate`)."""

    start: int
    end: int
    error: FieldError

    @property
    def field(self) -> str:
        return self.error.field

    def __str__(self) -> str:
        return f"byte {self.start}: {self.error}"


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
    """``for record in LogReader(path)`` yields :mod:`trackd.model.records` objects in file order.

    ``header`` is the run's header dict ({} when it was lost; records are then read with this
    version's schema). ``skipped`` lists what the last full iteration could not read.
    """

    def __init__(self, path: str | Path, *, data: bytes | None = None) -> None:
        self.path = Path(path)
        if data is None:  # a regular file within the log bound: a FIFO or /dev/zero is one line
            data = read_regular(self.path, LOG)
        self._data = data
        self.size = len(data)
        self.header: dict[str, Any] = {}
        self.format_version = FORMAT_VERSION
        self.skipped: list[SkippedRange] = []
        #: Header keys dropped for holding the wrong type (one line each).
        self.header_problems: list[str] = []
        #: Intact frames of a record type this version does not know (a newer writer's).
        self.unknown_records = 0
        #: Intact frames whose fields break the rules of trackd.log.validate (also in ``skipped``).
        self.bad_records: list[BadRecord] = []
        self._start = self._read_preamble_and_header()
        self._header_skips = list(self.skipped)
        self.decoder = RecordDecoder(self.header.get("schema"))
        self.header_problems += self.decoder.problems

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
                self.header, self.header_problems = _checked_header(values[1])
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
        # One loop for both forms: this is the hot path of every offline tool. A candidate frame
        # is tried cheapest test first — its array header and type code (two bytes), then the
        # msgpack decode (which stops at the first byte that cannot start a value: the 0xC1 of a
        # following marker is one), then the CRC — so that a run of markers each claiming a long
        # length costs about the distance to the next marker each, not its claimed length: the
        # scan stays linear in the file size (bench/bench_log.py, "resync"). A candidate whose claimed
        # payload holds a later marker is checked only while the file's budget for those lasts
        # (_SPANNING_BUDGET_PER_BYTE), and the search for the next marker starts where the search
        # through its payload stopped: each byte is searched once.
        data = self._data
        view = memoryview(data)
        end = len(data)
        unpack_crc_length = _CRC_LENGTH.unpack_from
        crc32 = zlib.crc32
        unpackb = msgpack.unpackb
        builders = self.decoder.builders
        lengths = self.decoder.lengths
        copy_bytes, undecoded, field_error, crc_first = _COPY_BYTES, _UNDECODED, FieldError, _CRC_FIRST_BYTES
        self.skipped = list(self._header_skips)
        self.bad_records = []
        self.unknown_records = 0
        skip_start = -1
        skip_reason = ""
        pos = self._start
        find = data.find
        spanning_budget = _SPANNING_BUDGET_PER_BYTE * end + _SPANNING_SPARE
        while pos < end:
            reason = NO_MARKER
            searched = pos + 1  # where the search for the next marker may start
            if data.startswith(MARKER, pos):
                if pos + FRAME_HEADER_SIZE > end:
                    reason = TORN_TAIL
                else:
                    crc, n = unpack_crc_length(data, pos + 4)
                    body = pos + FRAME_HEADER_SIZE
                    stop = body + n
                    values: Any = None
                    if n > MAX_PAYLOAD or stop > end:
                        reason = BAD_LENGTH
                    elif n <= crc_first:
                        # As short as a record: the CRC first, cheaper than a decode that fails (an
                        # exception), so a flood of short candidates costs a CRC each.
                        if crc32(data[pos + 8 : stop]) != crc:
                            reason = BAD_CRC
                        else:
                            head = data[body] if n > 1 else 0
                            # The usual case inline (a fixarray of the right length); array 16/32 in _plausible.
                            if (0x91 <= head <= 0x9F and data[body + 1] <= 0x7F
                                    and lengths.get(data[body + 1], head & 0x0F) == head & 0x0F) or (
                                    (head == 0xDC or head == 0xDD) and _plausible(data, body, n, lengths)):
                                try:
                                    values = unpackb(data[body:stop], raw=False, strict_map_key=False)
                                except Exception:
                                    values = None
                            reason = UNDECODABLE
                    elif (inner := find(MARKER, pos + 1, stop)) >= 0 and spanning_budget < n:
                        reason = UNCHECKED
                        searched = inner
                    else:
                        if inner >= 0:
                            spanning_budget -= n
                        else:  # no marker starts before the last 3 bytes of the payload
                            searched = stop - 3
                        short = n < copy_bytes  # a short payload is copied (cheaper than a view); a long one is not
                        head = data[body]
                        # The usual case inline (a fixarray of the right length); array 16/32 in _plausible.
                        if (0x91 <= head <= 0x9F and data[body + 1] <= 0x7F
                                and lengths.get(data[body + 1], head & 0x0F) == head & 0x0F) or (
                                (head == 0xDC or head == 0xDD) and _plausible(data, body, n, lengths)):
                            try:
                                values = (unpackb(data[body:stop], raw=False, strict_map_key=False) if short
                                          else _decode_long(view, body, stop))
                            except Exception:
                                values = None
                        if values is not None and crc32(data[pos + 8 : stop] if short else view[pos + 8 : stop]) != crc:
                            values = None
                            reason = BAD_CRC
                        elif values is None:
                            # The reason is reported for the first frame of a range only; a CRC
                            # for it is affordable when the frame is short (as records are).
                            reason = UNDECODABLE
                            if skip_start < 0 and n <= _REASON_CRC_BYTES and crc32(view[pos + 8 : stop]) != crc:
                                reason = BAD_CRC
                    if values is not None:
                        try:
                            build = builders.get(values[0])
                            record = build(values) if build is not None else None
                        except field_error as exc:
                            record = exc
                        except Exception:
                            record = undecoded
                        if record is not undecoded:
                            if skip_start >= 0:
                                self.skipped.append(SkippedRange(skip_start, pos, skip_reason))
                                skip_start = -1
                            if record is None:
                                self.unknown_records += 1
                            elif type(record) is field_error:
                                # A whole frame, checked by its CRC: skip exactly it, and say why.
                                bad = BadRecord(pos, stop, record)
                                self.bad_records.append(bad)
                                self.skipped.append(SkippedRange(pos, stop, f"bad record: {record}"))
                            elif with_offsets:
                                yield pos, record
                            else:
                                yield record
                            pos = stop
                            continue
                        reason = UNDECODABLE
            elif end - pos < len(MARKER) and MARKER.startswith(data[pos:end]):
                reason = TORN_TAIL
            if skip_start < 0:
                skip_start, skip_reason = pos, reason
            nxt = find(MARKER, searched)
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
