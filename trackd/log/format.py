"""The frame log's bytes: preamble, framing, and the compact msgpack encoding of records.

A log file is a 12-byte preamble (magic + format version) followed by frames. Each frame is

    marker (4 bytes) | crc (u32 LE) | length (u32 LE) | payload (length bytes)

where ``crc`` is CRC-32/ISO-HDLC (zlib's crc32; check value 0xCBF43926 for ASCII "123456789")
over the 4 length bytes followed by the payload: the bytes after it, contiguous. The payload is one msgpack array: the record's
type code, then its fields in the order the header's schema lists them. The first frame is the
header (type code 0, one msgpack map). docs/log-format.md is the full description.

Nothing here touches a file: these are the pure encode/decode steps shared by the writer, the
sink and the reader.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import fields
from typing import Any

import msgpack

from trackd.log.validate import CHECKS, positional_builder
from trackd.model.records import RECORD_TYPES, Record

MAGIC = b"TRKDLOG\x00"
#: Bumped when the bytes change in a way an older reader cannot follow.
FORMAT_VERSION = 1
SUPPORTED_VERSIONS = frozenset({1})
PREAMBLE = struct.Struct("<8sI")
PREAMBLE_SIZE = PREAMBLE.size  # 12

#: Chosen to be rare in msgpack data: 0xC1 is the one byte msgpack never uses.
MARKER = b"\xc1\x7eTK"
#: marker, crc, length
FRAME_HEADER = struct.Struct("<4sII")
FRAME_HEADER_SIZE = FRAME_HEADER.size  # 12
_LENGTH = struct.Struct("<I")
#: A payload longer than this is taken as a corrupt length, not a record.
MAX_PAYLOAD = 16 * 1024 * 1024

CRC_NAME = "CRC-32/ISO-HDLC"
CRC_CHECK = 0xCBF43926

HEADER_CODE = 0
#: Type code of each record type. Codes are never reused; a new type takes the next one.
TYPE_CODES: dict[str, int] = {"imu": 1, "sonar": 2, "tick": 3, "event": 4}


def preamble(version: int = FORMAT_VERSION) -> bytes:
    return PREAMBLE.pack(MAGIC, version)


def frame(payload: bytes) -> bytes:
    """One framed record, ready to append to a log."""
    n = len(payload)
    length = _LENGTH.pack(n)
    return MARKER + _LENGTH.pack(zlib.crc32(payload, zlib.crc32(length))) + length + payload


def schema() -> dict[str, dict[str, Any]]:
    """The header's ``schema``: each record type's code and field names, in encoding order."""
    return {
        name: {"code": TYPE_CODES[name], "fields": [f.name for f in fields(cls)]}  # type: ignore[arg-type]
        for name, cls in RECORD_TYPES.items()
    }


def _default(obj: Any) -> Any:
    """What msgpack cannot pack on its own: numpy arrays and scalars, tuples, sets, paths."""
    tolist = getattr(obj, "tolist", None)
    if tolist is not None:
        return tolist()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj, key=repr)
    return str(obj)


def make_packer() -> msgpack.Packer:
    return msgpack.Packer(default=_default, use_bin_type=True)


class RecordEncoder:
    """Record → payload bytes. Not thread-safe: one per thread (it reuses a Packer).

    Each type gets an encoder function compiled from its field list (as :mod:`dataclasses` builds
    ``__init__``): a flat tuple built by attribute access is the fastest input msgpack takes, and
    this runs on the control loop for every record.
    """

    def __init__(self) -> None:
        self._pack = make_packer().pack
        self.encoders: dict[type, Callable[[Any], bytes]] = {
            cls: _compile_encoder(TYPE_CODES[name], [f.name for f in fields(cls)], self._pack)  # type: ignore[arg-type]
            for name, cls in RECORD_TYPES.items()
        }

    def encode(self, record: Record) -> bytes:
        return self.encoders[type(record)](record)

    def encode_header(self, header: dict[str, Any]) -> bytes:
        return self._pack((HEADER_CODE, header))


def _compile_encoder(code: int, names: list[str], pack: Callable[[Any], bytes]) -> Callable[[Any], bytes]:
    if not all(name.isidentifier() for name in names):
        raise ValueError(f"field names must be identifiers: {names}")
    body = ", ".join([str(code)] + [f"r.{name}" for name in names])
    namespace: dict[str, Any] = {"pack": pack}
    exec(f"def encode(r):\n    return pack(({body},))\n", namespace)  # noqa: S102 - names checked above
    return namespace["encode"]  # type: ignore[no-any-return]


class RecordDecoder:
    """Payload values → records, following the schema a log's header declares, each record's
    fields checked (:mod:`trackd.log.validate`: a bad one raises ``FieldError``).

    A type whose logged fields match today's dataclass field for field is built positionally
    (fast); otherwise by name, so an older log with fewer fields still reads (missing fields take
    their defaults) and fields this version does not know are dropped.
    """

    def __init__(self, log_schema: dict[str, Any] | None = None) -> None:
        #: type code -> function building the record from the payload's values (code first)
        self.builders: dict[int, Callable[[list[Any]], Record]] = {}
        self.names: dict[int, str] = {}
        #: Per type code, the length of its payload array (the code and the logged fields).
        self.lengths: dict[int, int] = {}
        #: Schema entries that could not be used, one line each (reported like header problems).
        self.problems: list[str] = []
        own = schema()
        declared = log_schema if isinstance(log_schema, dict) and log_schema else own
        for name, spec in declared.items():
            cls = RECORD_TYPES.get(name)
            code, logged = _schema_entry(spec)
            if code is None or code in self.names:
                if cls is None:  # a newer writer's type we could not read anyway
                    continue
                # A damaged entry for a type we know must not turn all its records into
                # "unknown" (skipped without a word): read them by this version's schema.
                what = f"code {code} already used by {self.names[code]!r}" if code is not None else "not {code, fields}"
                self.problems.append(f"header schema entry {name!r}: {what}; read with this version's schema")
                code, logged = own[name]["code"], own[name]["fields"]
                if code in self.names:
                    continue
            if cls is None:
                continue
            current = [f.name for f in fields(cls)]  # type: ignore[arg-type]
            self.builders[code] = _builder(cls, logged, current)
            self.names[code] = name
            self.lengths[code] = len(logged) + 1

    def decode(self, values: list[Any]) -> Record | None:
        """None for a type code the schema does not name (a newer writer's record type)."""
        build = self.builders.get(values[0])
        return None if build is None else build(values)


def _schema_entry(spec: Any) -> tuple[int | None, list[str]]:
    """(code, field names) of one header schema entry; code None when the entry is malformed."""
    if not isinstance(spec, dict):
        return None, []
    code, logged = spec.get("code"), spec.get("fields")
    if type(code) is not int or not 0 < code <= 0x7F:  # type codes are positive fixints
        return None, []
    if not isinstance(logged, list) or not all(isinstance(f, str) for f in logged):
        return None, []
    return code, logged


def _builder(cls: type, logged: list[str], current: list[str]) -> Callable[[list[Any]], Record]:
    n = len(logged)
    if logged == current:
        return positional_builder(cls, n)
    check = CHECKS[cls.TYPE]  # type: ignore[attr-defined]
    keep = set(current)

    def build_by_name(values: list[Any]) -> Record:
        if len(values) != n + 1:
            raise ValueError(f"{cls.TYPE} record has {len(values) - 1} fields, schema says {n}")  # type: ignore[attr-defined]
        return check(cls(**{k: v for k, v in zip(logged, values[1:]) if k in keep}))  # type: ignore[no-any-return]
    return build_by_name


def json_safe(value: Any) -> Any:
    """NaN and infinities become None so that every line of ``log cat`` is strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, bytes):
        return value.hex()
    if value is None or isinstance(value, (str, int)):
        return value
    return str(value)  # what msgpack decodes beyond JSON's types: ext types, timestamps
