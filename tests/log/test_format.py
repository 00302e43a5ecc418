"""The bytes of a log, as docs/log-format.md describes them, and round trips of every record type."""

import hashlib
import struct
import zlib

import msgpack
import pytest

from trackd.config import Config
from trackd.errors import InputError
from trackd.log import format as fmt
from trackd.log.header import make_header
from trackd.log.reader import LogReader, read_log
from trackd.log.writer import LogWriter
from trackd.model.records import RECORD_TYPES, SCHEMA_VERSION, Event, ImuSample, Tick

from .records_for_tests import one_of_each, same


def test_crc_is_crc32_iso_hdlc_with_its_catalogue_check_value():
    assert fmt.CRC_NAME == "CRC-32/ISO-HDLC"
    assert zlib.crc32(b"123456789") == fmt.CRC_CHECK == 0xCBF43926


def test_every_record_type_round_trips(tmp_path):
    records = one_of_each()
    assert {type(r) for r in records} == set(RECORD_TYPES.values())
    path = tmp_path / "run.tdlog"
    with LogWriter(path, make_header(None)) as writer:
        for record in records:
            writer.write(record)
    header, back, skipped = read_log(path)
    assert skipped == []
    assert len(back) == len(records) and all(same(a, b) for a, b in zip(records, back))
    assert header["format_version"] == fmt.FORMAT_VERSION and header["schema_version"] == SCHEMA_VERSION


def test_numpy_values_in_a_record_are_logged_as_plain_numbers(tmp_path):
    np = pytest.importorskip("numpy")
    path = tmp_path / "np.tdlog"
    with LogWriter(path, {}) as writer:
        writer.write(Tick(1.0, 1, "mobility", np.array([1.0, 2.0, 3.0, 4.0]), [0.0] * 4, None, 4, "policy"))
        writer.write(Event(1.1, "fault", "x", {"arr": np.arange(3), "f": np.float32(0.5)}))
    tick, event = LogReader(path).read_all()
    assert tick.obs == [1.0, 2.0, 3.0, 4.0]
    assert event.data == {"arr": [0, 1, 2], "f": 0.5}


def test_a_log_decodes_by_hand_from_the_documented_layout(tmp_path):
    """What a reader in another language does: preamble, then marker | crc | length | payload."""
    path = tmp_path / "run.tdlog"
    imu = ImuSample(1.0, 1000, 10.0, 20.0, 30.0)
    with LogWriter(path, make_header(None, course="paper-demo")) as writer:
        writer.write(imu)
    data = path.read_bytes()
    magic, version = struct.unpack_from("<8sI", data, 0)
    assert magic == b"TRKDLOG\x00" and version == 1
    frames, pos = [], 12
    while pos < len(data):
        marker, crc, length = struct.unpack_from("<4sII", data, pos)
        assert marker == b"\xc1\x7eTK"
        assert zlib.crc32(data[pos + 8 : pos + 12 + length]) == crc
        frames.append(msgpack.unpackb(data[pos + 12 : pos + 12 + length], strict_map_key=False))
        pos += 12 + length
    (code, header), record = frames
    assert code == 0 and header["course"] == "paper-demo"
    assert record[0] == header["schema"]["imu"]["code"] == 1
    assert dict(zip(header["schema"]["imu"]["fields"], record[1:])) == imu.to_dict()


def test_header_holds_schema_config_plugins_models_salt_and_provenance(tmp_path):
    model = tmp_path / "mobility.npz"
    model.write_bytes(b"weights")
    config = Config()
    from trackd.config import PolicySlot

    config.policies["mobility"] = PolicySlot("lstm", {"model": str(model)})
    header = make_header(config, seed=3)
    assert header["schema"]["tick"]["fields"][:3] == ["t", "tick", "mode"]
    assert header["config"]["tick"]["rate_hz"] == 10.0
    assert "msgpack-log" in header["plugins"]
    assert header["models"]["mobility"]["sha256"] == hashlib.sha256(b"weights").hexdigest()
    assert len(header["salt"]) == 32 and header["salt"] != make_header(None)["salt"]
    assert header["provenance"]["trackd"] and header["seed"] == 3
    msgpack.packb(header)  # the whole header is plain data


def test_a_missing_model_file_is_noted_not_fatal(tmp_path):
    from trackd.config import PolicySlot

    config = Config()
    config.policies["mobility"] = PolicySlot("lstm", {"model": str(tmp_path / "gone.npz")})
    entry = make_header(config)["models"]["mobility"]
    assert entry["sha256"] is None and entry["error"]


def test_unknown_format_version_is_one_clear_line(tmp_path):
    path = tmp_path / "future.tdlog"
    path.write_bytes(fmt.preamble(version=9) + fmt.frame(msgpack.packb([0, {}])))
    with pytest.raises(InputError) as err:
        LogReader(path)
    message = str(err.value)
    assert "\n" not in message and "version 9" in message and str(path) in message


