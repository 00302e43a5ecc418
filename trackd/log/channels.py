"""The channels trackd's records are published on, for Foxglove and PlotJuggler: one per record
type, each with a JSON schema and JSON messages, so that both tools read them without a plugin.

Shared by the MCAP export (:mod:`trackd.log.mcap_export`) and the live Foxglove sink
(:mod:`trackd.log.foxglove_live`), so that a file and a live connection show the same topics,
the same schemas and the same messages. A message is what ``trackd log cat`` prints for the
record, less its ``type`` (the channel says it): NaN and infinities as null, bytes as hex; its
time is the record's ``t`` in nanoseconds.
"""

from __future__ import annotations

import json
import types
import typing
from dataclasses import fields
from typing import Any

from trackd.log.format import json_safe
from trackd.model.records import RECORD_TYPES, Record

TOPIC_PREFIX = "/trackd/"
SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"


def topic(record_type: str) -> str:
    return TOPIC_PREFIX + record_type


def schema_name(record_type: str) -> str:
    return f"trackd.{record_type}"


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
    """The JSON schema of one record type's messages, from :mod:`trackd.model.records`."""
    cls = RECORD_TYPES[record_type]
    hints = typing.get_type_hints(cls)
    props = {f.name: _json_type(hints[f.name]) for f in fields(cls)}  # type: ignore[arg-type]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": schema_name(record_type),
        "description": (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else record_type,
        "type": "object",
        "properties": props,
        "required": list(props),
    }


def schema_data(record_type: str) -> bytes:
    """The schema as the channel carries it (the MCAP schema record, the server's advertisement)."""
    return json.dumps(json_schema(record_type)).encode()


def message_data(record: Record) -> bytes:
    """One record as its channel's message: ``log cat``'s line for it, less ``type``."""
    return json.dumps(json_safe(record.to_dict()), ensure_ascii=False).encode()


def time_ns(record: Record) -> int:
    """The message's log (and publish) time: the record's ``t`` in nanoseconds."""
    return round(record.t * 1e9)
