"""`log verify` reads any flood of frame markers in linear time: the bytes it checksums and decodes
stay within a fixed multiple of the file's size, however the candidates' payloads begin and
whatever length they claim (bench/bench_log.py measures the seconds)."""

import struct
import sys
import zlib
from pathlib import Path

import msgpack
import pytest

import trackd.log.reader as reader_module
from trackd.log.format import MARKER, RecordEncoder, frame, preamble
from trackd.log.header import make_header
from trackd.log.reader import UNCHECKED, LogReader
from trackd.model.records import Event

from .records_for_tests import a_run

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from bench_log import FLOODS, marker_flood  # noqa: E402


def a_log(records) -> bytes:
    encoder = RecordEncoder()
    return preamble() + frame(encoder.encode_header(make_header(None))) + b"".join(
        frame(encoder.encode(r)) for r in records)


class Work:
    """Bytes handed to zlib.crc32 and to msgpack's decoders while a file is read."""

    def __init__(self, monkeypatch):
        self.bytes = 0
        crc32, unpackb, feed = zlib.crc32, msgpack.unpackb, msgpack.Unpacker.feed

        def counted_crc32(data, *args):
            self.bytes += len(data)
            return crc32(data, *args)

        def counted_unpackb(data, *args, **kwargs):
            self.bytes += len(data)
            return unpackb(data, *args, **kwargs)

        class CountedUnpacker(msgpack.Unpacker):
            def feed(inner, data):
                self.bytes += len(data)
                return feed(inner, data)

        monkeypatch.setattr(reader_module.zlib, "crc32", counted_crc32)
        monkeypatch.setattr(reader_module.msgpack, "unpackb", counted_unpackb)
        monkeypatch.setattr(reader_module.msgpack, "Unpacker", CountedUnpacker)


@pytest.mark.parametrize("flood", sorted(FLOODS))
def test_the_work_of_reading_a_flood_grows_linearly_with_its_size(monkeypatch, flood):
    head, short = FLOODS[flood]
    per_byte = []
    for size in (256 << 10, 1 << 20, 4 << 20):
        data = marker_flood(size, head=head, short=short)
        work = Work(monkeypatch)
        reader = LogReader("flood.tdlog", data=data)
        assert reader.read_all() == []
        assert reader.skipped_bytes == len(data) - 12
        # The spanning candidates' budget (twice the file, and a spare MiB) is checked by decode
        # and CRC, each at most about once more; the rest is a CRC or a first few bytes each.
        assert work.bytes <= 8 * len(data) + 3 * reader_module._SPANNING_SPARE, (size, work.bytes)
        per_byte.append(work.bytes / len(data))
    assert per_byte[-1] <= per_byte[0] + 0.5, per_byte  # per byte, no more for a larger flood


def test_past_the_budget_a_spanning_candidate_is_skipped_as_unchecked_and_records_after_it_still_read(tmp_path):
    flood = marker_flood(1 << 20, head=FLOODS["an event whose message runs to the end"][0])[12:]
    encoder = RecordEncoder()
    # The flood's candidates claim to run to the end of the flood; then two whole records follow.
    tail = b"".join(frame(encoder.encode(r)) for r in a_run(2))
    head = a_log([])
    data = head + flood + tail
    reader = LogReader("f.tdlog", data=data)
    records = reader.read_all()
    assert len(records) == len(a_run(2))
    assert [(s.start, s.end) for s in reader.skipped] == [(len(head), len(data) - len(tail))]


def test_the_budget_is_spent_only_on_candidates_that_span_a_marker(monkeypatch):
    monkeypatch.setattr(reader_module, "_SPANNING_BUDGET_PER_BYTE", 0)
    monkeypatch.setattr(reader_module, "_SPANNING_SPARE", 0)
    # A record whose data holds a marker's bytes (in a bin value) spans a marker: with no budget it
    # is skipped, said as such, and the records around it read.
    odd = Event(5.0, "note", "", {"raw": MARKER * 200})
    data = a_log([*a_run(2), odd, *a_run(2, t0=6.0)])
    reader = LogReader("odd.tdlog", data=data)
    records = reader.read_all()
    assert odd not in records and len(records) == 2 * len(a_run(2))
    assert reader.skipped[0].reason == UNCHECKED


def test_with_the_budget_a_record_holding_a_markers_bytes_reads(tmp_path):
    odd = Event(5.0, "note", "", {"raw": MARKER * 200})
    data = a_log([*a_run(2), odd])
    reader = LogReader("odd.tdlog", data=data)
    assert odd in reader.read_all() and not reader.skipped


def test_a_short_candidate_with_a_bad_crc_is_said_to_be_one():
    data = a_log(a_run(1)) + MARKER + struct.pack("<II", 1, 5) + b"\x94\x02\x00\x00\x00"
    reader = LogReader("c.tdlog", data=data)
    assert len(reader.read_all()) == len(a_run(1))
    assert [s.reason for s in reader.skipped] == ["crc mismatch"]
