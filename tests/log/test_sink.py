"""The ``msgpack`` sink: never blocks or fails a tick, rotates, fsyncs on time, survives a full disk."""

import asyncio
import errno
import os
import threading

import pytest

from trackd.config import Config
from trackd.config.settings import parse_options
from trackd.errors import ConfigErrors
from trackd.interfaces import PluginContext
from trackd.log.reader import LogReader
from trackd.log.sink import MsgpackLogOptions, MsgpackLogSink, segment_due
from trackd.log.writer import open_new_file
from trackd.model.records import Event, ImuSample
from trackd.plugins import get_host

from .records_for_tests import a_run, same


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def read_segments(paths):
    records = []
    for path in paths:
        reader = LogReader(path)
        records += reader.read_all()
        assert reader.skipped == [], (path, reader.skipped)
    return records


def make_sink(tmp_path, clock=None, emit=None, **options):
    opts = MsgpackLogOptions(directory=str(tmp_path / "logs"), **options)
    sink = MsgpackLogSink(opts, clock=clock or FakeClock(), emit=emit, threaded=False)
    sink.open({"run_id": "abcdef0123456789", "course": "test"})
    return sink


def test_registered_as_msgpack_with_validated_options(tmp_path):
    entry = get_host().sinks().get("msgpack")
    assert entry.options is MsgpackLogOptions
    options = parse_options(entry.options, {"directory": str(tmp_path), "rotate_s": 60.0}, "log.options.msgpack")
    assert options.fsync_interval_s == 1.0 and options.rotate_s == 60.0
    with pytest.raises(ConfigErrors, match="fsync_interval_s"):
        parse_options(entry.options, {"fsync_interval_s": 0}, "log.options.msgpack")
    config = Config()
    config.daemon.state_dir = str(tmp_path / "state")
    sink = entry.factory(MsgpackLogOptions(), PluginContext(config, get_host().primitives()))
    assert sink.directory == tmp_path / "state" / "logs"


def test_close_writes_everything_queued_and_it_reads_back(tmp_path):
    sink = make_sink(tmp_path)
    records = a_run(20)
    for record in records:
        sink.write(record)
    sink.close_sync()
    (path,) = sink.paths
    assert path.name.startswith("run-") and "-abcdef01-000" in path.name and path.suffix == ".tdlog"
    back = read_segments(sink.paths)
    assert len(back) == len(records) and all(same(a, b) for a, b in zip(records, back))
    assert LogReader(path).header["course"] == "test"
    stats = sink.stats()
    assert stats["written"] == stats["synced"] == len(records) and stats["dropped_queue_full"] == 0


def test_rotation_by_size_keeps_every_record_in_order(tmp_path):
    sink = make_sink(tmp_path, rotate_bytes=4096)
    records = a_run(60)
    for i, record in enumerate(records):
        sink.write(record)
        if i % 10 == 0:
            sink.pump()
    sink.close_sync()
    assert len(sink.paths) >= 5
    back = [r for r in read_segments(sink.paths) if not isinstance(r, Event)]
    assert len(back) == len(records) and all(same(a, b) for a, b in zip(records, back))
    headers = [LogReader(p).header for p in sink.paths]
    assert [h["segment"] for h in headers] == list(range(len(sink.paths)))
    assert [h["previous"] for h in headers[1:]] == [p.name for p in sink.paths[:-1]]
    assert len({h["run_id"] for h in headers}) == 1
    rotations = [r for r in read_segments(sink.paths) if isinstance(r, Event) and r.kind == "log-rotated"]
    assert len(rotations) == len(sink.paths) - 1


def test_rotation_by_time_and_fsync_at_rotation(tmp_path, monkeypatch):
    synced = []
    monkeypatch.setattr("trackd.log.writer.os.fsync", lambda fd: synced.append(fd))
    clock = FakeClock()
    sink = make_sink(tmp_path, clock=clock, rotate_s=60.0)
    sink.write(ImuSample(1.0, 1, 0, 0, 0))
    sink.pump()
    clock.now += 59.0
    sink.write(ImuSample(2.0, 2, 0, 0, 0))
    sink.pump()
    assert len(sink.paths) == 1
    before = len(synced)
    clock.now += 1.0
    sink.write(ImuSample(3.0, 3, 0, 0, 0))
    sink.pump()
    assert len(sink.paths) == 2 and len(synced) > before  # the old file was fsynced as it closed
    sink.close_sync()
    assert [r.t for r in read_segments(sink.paths) if isinstance(r, ImuSample)] == [1.0, 2.0, 3.0]


