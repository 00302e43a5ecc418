"""Faults under a running sink: its directory deleted, the disk full, a write after close."""

import errno
import os
import shutil
import stat

from trackd.cli import main
from trackd.log.reader import LogReader
from trackd.log.sink import MsgpackLogOptions, MsgpackLogSink
from trackd.log.writer import LogWriter, open_new_file
from trackd.model.records import Event, ImuSample

from .test_sink import FakeClock


def records_of(paths):
    out = []
    for path in paths:
        reader = LogReader(path)
        out += reader.read_all()
        assert reader.skipped == [], (path, reader.skipped)
    return out


def test_a_deleted_log_directory_is_noticed_reported_and_the_run_goes_on_in_a_new_file(tmp_path, capsys):
    clock, events = FakeClock(), []
    directory = tmp_path / "logs"
    sink = MsgpackLogSink(MsgpackLogOptions(directory=str(directory)), clock=clock, emit=events.append, threaded=False)
    sink.open({"run_id": "0123456789abcdef"})
    for i in range(50):
        sink.write(ImuSample(float(i), i, 0, 0, 0))
    sink.pump()
    first = sink.paths[0]
    shutil.rmtree(directory)  # an operator cleaning up, mid-run
    for i in range(50, 100):
        sink.write(ImuSample(float(i), i, 0, 0, 0))
    sink.pump()  # noticed before writing: these go to a new file
    sink.report()
    sink.close_sync()

    assert [e.kind for e in events] == ["log-error", "log-rotated"]
    assert str(first) in events[0].message and events[0].data == {"path": str(first), "lost": 0, "deleted": 50}
    stats = sink.stats()
    assert stats["reopened"] == 1 and stats["log_errors"] == 1 and stats["lost_write_errors"] == 0
    assert stats["written"] + stats["lost_write_errors"] == stats["accepted"]
    (second,) = [p for p in sink.paths if p.exists()]
    assert second.parent == directory and LogReader(second).header["run_id"] == "0123456789abcdef"
    assert LogReader(second).header["segment"] == 1
    back = records_of([second])
    assert [r.t_mcu_ms for r in back if isinstance(r, ImuSample)] == list(range(50, 100))
    assert [r.kind for r in back if isinstance(r, Event)] == ["log-error", "log-rotated"]
    capsys.readouterr()
    assert main(["log", "verify", str(second)]) == 0
    assert "ok" in capsys.readouterr().out


def test_records_written_after_the_deletion_are_counted_lost(tmp_path):
    directory = tmp_path / "logs"
    sink = MsgpackLogSink(MsgpackLogOptions(directory=str(directory)), clock=FakeClock(), threaded=False)
    sink.open({})
    sink.write(ImuSample(0.0, 0, 0, 0, 0))
    sink.pump()

    class DeletingWriter:  # the directory goes between the check before the write and the write
        def __init__(self, real):
            self.real = real

        def write_payloads(self, payloads):
            shutil.rmtree(directory)
            self.real.write_payloads(payloads)

        def __getattr__(self, name):
            return getattr(self.real, name)

    sink._writer = DeletingWriter(sink._writer)
    for i in range(1, 11):
        sink.write(ImuSample(float(i), i, 0, 0, 0))
    sink.pump()
    sink.write(ImuSample(11.0, 11, 0, 0, 0))
    sink.pump()
    sink.close_sync()
    stats = sink.stats()
    assert stats["lost_write_errors"] == 10 and stats["reopened"] == 1
    (alive,) = [p for p in sink.paths if p.exists()]
    back = records_of([alive])
    assert [r.t_mcu_ms for r in back if isinstance(r, ImuSample)] == [11]
    (event,) = [r for r in back if isinstance(r, Event) and r.kind == "log-error"]
    assert event.data["lost"] == 10 and event.data["deleted"] == 11


def test_a_full_disk_event_is_in_the_log_once_it_recovers_and_the_log_verifies(tmp_path, capsys, monkeypatch):
    clock = FakeClock()
    sink = MsgpackLogSink(MsgpackLogOptions(directory=str(tmp_path / "logs"), retry_s=1.0), clock=clock, threaded=False)
    sink.open({})
    import trackd.log.writer as writer_module

    real_write, full = writer_module.write_all, {"on": False}

    def write_all(f, data):  # the writer's file write, failing as a full disk does
        if full["on"]:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_write(f, data)

    monkeypatch.setattr(writer_module, "write_all", write_all)
    for step in range(60):
        clock.now += 0.1
        full["on"] = 20 <= step < 30
        sink.write(ImuSample(clock.now, step, 0, 0, 0))
        sink.pump()
        sink.report()
    sink.close_sync()
    (path,) = sink.paths
    back = records_of([path])
    kinds = [r.kind for r in back if isinstance(r, Event)]
    assert kinds == ["log-error", "log-recovered"]
    numbers = [r.t_mcu_ms for r in back if isinstance(r, ImuSample)]
    assert numbers[:20] == list(range(20)) and numbers[-1] == 59 and sink.stats()["log_errors"] == 1
    capsys.readouterr()
    assert main(["log", "verify", str(path)]) == 0


def test_logs_are_created_0640_whatever_the_umask(tmp_path):
    old = os.umask(0o002)
    try:
        sink = MsgpackLogSink(MsgpackLogOptions(directory=str(tmp_path / "logs")), threaded=False)
        sink.open({})
        sink.write(ImuSample(0.0, 0, 0, 0, 0))
        sink.close_sync()
        with LogWriter(tmp_path / "offline.tdlog", {}):
            pass
        os.umask(0o077)
        path = tmp_path / "strict.tdlog"
        open_new_file(path).close()
    finally:
        os.umask(old)
    for p in (*sink.paths, tmp_path / "offline.tdlog", path):
        assert stat.S_IMODE(p.stat().st_mode) == 0o640, p


def test_a_write_after_close_is_counted_and_writes_nothing(tmp_path):
    sink = MsgpackLogSink(MsgpackLogOptions(directory=str(tmp_path / "logs")), threaded=False)
    sink.open({})
    sink.write(ImuSample(0.0, 0, 0, 0, 0))
    sink.close_sync()
    (path,) = sink.paths
    size = path.stat().st_size
    sink.write(ImuSample(1.0, 1, 0, 0, 0))
    sink.write(Event(1.0, "shutdown", "late", {}))
    sink.pump()
    sink.report()
    sink.close_sync()
    assert sink.stats()["writes_after_close"] == 2 and path.stat().st_size == size and sink.paths == [path]
