"""``trackd log info | cat | verify | export | plot`` as an operator runs them."""

import json
import math

import pytest

from trackd.cli import main
from trackd.log.header import make_header
from trackd.log.reader import LogReader
from trackd.log.writer import LogWriter
from trackd.model.records import Tick

from .records_for_tests import a_demo_run


@pytest.fixture
def demo(tmp_path):
    path = tmp_path / "demo.tdlog"
    records = a_demo_run(30.0)
    with LogWriter(path, make_header(None, course="paper-demo")) as writer:
        for record in records:
            writer.write(record)
    return path, records


@pytest.fixture
def damaged(tmp_path, demo):
    path, records = demo
    data = bytearray(path.read_bytes())
    offsets = [o for o, _ in LogReader(path).entries()]
    data[offsets[100] + 14] ^= 0x40
    out = tmp_path / "damaged.tdlog"
    out.write_bytes(bytes(data[:-7]))  # and a torn tail
    return out, offsets[100]


def test_info_reports_duration_counts_and_nothing_skipped(demo, capsys):
    path, records = demo
    assert main(["log", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "duration  29.990 s" in out
    assert "imu       900  (30.0 Hz median)" in out and "tick      300" in out
    assert "skipped   0 bytes in 0 ranges" in out


def test_info_json_reports_gaps_and_skipped_ranges(tmp_path, capsys, damaged):
    path, offset = damaged
    records = [r for r in a_demo_run(10.0) if not (isinstance(r, Tick) and 3.0 < r.t < 4.0)]
    gappy = tmp_path / "gappy.tdlog"
    with LogWriter(gappy, {}) as writer:
        for record in records:
            writer.write(record)
    assert main(["log", "info", "--json", str(gappy), str(path)]) == 0
    first, second = (json.loads(line) for line in capsys.readouterr().out.splitlines())
    assert [g["type"] for g in first["gaps"]] == ["tick"] and first["missing_ticks"] == 10
    assert 2.9 < first["gaps"][0]["start_s"] < 3.1 and first["skipped_bytes"] == 0
    assert second["skipped_bytes"] > 0 and second["skipped"][0]["start"] == offset
    assert second["skipped"][-1]["reason"] == "torn tail"


def test_cat_prints_strict_json_lines_filtered_by_type_and_time(demo, capsys):
    path, _ = demo
    assert main(["log", "cat", str(path), "--type", "tick", "--type", "event", "--since", "11.5", "--until", "12.5"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert {line["type"] for line in lines} == {"tick", "event"}
    assert all(11.5 <= line["t"] <= 12.5 for line in lines)
    assert len([line for line in lines if line["type"] == "tick"]) == 10
    assert any(line["type"] == "event" and line["kind"] == "mark" for line in lines)


def test_cat_writes_nan_as_null_and_can_show_header_and_offsets(demo, capsys):
    path, records = demo
    assert main(["log", "cat", str(path), "--type", "sonar", "--header", "--offsets"]) == 0
    header, *lines = (json.loads(line) for line in capsys.readouterr().out.splitlines())
    assert header["type"] == "header" and header["course"] == "paper-demo"
    nan_count = sum(1 for r in records if r.TYPE == "sonar" and math.isnan(r.distance_cm))
    assert sum(1 for line in lines if line["distance_cm"] is None) == nan_count > 0
    offsets = [line["_offset"] for line in lines]
    assert offsets == sorted(offsets)


def test_cat_rejects_an_unknown_type(demo, capsys):
    path, _ = demo
    assert main(["log", "cat", str(path), "--type", "imu,lidar"]) == 2
    assert "unknown record type" in capsys.readouterr().err


def test_verify_exit_status(demo, damaged, capsys):
    assert main(["log", "verify", str(demo[0])]) == 0
    assert ": ok: " in capsys.readouterr().out
    path, offset = damaged
    assert main(["log", "verify", str(demo[0]), str(path)]) == 1
    out = capsys.readouterr().out
    assert "DAMAGED" in out and f"bytes {offset}.." in out and "torn tail" in out


def test_verify_of_a_newer_format_is_a_one_line_error(tmp_path, capsys):
    from trackd.log.format import preamble

    path = tmp_path / "future.tdlog"
    path.write_bytes(preamble(version=2))
    assert main(["log", "verify", str(path)]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert "format version 2" in line


def test_export_gives_arrays_per_field(demo, tmp_path, capsys):
    np = pytest.importorskip("numpy")
    path, records = demo
    out = tmp_path / "run.npz"
    assert main(["log", "export", str(path), "-o", str(out)]) == 0
    with np.load(out) as arrays:
        assert arrays["imu_t"].shape == (900,) and arrays["tick_obs"].shape == (300, 4)
        assert arrays["tick_applied"].dtype == np.int64 and arrays["tick_mode"][-1] == "manipulation"
        assert np.isnan(arrays["sonar_distance_cm"]).sum() > 0
        assert json.loads(str(arrays["header"]))["course"] == "paper-demo"
        assert json.loads(arrays["event_data"][0]) == {"mode": "mobility"}


def test_export_marks_a_missing_proposal_as_minus_one(tmp_path):
    np = pytest.importorskip("numpy")
    from trackd.log.export import columns

    ticks = [Tick(0.0, 0, "mobility", [0.0] * 4, [0.0] * 4, None, 4, "teleop"),
             Tick(0.1, 1, "mobility", [0.0] * 4, [0.0] * 4, 5, 5, "policy")]
    assert columns(ticks)["tick_proposed"].tolist() == [-1, 5]
    assert np.asarray(columns(ticks)["tick_health"]).tolist() == ["", ""]


def test_plot_draws_a_png(demo, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    path, _ = demo
    out = tmp_path / "run.png"
    assert main(["log", "plot", str(path), "-o", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
    assert "19 ticks where applied differs from proposed" in capsys.readouterr().out


def test_plot_of_a_log_with_ticks_only_and_no_policy(tmp_path):
    pytest.importorskip("matplotlib")
    from trackd.log.plot import plot_run

    path = tmp_path / "ticks.tdlog"
    with LogWriter(path, {}) as writer:
        for i in range(20):
            writer.write(Tick(i * 0.1, i, "mobility", [0.0, 1.0, 2.0, 50.0 - i], [0.0] * 4, None, 4, "teleop"))
    drawn = plot_run([path], tmp_path / "ticks.png")
    assert drawn == {"ticks": 20, "imu": 0, "sonar": 0, "differ": 0, "actions": [4], "events": 0, "events_drawn": 0,
                     "no_echo": 0}


def test_a_missing_file_is_a_clear_error(tmp_path, capsys):
    assert main(["log", "info", str(tmp_path / "nope.tdlog")]) == 2
    assert "no such log file" in capsys.readouterr().err


def test_cat_and_export_follow_a_rotated_run_across_its_segments(tmp_path, capsys):
    from trackd.log.sink import MsgpackLogOptions, MsgpackLogSink

    sink = MsgpackLogSink(MsgpackLogOptions(directory=str(tmp_path), rotate_bytes=8192), threaded=False)
    sink.open({})
    records = a_demo_run(10.0)
    for i, record in enumerate(records):
        sink.write(record)
        if i % 20 == 0:
            sink.pump()
    sink.close_sync()
    files = [str(p) for p in sorted(tmp_path.glob("*.tdlog"))]
    assert len(files) > 3
    assert main(["log", "cat", *files, "--type", "tick"]) == 0
    ticks = [json.loads(line)["tick"] for line in capsys.readouterr().out.splitlines()]
    assert ticks == list(range(100))
    assert main(["log", "verify", *files]) == 0
