"""A writer killed with SIGKILL at random moments: everything before its last fsync reads back.

Each child writes numbered records and, after each fsync, tells the parent through a pipe how
many records were durable then; the parent kills it after a random delay and reads the log.
Half the moments use the synchronous LogWriter, half the sink with its writer thread.
"""

import os
import random
import signal
import struct
import sys
import time

import pytest

from trackd.log.reader import HEADER_LOST, TORN_PREAMBLE, TORN_TAIL, LogReader
from trackd.log.sink import MsgpackLogOptions, MsgpackLogSink
from trackd.log.writer import LogWriter
from trackd.model.records import ImuSample

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")

MOMENTS = 100
COUNT = struct.Struct("<Q")


def record(i):
    return ImuSample(t=i * 0.01, t_mcu_ms=i, yaw_deg=float(i), pitch_deg=0.5, roll_deg=-0.5)


def child_log_writer(directory, report_fd):
    writer = LogWriter(directory / "run.tdlog", {"child": "writer"}, buffer_bytes=512)
    i = 0
    while True:
        writer.write(record(i))
        i += 1
        if i % 37 == 0:
            writer.flush()
            os.write(report_fd, COUNT.pack(writer.records_synced))


def child_sink(directory, report_fd):
    options = MsgpackLogOptions(directory=str(directory), fsync_interval_s=0.002)
    sink = MsgpackLogSink(options, poll_s=0.001)
    sink.open({"child": "sink"})
    i, reported = 0, 0
    while True:
        for _ in range(20):
            sink.write(record(i))
            i += 1
        if sink.synced != reported:
            reported = sink.synced
            os.write(report_fd, COUNT.pack(reported))
        time.sleep(0.0005)


def run_and_kill(directory, target, delay_s):
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child never returns into pytest
        try:
            os.close(read_fd)
            target(directory, write_fd)
        finally:
            os._exit(0)
    os.close(write_fd)
    time.sleep(delay_s)
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    reports = b""
    while chunk := os.read(read_fd, 65536):
        reports += chunk
    os.close(read_fd)
    whole = len(reports) // COUNT.size * COUNT.size
    counts = [COUNT.unpack_from(reports, k)[0] for k in range(0, whole, COUNT.size)]
    return max(counts, default=0)


@pytest.mark.parametrize("target", [child_log_writer, child_sink], ids=["LogWriter", "sink"])
def test_records_before_the_last_fsync_survive_sigkill(tmp_path, target):
    rng = random.Random(f"sigkill-{target.__name__}")
    survived_something = 0
    for moment in range(MOMENTS // 2):
        directory = tmp_path / f"m{moment}"
        directory.mkdir()
        durable = run_and_kill(directory, target, rng.uniform(0.0, 0.03))
        files = sorted(directory.iterdir())
        if not files:  # killed before the file was created
            assert durable == 0
            continue
        (path,) = files
        reader = LogReader(path)
        back = reader.read_all()
        assert [r.t_mcu_ms for r in back] == list(range(len(back))), f"moment {moment}: records out of order"
        assert len(back) >= durable, f"moment {moment}: {durable} records were fsynced, {len(back)} read back"
        # A kill costs at most the frame being written: one torn range at the very end.
        assert all(s.reason in (TORN_TAIL, TORN_PREAMBLE, HEADER_LOST) and s.end == reader.size for s in reader.skipped)
        survived_something += durable > 0
    print(f"{target.__name__}: {survived_something} of {MOMENTS // 2} kills had fsynced records", file=sys.stderr)
    assert survived_something > 0
