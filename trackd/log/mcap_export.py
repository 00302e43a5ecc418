"""Logs → MCAP (``trackd log export --format mcap``): the container Foxglove and PlotJuggler open.

One channel per record type (``/trackd/imu``, ``/trackd/sonar``, ``/trackd/tick``,
``/trackd/event``), each with a JSON schema (``jsonschema`` encoding) and JSON messages, so that
both tools read them without a plugin. A message is what ``trackd log cat`` prints for the
record, less its ``type`` (the channel says it): NaN and infinities as null, bytes as hex. Its
log and publish times are the record's ``t`` in nanoseconds; its sequence is the record's index
in the run, in file order. The first file's header is the MCAP metadata ``trackd.header``: one
entry per top-level key, its value as JSON.
"""

from __future__ import annotations

import json
import types
import typing
from collections.abc import Callable, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

from trackd.errors import InputError
from trackd.log.export import read_records
from trackd.log.format import json_safe
from trackd.log.reader import LogReader
from trackd.records import RECORD_TYPES

TOPIC_PREFIX = "/trackd/"
HEADER_METADATA = "trackd.header"
PROFILE = ""  # no ROS profile: plain JSON channels


def topic(record_type: str) -> str:
    return TOPIC_PREFIX + record_type


def _json_type(annotation: Any) -> dict[str, Any]:
    """A JSON schema for a record field's annotation; floats may be null (NaN is written as null)."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(annotation) if a is not type(None)]
        inner = _json_type(options[0]) if len(options) == 1 else {}
        kinds = inner.get("type", [])
        kinds = [kinds] if isinstance(kinds, str) else list(kinds)
        return {**inner, "type": sorted(set(kinds) | {"null"})}
    if origin is list:
        (item,) = typing.get_args(annotation) or (Any,)
        return {"type": "array", "items": _json_type(item)}
    if origin is dict or annotation is dict:
        return {"type": "object"}
    if annotation is float:
        return {"type": ["number", "null"]}
    if annotation is int:
        return {"type": "integer"}
    if annotation is str:
        return {"type": "string"}
    if annotation is bool:
        return {"type": "boolean"}
    return {}


def json_schema(record_type: str) -> dict[str, Any]:
    """The JSON schema of one record type's messages, from :mod:`trackd.records`."""
    cls = RECORD_TYPES[record_type]
    hints = typing.get_type_hints(cls)
    props = {f.name: _json_type(hints[f.name]) for f in fields(cls)}  # type: ignore[arg-type]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"trackd.{record_type}",
        "description": (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else record_type,
        "type": "object",
        "properties": props,
        "required": list(props),
    }


def nanoseconds(t: float, where: str) -> int:
    ns = round(t * 1e9)
    if ns < 0:
        raise InputError(f"{where}: record time {t!r} s is negative; MCAP times are unsigned nanoseconds")
    return ns


def export_mcap(paths: Sequence[str | Path], out: str | Path,
                report: Callable[[LogReader], None] | None = None) -> dict[str, int]:
    """Write the records of one run's files to ``out``; returns the messages per channel."""
    from mcap.writer import Writer

    header, records = read_records(paths, report)
    counts = {name: 0 for name in RECORD_TYPES}
    where = str(paths[0]) if paths else str(out)
    first = min(records, key=lambda r: r.t, default=None)
    if first is not None:  # refused before anything is written
        nanoseconds(first.t, where)
    with open(out, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile=PROFILE, library="trackd")
        channels: dict[str, int] = {}
        for name in RECORD_TYPES:
            schema_id = writer.register_schema(name=f"trackd.{name}", encoding="jsonschema",
                                               data=json.dumps(json_schema(name)).encode())
            channels[name] = writer.register_channel(topic=topic(name), message_encoding="json", schema_id=schema_id)
        writer.add_metadata(HEADER_METADATA, {str(k): json.dumps(json_safe(v), sort_keys=True)
                                              for k, v in header.items()})
        for i, record in enumerate(records):
            ns = round(record.t * 1e9)
            data = json.dumps(json_safe(record.to_dict()), ensure_ascii=False).encode()
            # The sequence field is 32 bits; a run longer than that wraps, as MCAP allows.
            writer.add_message(channels[record.TYPE], log_time=ns, publish_time=ns, data=data,
                               sequence=i & 0xFFFFFFFF)
            counts[record.TYPE] += 1
        writer.finish()
    return counts