def test_fsync_at_least_every_interval(tmp_path, monkeypatch):
    synced = []
    monkeypatch.setattr("trackd.log.writer.os.fsync", lambda fd: synced.append(fd))
    clock = FakeClock()
    sink = make_sink(tmp_path, clock=clock, fsync_interval_s=1.0)
    sink.pump()
    at_open = len(synced)
    sink.write(ImuSample(1.0, 1, 0, 0, 0))
    clock.now += 0.5
    sink.pump()
    assert len(synced) == at_open and sink.synced == 0
    clock.now += 0.5
    sink.pump()
    assert len(synced) == at_open + 1 and sink.synced == 1
    clock.now += 5.0
    sink.pump()  # nothing new: no pointless fsync
    assert len(synced) == at_open + 1


def test_full_queue_drops_counts_and_says_so_in_an_event(tmp_path):
    events = []

    def emit(event):  # as the daemon does: every event to every sink, this one included
        events.append(event)
        sink.write(event)

    sink = make_sink(tmp_path, emit=emit, queue_records=16)
    for i in range(20):
        sink.write(ImuSample(float(i), i, 0, 0, 0))
    assert sink.stats()["dropped_queue_full"] == 4 and sink.stats()["queued"] == 16
    sink.report()
    (event,) = events
    assert event.kind == "log-dropped" and event.data == {"dropped": 4, "total": 4}
    sink.report()
    assert len(events) == 1  # reported once
    sink.close_sync()
    back = read_segments(sink.paths)
    assert [r.t_mcu_ms for r in back if isinstance(r, ImuSample)] == list(range(16))
    assert [r.kind for r in back if isinstance(r, Event)] == ["log-dropped"]  # in the log once, though the queue was full


def test_without_emit_the_events_go_into_the_log_itself(tmp_path):
    sink = make_sink(tmp_path, queue_records=16)
    for i in range(17):
        sink.write(ImuSample(float(i), i, 0, 0, 0))
    sink.pump()
    sink.close_sync()
    (event,) = [r for r in read_segments(sink.paths) if isinstance(r, Event)]
    assert event.kind == "log-dropped" and event.data["dropped"] == 1


def test_a_record_that_cannot_be_encoded_is_counted_not_raised(tmp_path):
    sink = make_sink(tmp_path)
    sink.write(object())  # type: ignore[arg-type]
    loop = {}
    loop["self"] = loop
    sink.write(Event(1.0, "fault", "cyclic", loop))
    assert sink.stats()["encode_errors"] == 2
    sink.close_sync()


class FailingDisk:
    """Files whose writes fail with ENOSPC while ``full`` is set: a disk that filled up."""

    def __init__(self) -> None:
        self.full = False

    def open(self, path):
        real = open_new_file(path)
        disk = self

        class File:
            def write(self, data):
                if disk.full:
                    raise OSError(errno.ENOSPC, "No space left on device", str(path))
                return real.write(data)

            def __getattr__(self, name):
                return getattr(real, name)

        return File()


def test_a_full_disk_degrades_logging_and_recovers_while_control_goes_on(tmp_path):
    events, disk, clock = [], FailingDisk(), FakeClock()
    opts = MsgpackLogOptions(directory=str(tmp_path / "logs"), retry_s=5.0)
    sink = MsgpackLogSink(opts, clock=clock, emit=events.append, open_file=disk.open, threaded=False)
    sink.open({})
    ticks = 0
    for step in range(300):  # the control loop: one record a step, the disk pumped every 10
        clock.now += 0.1
        sink.write(ImuSample(clock.now, step, 0, 0, 0))
        ticks += 1
        disk.full = 100 <= step < 200
        if step % 10 == 9:
            sink.pump()
            sink.report()
    sink.close_sync()
    assert ticks == 300
    kinds = [e.kind for e in events]
    assert kinds == ["log-error", "log-recovered"]
    assert "No space left on device" in events[0].message
    stats = sink.stats()
    # Lost: what came while the disk was full, and at most one retry interval (50 steps) after.
    assert stats["degraded"] is None and 100 <= stats["lost_write_errors"] <= 160
    records = read_segments(sink.paths)
    back = [r.t_mcu_ms for r in records if isinstance(r, ImuSample)]
    resumed = back[100]
    assert back[:100] == list(range(100)) and back[100:] == list(range(resumed, 300)) and resumed <= 260
    assert stats["lost_write_errors"] == resumed - 100
    # The event about the full disk reached the log once the disk took writes again, before what followed.
    logged = [(r.kind, r.message) for r in records if isinstance(r, Event)]
    assert [k for k, _ in logged] == ["log-error", "log-recovered"] and "No space left" in logged[0][1]
    first_after = next(i for i, r in enumerate(records) if isinstance(r, Event))
    assert isinstance(records[first_after - 1], ImuSample) and records[first_after - 1].t_mcu_ms == 99
    assert stats["log_errors"] == 1 and stats["held_events"] == 0