@pytest.mark.parametrize("content", [b"hello world, not a log", b"\x00" * 40, b"TRKDLOX\x00\x01\x00\x00\x00"])
def test_a_file_that_is_not_a_log_is_refused(tmp_path, content):
    path = tmp_path / "x.tdlog"
    path.write_bytes(content)
    with pytest.raises(InputError, match="not a trackd log"):
        LogReader(path)


def test_a_missing_file_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="no such log file"):
        LogReader(tmp_path / "nope.tdlog")


def test_an_older_schema_with_fewer_fields_still_reads(tmp_path):
    """A log from a writer whose Tick had no ``health``: the field takes its default."""
    old_fields = [f for f in fmt.schema()["tick"]["fields"] if f != "health"]
    header = {"schema": dict(fmt.schema(), tick={"code": 3, "fields": old_fields})}
    path = tmp_path / "old.tdlog"
    values = [3, 1.0, 7, "mobility", [1.0, 2.0, 3.0, 4.0], [0.0] * 4, 5, 5, "policy", 1.0]
    path.write_bytes(fmt.preamble() + fmt.frame(msgpack.packb([0, header])) + fmt.frame(msgpack.packb(values)))
    (tick,) = LogReader(path).read_all()
    assert tick.tick == 7 and tick.health == []


def test_a_record_type_from_a_newer_writer_is_counted_not_fatal(tmp_path):
    header = {"schema": dict(fmt.schema(), battery={"code": 9, "fields": ["t", "volts"]})}
    imu = [1, 1.0, 1, 0.0, 0.0, 0.0]
    path = tmp_path / "new.tdlog"
    path.write_bytes(fmt.preamble() + fmt.frame(msgpack.packb([0, header])) + fmt.frame(msgpack.packb([9, 1.0, 7.4]))
                     + fmt.frame(msgpack.packb(imu)))
    reader = LogReader(path)
    assert [type(r) for r in reader] == [ImuSample]
    assert reader.unknown_records == 1 and reader.skipped == []


def test_a_frame_with_the_wrong_field_count_is_skipped(tmp_path):
    path = tmp_path / "bad.tdlog"
    good = fmt.frame(msgpack.packb([1, 1.0, 1, 0.0, 0.0, 0.0]))
    bad = fmt.frame(msgpack.packb([1, 1.0, 1]))
    head = fmt.preamble() + fmt.frame(msgpack.packb([0, {}]))
    path.write_bytes(head + bad + good)
    reader = LogReader(path)
    assert len(reader.read_all()) == 1
    (skip,) = reader.skipped
    assert (skip.start, skip.end) == (len(head), len(head) + len(bad)) and "schema" in skip.reason


def test_writer_fsyncs_on_the_interval_it_was_given(tmp_path, monkeypatch):
    synced = []
    monkeypatch.setattr("trackd.log.writer.os.fsync", lambda fd: synced.append(fd))
    now = [0.0]
    writer = LogWriter(tmp_path / "a.tdlog", {}, fsync_interval_s=1.0, clock=lambda: now[0])
    assert synced  # the header (and the new file's directory entry) are durable at once
    at_open = len(synced)
    writer.write(ImuSample(0.0, 0, 0, 0, 0))
    now[0] = 0.99
    writer.write(ImuSample(0.0, 0, 0, 0, 0))
    assert len(synced) == at_open and writer.records_synced == 0
    now[0] = 1.0
    writer.write(ImuSample(0.0, 0, 0, 0, 0))
    assert len(synced) == at_open + 1 and writer.records_synced == 3
    writer.close()
    assert writer.closed


def test_the_reader_sketched_in_the_format_doc_reads_a_real_log(tmp_path):
    """docs/log-format.md must be enough to read a log without trackd."""
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "log-format.md").read_text()
    code = doc.split("```python\n", 1)[1].split("```", 1)[0]
    namespace: dict = {}
    exec(code, namespace)
    records = one_of_each()
    path = tmp_path / "run.tdlog"
    with LogWriter(path, make_header(None)) as writer:
        for record in records:
            writer.write(record)
    data = bytearray(path.read_bytes())
    data[-5] ^= 0xFF  # the sketch must resynchronise too
    path.write_bytes(bytes(data))
    back = list(namespace["read"](str(path)))
    assert [name for name, _ in back] == [r.TYPE for r in records[:-1]]
    assert back[0][1] == records[0].to_dict()


def test_verify_says_how_many_records_of_unknown_types_it_did_not_check(tmp_path, capsys):
    from trackd.cli import main

    header = {"schema": dict(fmt.schema(), battery={"code": 9, "fields": ["t", "volts"]})}
    path = tmp_path / "new.tdlog"
    path.write_bytes(fmt.preamble() + fmt.frame(msgpack.packb([0, header])) + fmt.frame(msgpack.packb([9, 1.0, 7.4]))
                     + fmt.frame(msgpack.packb([1, 1.0, 1, 0.0, 0.0, 0.0])))
    assert main(["log", "verify", str(path)]) == 0
    assert "ok: 1 records" in (out := capsys.readouterr().out)
    assert "1 records of types this version does not know, not checked" in out
