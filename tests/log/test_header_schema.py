"""A header frame that is intact but whose ``schema`` entries are damaged: the records of a type
this version knows are still read (by its own schema), and the damage is reported, never a clean
``verify`` over records silently dropped as "unknown"."""

from trackd.cli import main
from trackd.log.header import make_header
from trackd.log.reader import LogReader
from trackd.log.writer import LogWriter

from .records_for_tests import a_run


def write_log(path, schema_entries):
    header = make_header(None)
    header["schema"] = {**header["schema"], **schema_entries}
    records = list(a_run(40))
    with LogWriter(path, header) as writer:
        for record in records:
            writer.write(record)
    return records


def test_a_malformed_schema_entry_falls_back_and_verify_reports_it(tmp_path, capsys):
    path = tmp_path / "schema.tdlog"
    records = write_log(path, {"tick": {"code": 3, "fields": 7}})
    reader = LogReader(path)
    read = reader.read_all()
    assert len(read) == len(records)
    assert reader.unknown_records == 0
    assert any("'tick'" in p for p in reader.header_problems)
    assert main(["log", "verify", str(path)]) == 1
    out = capsys.readouterr().out
    assert "DAMAGED" in out and "header schema entry 'tick'" in out


def test_a_schema_entry_with_a_non_integer_code_is_not_coerced(tmp_path, capsys):
    path = tmp_path / "code.tdlog"
    records = write_log(path, {"imu": {"code": "1", "fields": ["t", "t_mcu_ms", "yaw_deg", "pitch_deg", "roll_deg"]}})
    reader = LogReader(path)
    assert len(reader.read_all()) == len(records)
    assert any("'imu'" in p for p in reader.header_problems)
    assert main(["log", "verify", str(path)]) == 1
    capsys.readouterr()


def test_a_schema_whose_types_are_all_intact_is_clean(tmp_path, capsys):
    path = tmp_path / "ok.tdlog"
    write_log(path, {})
    assert LogReader(path).header_problems == []
    assert main(["log", "verify", str(path)]) == 0
    capsys.readouterr()
