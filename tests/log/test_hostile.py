"""Logs whose frames are intact (CRC and all) but whose fields are nonsense: every `trackd log` and
`trackd learn` verb answers with a clean report or one line and exit 2, never a traceback."""

import dataclasses
import math
import struct

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trackd.cli import main
from trackd.log.format import TYPE_CODES, RecordEncoder, frame, preamble
from trackd.log.header import make_header
from trackd.log.reader import LogReader
from trackd.log.writer import LogWriter
from trackd.model.records import Tick

from .records_for_tests import a_run

FIELDS = {"imu": 5, "sonar": 3, "tick": 10, "event": 4}

# Every msgpack type a hostile writer could put in a field, with the awkward numbers first.
scalars = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, 2**63, -(2**63), 2**64 - 1, 0, -1, True, None, "", "x" * 300]),
    st.integers(min_value=-(2**63), max_value=2**64 - 1), st.floats(), st.text(max_size=8), st.binary(max_size=8),
)
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=3), inner, max_size=3),
                      max_leaves=8)


def good_fields(kind):
    tick = Tick(1.0, 10, "mobility", [1.0, 2.0, 3.0, 4.0], [0.0] * 4, 4, 4, "teleop", 1.0, [])
    return {"imu": [1.0, 100, 1.0, 2.0, 3.0], "sonar": [1.0, 100, 50.0],
            "tick": [getattr(tick, f.name) for f in dataclasses.fields(tick)],
            "event": [1.0, "mark", "m", {}]}[kind]


def hostile_log(path, kind, index, value):
    """A clean run with one CRC-valid frame whose field ``index`` of a ``kind`` record is ``value``."""
    with LogWriter(path, make_header(None)) as writer:
        for record in a_run(40):
            writer.write(record)
    fields = good_fields(kind)
    fields[index] = value
    payload = msgpack.packb([TYPE_CODES[kind], *fields], use_bin_type=True)
    encoder = RecordEncoder()
    with open(path, "ab") as f:
        f.write(frame(payload))
        for record in a_run(3, t0=10.0):  # records after it still read
            f.write(frame(encoder.encode(record)))


VERBS = [
    ["log", "info", "{log}"], ["log", "info", "--json", "{log}"], ["log", "cat", "{log}"],
    ["log", "cat", "--since", "1", "--offsets", "{log}"], ["log", "verify", "{log}"],
    ["log", "export", "{log}", "-o", "{out}.npz"], ["log", "plot", "{log}", "-o", "{out}.png"],
    ["learn", "dataset", "{log}", "--window", "3", "-o", "{out}.npz"],
    ["learn", "edit", "{log}", "--cut", "0:0.05", "-o", "{out}.tdlog"],
    ["learn", "plot", "--run", "{log}", "-o", "{out}.png"],
]


def run_verb(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "Traceback" not in out, (argv, err)
    assert code in (0, 1, 2), (argv, code, err)
    lines = [line for line in err.splitlines() if line.strip()]
    # At most a line saying what was skipped and a line saying why the verb refused.
    assert all(line.startswith("trackd") for line in lines), (argv, err)
    assert sum(1 for line in lines if line.startswith("trackd: error:")) <= 1 and len(lines) <= 2, (argv, err)
    return code, out, err


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(sorted(FIELDS)), data=st.data(), value=values)
def test_reading_a_frame_with_any_field_value_never_raises_and_names_the_field(tmp_path, kind, data, value):
    path = tmp_path / "hostile.tdlog"
    index = data.draw(st.integers(0, FIELDS[kind] - 1))
    hostile_log(path, kind, index, value)
    reader = LogReader(path)
    records = reader.read_all()
    clean = len(a_run(40)) + len(a_run(3))
    if reader.bad_records:
        (bad,) = reader.bad_records
        assert len(records) == clean and bad.field in good_fields_names(kind)
        assert reader.skipped[-1].start == bad.start and "bad record" in reader.skipped[-1].reason
    else:
        assert len(records) == clean + 1 and not reader.skipped