def test_a_directory_that_cannot_be_created_refuses_the_run_at_open_in_one_line(tmp_path):
    """A run that could keep no log is not driven: the first file is made at open, before READY."""
    from trackd.errors import TrackdError

    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    events = []
    sink = MsgpackLogSink(MsgpackLogOptions(directory=str(blocker / "logs")), emit=events.append, threaded=False)
    with pytest.raises(TrackdError, match=r"cannot start the run's log in .*file/logs: .*\[log.options.msgpack\] directory") as caught:
        sink.open({})
    assert "\n" not in str(caught.value) and blocker.read_text() == "not a directory"


def test_a_full_disk_at_open_degrades_and_the_run_goes_on(tmp_path):
    events, disk = [], FailingDisk()
    disk.full = True
    sink = MsgpackLogSink(MsgpackLogOptions(directory=str(tmp_path / "logs")), emit=events.append,
                          open_file=disk.open, threaded=False)
    sink.open({})  # ENOSPC is the disk, not the config: retried, as it is later in a run
    sink.report()
    assert sink.stats()["degraded"] and [e.kind for e in events] == ["log-error"]
    sink.close_sync()


def test_threaded_sink_on_an_event_loop_never_fails_a_tick_with_the_disk_full(tmp_path):
    events, threads, disk = [], set(), FailingDisk()

    def emit(event):  # loop code: the sink must call it on the loop's thread only
        threads.add(threading.get_ident())
        events.append(event)

    opts = MsgpackLogOptions(directory=str(tmp_path / "logs"), fsync_interval_s=0.2, retry_s=0.05)
    sink = MsgpackLogSink(opts, emit=emit, open_file=disk.open, poll_s=0.01)

    async def control_loop():
        sink.open({})
        reporter = asyncio.create_task(sink.run())
        done = 0
        for step in range(400):
            disk.full = 100 <= step < 300
            sink.write(ImuSample(float(step), step, 0, 0, 0))
            done += 1
            await asyncio.sleep(0.001)
        reporter.cancel()
        await sink.close()
        return done

    assert asyncio.run(control_loop()) == 400
    assert threads == {threading.get_ident()}
    stats = sink.stats()
    assert stats["written"] + stats["lost_write_errors"] == stats["accepted"]
    assert stats["lost_write_errors"] > 0 and "log-error" in [e.kind for e in events]
    back = read_segments(sink.paths)
    numbers = [r.t_mcu_ms for r in back if isinstance(r, ImuSample)]
    assert numbers == sorted(set(numbers)) and len(back) == stats["written"]
    assert "log-error" in [r.kind for r in back if isinstance(r, Event)]


def test_segment_due():
    assert not segment_due(10, 0.0, 5.0, rotate_bytes=0, rotate_s=0)
    assert segment_due(100, 0.0, 0.0, rotate_bytes=100, rotate_s=0)
    assert segment_due(0, 0.0, 10.0, rotate_bytes=0, rotate_s=10.0)
    assert not segment_due(99, 0.0, 9.9, rotate_bytes=100, rotate_s=10.0)


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_a_real_enospc_from_dev_full_degrades_logging_and_control_goes_on(tmp_path):
    """/dev/full answers every write with ENOSPC, as a full filesystem does."""
    events = []
    opts = MsgpackLogOptions(directory=str(tmp_path / "logs"), retry_s=1.0)
    clock = FakeClock()
    sink = MsgpackLogSink(opts, clock=clock, emit=events.append, threaded=False,
                          open_file=lambda path: open("/dev/full", "wb", buffering=0))
    sink.open({})
    for step in range(50):
        clock.now += 0.1
        sink.write(ImuSample(clock.now, step, 0, 0, 0))
        if step % 5 == 4:
            sink.pump()
            sink.report()
    sink.close_sync()
    assert [e.kind for e in events] == ["log-error"] and "No space left" in events[0].message
    assert sink.stats()["lost_write_errors"] == 50 and sink.stats()["written"] == 0
