"""Logs → MCAP (``trackd log export --format mcap``): the container Foxglove and PlotJuggler open.

One channel per record type (``/trackd/imu``, ``/trackd/sonar``, ``/trackd/tick``,
``/trackd/event``), each with a JSON schema (``jsonschema`` encoding) and JSON messages, so that
both tools read them without a plugin; :mod:`trackd.log.channels` defines them, for the live
``foxglove`` sink too. A message is what ``trackd log cat`` prints for the
record, less its ``type`` (the channel says it): NaN and infinities as null, bytes as hex. Its
log and publish times are the record's ``t`` in nanoseconds; its sequence is the record's index
in the run, in file order. The first file's header is the MCAP metadata ``trackd.header``: one
entry per top-level key, its value as JSON.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

from trackd.errors import InputError
from trackd.log.channels import (  # noqa: F401  (json_schema, topic: this module's names before they were shared)
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    json_schema,
    message_data,
    schema_data,
    schema_name,
    time_ns,
    topic,
)
from trackd.log.export import read_records
from trackd.log.format import json_safe
from trackd.log.reader import LogReader
from trackd.model.records import RECORD_TYPES

HEADER_METADATA = "trackd.header"
PROFILE = ""  # no ROS profile: plain JSON channels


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
            schema_id = writer.register_schema(name=schema_name(name), encoding=SCHEMA_ENCODING, data=schema_data(name))
            channels[name] = writer.register_channel(topic=topic(name), message_encoding=MESSAGE_ENCODING,
                                                     schema_id=schema_id)
        writer.add_metadata(HEADER_METADATA, {str(k): json.dumps(json_safe(v), sort_keys=True)
                                              for k, v in header.items()})
        for i, record in enumerate(records):
            ns = time_ns(record)
            data = message_data(record)
            # The sequence field is 32 bits; a run longer than that wraps, as MCAP allows.
            writer.add_message(channels[record.TYPE], log_time=ns, publish_time=ns, data=data,
                               sequence=i & 0xFFFFFFFF)
            counts[record.TYPE] += 1
        writer.finish()
    return counts