def good_fields_names(kind):
    from trackd.model.records import RECORD_TYPES

    return [f.name for f in dataclasses.fields(RECORD_TYPES[kind])]


@pytest.mark.parametrize("kind,index,value", [
    ("imu", 0, "12.5"),                       # a string time
    ("tick", 3, [[1.0], [2.0]]),              # obs a list of lists
    ("tick", 3, 5.0),                         # obs not a list
    ("tick", 1, 2**63),                       # a tick number of 2**63
    ("tick", 0, math.nan),                    # a NaN time (plot)
    ("sonar", 2, math.inf),                   # an infinite distance
    ("event", 3, "data"),                     # data not a map
    ("tick", 9, ["ok", 3]),                   # health with a number
])
def test_every_verb_gives_a_clean_report_or_one_line(tmp_path, capsys, kind, index, value):
    path = tmp_path / "hostile.tdlog"
    hostile_log(path, kind, index, value)
    results = {}
    for verb in VERBS:
        argv = [part.format(log=path, out=tmp_path / "out") for part in verb]
        results[" ".join(verb[:2])] = run_verb(argv, capsys)
    code, out, _ = results["log verify"]
    reader = LogReader(path)
    reader.read_all()
    offset = reader.bad_records[0].start
    assert code == 1 and f"bytes {offset}.." in out and "bad record" in out
    for verb in ("learn dataset", "learn edit", "learn plot"):
        code, _, err = results[verb]
        assert code == 2 and f"byte {offset}" in err and str(path) in err, (verb, err)
    for verb in ("log export", "log plot"):
        code, _, err = results[verb]
        assert code == 0 and "1 bad records" in err, (verb, err)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(sorted(FIELDS)), data=st.data(), value=values)
def test_every_verb_survives_any_field_value(tmp_path_factory, capsys, kind, data, value):
    tmp = tmp_path_factory.mktemp("h")
    path = tmp / "hostile.tdlog"
    hostile_log(path, kind, data.draw(st.integers(0, FIELDS[kind] - 1)), value)
    for verb in VERBS:
        run_verb([part.format(log=path, out=tmp / "out") for part in verb], capsys)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(["schema", "provenance", "run_id", "segment", "primitives", "course", "config", "salt"]),
       value=values)
def test_a_header_key_of_the_wrong_type_is_dropped_and_reported(tmp_path_factory, capsys, key, value):
    tmp = tmp_path_factory.mktemp("h")
    path = tmp / "hostile.tdlog"
    header = make_header(None)
    header[key] = value
    with LogWriter(path, header) as writer:
        for record in a_run(40):
            writer.write(record)
    for verb in VERBS:
        run_verb([part.format(log=path, out=tmp / "out") for part in verb], capsys)


def test_a_frame_of_the_wrong_shape_is_skipped_not_decoded(tmp_path):
    path = tmp_path / "shape.tdlog"
    hostile_log(path, "imu", 0, 1.0)
    data = path.read_bytes()
    # An intact frame with the tick code but an imu's field count.
    payload = msgpack.packb([TYPE_CODES["tick"], 1.0, 100, 1.0, 2.0, 3.0])
    path.write_bytes(data + frame(payload))
    reader = LogReader(path)
    reader.read_all()
    assert reader.skipped[-1].reason == "payload does not match its schema"


def test_the_preamble_only_and_a_lone_marker_are_clean_reports(tmp_path, capsys):
    for name, data in {"p.tdlog": preamble(), "m.tdlog": preamble() + b"\xc1\x7eTK" + struct.pack("<II", 0, 2**31)}.items():
        path = tmp_path / name
        path.write_bytes(data)
        for verb in VERBS:
            run_verb([part.format(log=path, out=tmp_path / "out") for part in verb], capsys)
