"""``trackd log export --format mcap``: what Foxglove and PlotJuggler read is what ``log cat`` says."""

import json

import pytest

from trackd.cli import main
from trackd.log.header import make_header
from trackd.log.reader import LogReader
from trackd.log.writer import LogWriter
from trackd.model.records import RECORD_TYPES

from .records_for_tests import a_demo_run, one_of_each

mcap_reader = pytest.importorskip("mcap.reader")


def write(path, records, **header):
    with LogWriter(path, make_header(None, **header)) as writer:
        for record in records:
            writer.write(record)
    return path


def cat_lines(capsys, path):
    assert main(["log", "cat", str(path)]) == 0
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def read_mcap(path):
    with open(path, "rb") as stream:
        reader = mcap_reader.make_reader(stream)
        summary = reader.get_summary()
        messages = [(channel.topic, schema, message)
                    for schema, channel, message in reader.iter_messages(log_time_order=False)]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return summary, messages, metadata


@pytest.mark.parametrize("records", [a_demo_run(12.0), one_of_each()], ids=["demo", "awkward-values"])
def test_every_record_reads_back_as_log_cat_prints_it(tmp_path, capsys, records):
    path = write(tmp_path / "run.tdlog", records, course="paper-demo")
    out = tmp_path / "run.mcap"
    assert main(["log", "export", "--format", "mcap", str(path), "-o", str(out)]) == 0
    assert f"{len(records)} messages" in capsys.readouterr().out
    expected = cat_lines(capsys, path)
    _, messages, _ = read_mcap(out)
    assert len(messages) == len(expected)
    for i, ((topic, schema, message), line) in enumerate(zip(messages, expected)):
        kind = line.pop("type")
        assert topic == f"/trackd/{kind}" and schema.name == f"trackd.{kind}" and schema.encoding == "jsonschema"
        assert json.loads(message.data) == line, f"record {i}"
        assert message.log_time == message.publish_time == round(line["t"] * 1e9)
        assert message.sequence == i


def test_one_channel_per_record_type_with_a_json_schema_each(tmp_path, capsys):
    path = write(tmp_path / "run.tdlog", one_of_each())
    out = tmp_path / "run.mcap"
    assert main(["log", "export", str(path), "-o", str(out)]) == 0  # the suffix picks the format
    summary, messages, _ = read_mcap(out)
    channels = {c.topic: c for c in summary.channels.values()}
    assert sorted(channels) == sorted(f"/trackd/{name}" for name in RECORD_TYPES)
    assert {c.message_encoding for c in channels.values()} == {"json"}
    assert summary.statistics.message_count == len(one_of_each())
    for _, schema, message in messages:
        assert_fits(json.loads(message.data), json.loads(schema.data))


JSON_TYPES = {"number": (int, float), "integer": (int,), "string": (str,), "array": (list,), "object": (dict,),
              "null": (type(None),), "boolean": (bool,)}


def assert_fits(value, schema):
    """The subset of JSON Schema the export uses: type (one or a list), properties, required, items."""
    kinds = schema.get("type")
    if kinds is not None:
        kinds = [kinds] if isinstance(kinds, str) else kinds
        assert any(isinstance(value, JSON_TYPES[k]) and not (isinstance(value, bool) and k != "boolean")
                   for k in kinds), (value, kinds)
    if isinstance(value, dict) and "properties" in schema:
        assert set(schema["required"]) == set(value)
        for key, sub in schema["properties"].items():
            assert_fits(value[key], sub)
    if isinstance(value, list) and "items" in schema:
        for item in value:
            assert_fits(item, schema["items"])


def test_the_run_header_is_the_mcap_metadata(tmp_path, capsys):
    path = write(tmp_path / "run.tdlog", one_of_each(), course="paper-demo", seed=3)
    out = tmp_path / "run.mcap"
    assert main(["log", "export", "--format", "mcap", str(path), "-o", str(out)]) == 0
    _, _, metadata = read_mcap(out)
    header = {k: json.loads(v) for k, v in metadata["trackd.header"].items()}
    assert header["course"] == "paper-demo" and header["seed"] == 3
    assert header["run_id"] == LogReader(path).header["run_id"]


def test_a_damaged_log_is_exported_up_to_its_damage_and_the_skip_said_in_one_line(tmp_path, capsys):
    path = write(tmp_path / "run.tdlog", a_demo_run(10.0))
    data = bytearray(path.read_bytes())
    offsets = [o for o, _ in LogReader(path).entries()]
    data[offsets[50] + 14] ^= 0x40
    damaged = tmp_path / "damaged.tdlog"
    damaged.write_bytes(bytes(data[:-5]))
    out = tmp_path / "damaged.mcap"
    assert main(["log", "export", "--format", "mcap", str(damaged), "-o", str(out)]) == 0
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"trackd log export: {damaged}: skipped ") and "bytes in 2 ranges" in line
    expected = cat_lines(capsys, damaged)
    capsys.readouterr()
    _, messages, _ = read_mcap(out)
    assert [json.loads(m.data) for _, _, m in messages] == [{k: v for k, v in e.items() if k != "type"}
                                                             for e in expected]
    assert len(messages) == len(offsets) - 2  # the flipped record and the torn last one


def test_npz_stays_the_default_and_an_unknown_format_is_refused(tmp_path, capsys):
    path = write(tmp_path / "run.tdlog", one_of_each())
    assert main(["log", "export", str(path), "-o", str(tmp_path / "run.npz")]) == 0
    assert (tmp_path / "run.npz").exists()
    with pytest.raises(SystemExit):
        main(["log", "export", "--format", "csv", str(path), "-o", str(tmp_path / "run.csv")])
    assert "invalid choice: 'csv'" in capsys.readouterr().err
