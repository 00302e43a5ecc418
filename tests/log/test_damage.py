"""A torn tail, flipped bits or garbage cost only the records they touch; the reader says where."""

import random

import pytest

from trackd.log.format import PREAMBLE_SIZE
from trackd.log.header import make_header
from trackd.log.reader import BAD_CRC, HEADER_LOST, TORN_TAIL, LogReader
from trackd.log.writer import LogWriter

from .records_for_tests import a_run, one_of_each, same


def write_log(path, records):
    with LogWriter(path, make_header(None)) as writer:
        for record in records:
            writer.write(record)
    reader = LogReader(path)
    frames = [offset for offset, _ in reader.entries()]
    ends = frames[1:] + [reader.size]
    return path.read_bytes(), list(zip(frames, ends)), reader._start


@pytest.fixture
def small_log(tmp_path):
    records = one_of_each() + a_run(3)
    data, spans, header_end = write_log(tmp_path / "clean.tdlog", records)
    return records, data, spans, header_end


def read_bytes(tmp_path, data, name="damaged.tdlog"):
    path = tmp_path / name
    path.write_bytes(data)
    reader = LogReader(path)
    return reader, reader.read_all()


@pytest.mark.parametrize("seed", range(40))
def test_random_bit_flips_lose_exactly_the_touched_records(tmp_path, small_log, seed):
    records, data, spans, header_end = small_log
    rng = random.Random(seed)
    damaged = bytearray(data)
    touched = set()
    for _ in range(rng.randint(1, 4)):
        offset = rng.randrange(header_end, len(data))
        damaged[offset] ^= 1 << rng.randrange(8)
        touched |= {i for i, (start, end) in enumerate(spans) if start <= offset < end}
    reader, back = read_bytes(tmp_path, bytes(damaged))
    expected = [r for i, r in enumerate(records) if i not in touched]
    assert len(back) == len(expected) and all(same(a, b) for a, b in zip(expected, back))
    # The skipped ranges are exactly the touched frames, merged where adjacent.
    lost = sorted(spans[i] for i in touched)
    merged = []
    for start, end in lost:
        if merged and merged[-1][1] == start:
            merged[-1] = (merged[-1][0], end)
        else:
            merged.append((start, end))
    assert [(s.start, s.end) for s in reader.skipped] == merged


def test_one_flipped_bit_is_reported_with_its_frame_offsets(tmp_path, small_log):
    records, data, spans, _ = small_log
    start, end = spans[3]
    damaged = bytearray(data)
    damaged[start + 20] ^= 0x10
    reader, back = read_bytes(tmp_path, bytes(damaged))
    assert len(back) == len(records) - 1
    (skip,) = reader.skipped
    assert (skip.start, skip.end, skip.reason) == (start, end, BAD_CRC)
    assert f"bytes {start}..{end}" in str(skip)


def test_a_damaged_header_loses_the_header_but_not_the_records(tmp_path, small_log):
    records, data, spans, header_end = small_log
    damaged = bytearray(data)
    damaged[PREAMBLE_SIZE + 30] ^= 0x01
    reader, back = read_bytes(tmp_path, bytes(damaged))
    assert reader.header == {}
    assert len(back) == len(records)
    assert [(s.start, s.end, s.reason) for s in reader.skipped] == [(PREAMBLE_SIZE, header_end, HEADER_LOST)]


def test_truncation_at_every_byte_offset_never_raises(tmp_path, small_log):
    records, data, spans, header_end = small_log
    path = tmp_path / "cut.tdlog"
    for cut in range(len(data) + 1):
        path.write_bytes(data[:cut])
        reader = LogReader(path)
        back = reader.read_all()
        whole = sum(1 for _, end in spans if end <= cut) if cut >= header_end else 0
        assert len(back) == whole, cut
        assert all(same(a, b) for a, b in zip(records, back))
        if cut >= header_end:
            readable_end = spans[whole - 1][1] if whole else header_end
            assert reader.skipped_bytes == cut - readable_end
            if cut > readable_end:
                assert [(s.start, s.end, s.reason) for s in reader.skipped] == [(readable_end, cut, TORN_TAIL)]
        elif cut:
            assert reader.header == {} and reader.skipped[-1].end == cut


def test_garbage_between_records_is_skipped_and_reading_resumes(tmp_path, small_log):
    records, data, spans, _ = small_log
    start, _ = spans[5]
    garbage = bytes(random.Random(1).randrange(256) for _ in range(300)) + b"\xc1\x7eTK" + b"\xff" * 20
    reader, back = read_bytes(tmp_path, data[:start] + garbage + data[start:])
    assert len(back) == len(records) and all(same(a, b) for a, b in zip(records, back))
    (skip,) = reader.skipped
    assert (skip.start, skip.end) == (start, start + len(garbage))


def test_a_torn_record_in_the_middle_costs_that_record_only(tmp_path, small_log):
    """A write cut short by a crash, then more records appended after a restart of the writer."""
    records, data, spans, _ = small_log
    start, end = spans[4]
    torn = data[: start + (end - start) // 2] + data[end:]
    reader, back = read_bytes(tmp_path, torn)
    assert len(back) == len(records) - 1
    assert [(s.start, s.end) for s in reader.skipped] == [(start, start + (end - start) // 2)]


def test_an_empty_file_is_an_empty_log(tmp_path):
    reader, back = read_bytes(tmp_path, b"")
    assert back == [] and reader.skipped == [] and reader.header == {}
