"""Frame log throughput and the time logging adds to a tick, beside raw msgpack in the same run.

    .venv/bin/python bench/bench_log.py            # defaults: 300k records, 3000 ticks
    .venv/bin/python bench/bench_log.py --records 1000000 --ticks 10000

Goals (issue 7): >= 300k records/s written with framing and CRC, <= 20 us per tick on the loop,
>= 500k records/s read. Issue 15: reading a file of frame markers (one every 16 bytes, each
claiming a long payload) in linear time, <= 1 s per 16 MB (``--resync-only``); issue 27: the same
for floods whose candidates begin like a record (a long message, a bin32 field; FLOODS), at
1/2/4/8/16 MB, printed in seconds per MB so that linearity shows. The machine is small and shared: compare the ratios to raw msgpack, which
run in the same process on the same records, and take the best of --repeat runs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path

import msgpack

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from trackd.log.format import RecordEncoder  # noqa: E402
from trackd.log.reader import LogReader  # noqa: E402
from trackd.log.sink import MsgpackLogOptions, MsgpackLogSink  # noqa: E402
from trackd.log.writer import LogWriter  # noqa: E402
from trackd.model.records import ImuSample, SonarSample, Tick  # noqa: E402


def one_tick(i: int) -> list:
    """What one 10 Hz policy tick logs: 3 IMU samples, 2 sonar samples and the tick."""
    t = 1000.0 + i * 0.1
    return [
        ImuSample(t, 1_000_000 + i * 100, 12.5 + i % 7, -3.25, 0.5),
        ImuSample(t + 0.033, 1_000_033 + i * 100, 12.6, -3.2, 0.55),
        ImuSample(t + 0.066, 1_000_066 + i * 100, 12.7, -3.1, 0.6),
        SonarSample(t + 0.01, 1_000_010 + i * 100, 123.5),
        SonarSample(t + 0.06, 1_000_060 + i * 100, 122.0),
        Tick(t + 0.09, i, "mobility", [1.25, -3.1, 0.6, 122.0], [0.024, 0.024, 0.024, 0.03], 5, 5, "policy", 2.75, []),
    ]


def make_records(n: int) -> list:
    records: list = []
    i = 0
    while len(records) < n:
        records += one_tick(i)
        i += 1
    return records[:n]


def best(repeat: int, fn) -> float:
    return min(fn() for _ in range(repeat))


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def timed_cpu(fn) -> float:
    start = time.process_time()
    fn()
    return time.process_time() - start


def bench_write(records: list, directory: Path, repeat: int) -> dict[str, float]:
    encoder = RecordEncoder()
    packer = msgpack.Packer()
    tuples = [(1, *r.to_dict().values()) for r in records]

    def raw_pack() -> None:
        pack = packer.pack
        for t in tuples:
            pack(t)

    def log_writer() -> None:
        path = directory / "w.tdlog"
        with LogWriter(path, {}, buffer_bytes=1 << 20) as writer:
            write = writer.write
            for r in records:
                write(r)
        path.unlink()

    def sink() -> None:
        opts = MsgpackLogOptions(directory=str(directory / "sink"), queue_records=len(records) + 10)
        s = MsgpackLogSink(opts)
        s.open({})
        write = s.write
        for r in records:
            write(r)
        s.close_sync()
        assert s.written == len(records), s.stats()
        for p in s.paths:
            p.unlink()

    n = len(records)
    return {
        "raw msgpack pack (reused Packer)": n / best(repeat, lambda: timed(raw_pack)),
        "encode only (RecordEncoder)": n / best(repeat, lambda: timed(lambda: [encoder.encode(r) for r in records])),
        "LogWriter: encode+frame+CRC+write+fsync": n / best(repeat, lambda: timed(log_writer)),
        "sink: write() + writer thread, to close": n / best(repeat, lambda: timed(sink)),
    }


def bench_read(records: list, directory: Path, repeat: int) -> dict[str, float]:
    path = directory / "r.tdlog"
    with LogWriter(path, {}, buffer_bytes=1 << 20) as writer:
        for r in records:
            writer.write(r)
    encoder = RecordEncoder()
    payloads = [encoder.encode(r) for r in records]

    def raw_unpack() -> None:
        unpackb = msgpack.unpackb
        for p in payloads:
            unpackb(p)

    def read() -> None:
        count = sum(1 for _ in LogReader(path))
        assert count == len(records)

    n = len(records)
    result = {
        "raw msgpack unpackb": n / best(repeat, lambda: timed(raw_unpack)),
        "LogReader: check CRC+unpack+build records": n / best(repeat, lambda: timed(read)),
    }
    result["bytes per record"] = path.stat().st_size / n
    return result


def _tick_times(batches: list, tuples: list, sink_tick, raw_tick) -> tuple[list[float], list[float]]:
    """Both loops interleaved tick by tick, so that the machine's noise falls on both alike."""
    clock = time.perf_counter
    logged: list[float] = []
    raw: list[float] = []
    for i, (batch, values) in enumerate(zip(batches, tuples)):
        for fn, arg, out in ((sink_tick, batch, logged), (raw_tick, values, raw))[:: 1 if i % 2 else -1]:
            start = clock()
            fn(arg)
            out.append(clock() - start)
            time.sleep(0.0005)  # let the writer thread run between ticks, as it does between real ones
    return sorted(logged), sorted(raw)


def _percentiles(per_tick: list[float]) -> dict[str, float]:
    return {
        "median us": statistics.median(per_tick) * 1e6,
        "p99 us": per_tick[int(0.99 * (len(per_tick) - 1))] * 1e6,
        "max us": per_tick[-1] * 1e6,
    }


def bench_tick(ticks: int, directory: Path) -> dict[str, dict[str, float]]:
    """Time of the write() calls of one tick's records, with the writer thread busy alongside,
    beside the same loop packing the same records with raw msgpack and no thread at all."""
    packer = msgpack.Packer()

    def raw_tick(batch: list) -> None:
        pack = packer.pack
        for values in batch:
            pack(values)

    opts = MsgpackLogOptions(directory=str(directory / "tick"), fsync_interval_s=0.05)
    sink = MsgpackLogSink(opts, poll_s=0.005)
    sink.open({})

    def sink_tick(batch: list) -> None:
        write = sink.write
        for r in batch:
            write(r)

    batches = [one_tick(i) for i in range(ticks)]
    tuples = [[(1, *r.to_dict().values()) for r in batch] for batch in batches]
    logged_times, raw_times = _tick_times(batches, tuples, sink_tick, raw_tick)
    raw, logged = _percentiles(raw_times), _percentiles(logged_times)
    sink.close_sync()
    logged["dropped"] = float(sink.dropped)
    # Warm: the same ticks back to back (caches hot, no sleeps), mean per tick.
    warm_sink = MsgpackLogSink(MsgpackLogOptions(directory=str(directory / "warm"), queue_records=10 * len(batches) * 6 + 10),
                               threaded=False)
    warm_sink.open({})
    warm = {
        "raw msgpack.pack, warm loop (mean)": timed(lambda: [raw_tick(v) for v in tuples]) / len(tuples) * 1e6,
        "sink.write, warm loop (mean)": timed(lambda: [sink_tick_on(warm_sink, b) for b in batches]) / len(batches) * 1e6,
    }
    warm_sink.close_sync()
    return {"raw msgpack.pack of the same values (baseline)": raw, "sink.write, writer thread running": logged,
            "warm": warm}


def sink_tick_on(sink: MsgpackLogSink, batch: list) -> None:
    write = sink.write
    for r in batch:
        write(r)


#: The floods ``log verify`` must read in linear time: a frame marker every 16 (or 32) bytes, each
#: candidate's payload starting as named. "to the end": each claims a payload running to near the
#: end of the file (so every length check passes); "short": each claims 4 bytes (so none spans a
#: marker, and each is decoded).
FLOODS = {
    "payloads of zeros, to the end": (lambda n: bytes(4), False),
    "starting like a sonar record, to the end": (lambda n: b"\x94\x02\xcb\x00", False),
    "an event whose message runs to the end": (
        lambda n: b"\x95\x04\xcb" + bytes(8) + b"\xa4mark\xdb" + struct.pack(">I", max(0, n - 20)), False),
    "a sonar record whose time is bin32 to the end": (lambda n: b"\x94\x02\xc6" + struct.pack(">I", max(0, n - 7)), False),
    "starting like a sonar record, short": (lambda n: b"\x94\x02\xcb\x00", True),
}


def marker_flood(size: int, plausible: bool = False, head=None, short: bool = False) -> bytes:
    """A log whose bytes after the preamble are a frame marker every 16 bytes, each claiming a
    payload that runs to near the end of the file (so every length check passes) and none valid.
    ``plausible``: each claimed payload also starts like a sonar record (array of 4, code 2).
    ``head(n)``: the first bytes of a payload claiming n bytes; ``short``: each claims 4 bytes."""
    from trackd.log.format import MARKER, preamble

    if head is None:
        head = (lambda n: b"\x94\x02\xcb\x00") if plausible else (lambda n: bytes(4))
    body = bytearray()
    while len(body) < size:
        length = 4 if short else max(0, size - len(body) - 12)
        unit = MARKER + struct.pack("<II", 0, length) + head(length)
        body += unit + bytes(-len(unit) % 16)  # a marker every 16 bytes, or every 32 for a longer head
    return preamble() + bytes(body[:size])


def naive_scan(data: bytes) -> int:
    """The resynchronisation as it was: every candidate's CRC over its claimed length, first."""
    import zlib

    from trackd.log.format import MARKER, PREAMBLE_SIZE

    pos, end, frames = PREAMBLE_SIZE, len(data), 0
    while pos < end:
        if data.startswith(MARKER, pos) and pos + 12 <= end:
            crc, n = struct.unpack_from("<II", data, pos + 4)
            stop = pos + 12 + n
            if stop <= end and zlib.crc32(data[pos + 8 : stop]) == crc:
                frames += 1
                pos = stop
                continue
        nxt = data.find(MARKER, pos + 1)
        pos = end if nxt < 0 else nxt
    return frames


def bench_resync(naive_up_to: int, sizes_mb: list[int]) -> None:
    """Seconds per MB of `log verify`'s reading on marker floods of growing size: linear when the
    ratio of the largest to the smallest stays near 1."""
    sizes = [mb << 20 for mb in sizes_mb]
    print("\nresync: a marker every 16 bytes (LogReader, CPU seconds, best of 3 up to 4 MB); linear when s/MB stays flat")
    worst = 0.0
    for label, (head, short) in FLOODS.items():
        per_mb = {}
        for size in sizes:
            data = marker_flood(size, head=head, short=short)
            repeat = 3 if size <= 4 << 20 else 2
            # CPU seconds of this process: on a shared machine wall time measures the neighbours too.
            seconds = best(repeat, lambda: timed_cpu(lambda: LogReader("flood.tdlog", data=data).read_all()))
            per_mb[size] = seconds / (size / 2**20)
            naive = ""
            if size <= naive_up_to:
                before = best(1, lambda: timed(lambda: naive_scan(data)))
                naive = f"   CRC first (as in issue 15): {before / (size / 2**20):8.3f} s/MB ({before:.2f} s)"
            print(f"  {label:<46} {size >> 20:3d} MB  {per_mb[size]:8.4f} s/MB ({seconds * 1e3:8.1f} ms){naive}")
        largest = per_mb[sizes[-1]] * 16
        worst = max(worst, largest)
        print(f"  {label:<46} ratio {sizes_mb[-1]} MB / {sizes_mb[0]} MB: {per_mb[sizes[-1]] / per_mb[sizes[0]]:.2f}; "
              f"16 MB in {largest:.2f} s (goal <= 1 s)")
    print(f"  worst flood: 16 MB in {worst:.2f} s: goal {'met' if worst <= 1.0 else 'MISSED'}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--records", type=int, default=300_000)
    parser.add_argument("--ticks", type=int, default=3000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--resync-only", action="store_true", help="only the resynchronisation case")
    parser.add_argument("--resync-sizes", default="1,2,4,8,16", metavar="MB,...",
                        help="flood sizes in MB (default 1,2,4,8,16)")
    parser.add_argument("--naive-up-to", type=int, default=0, metavar="BYTES",
                        help="time the former CRC-first resync on floods up to this size (quadratic: 1 MB takes ~10 s)")
    args = parser.parse_args()
    print(f"# {' '.join([Path(sys.executable).name, *sys.argv])}  (python {sys.version.split()[0]}, "
          f"msgpack {'.'.join(map(str, msgpack.version))}, {os.cpu_count()} CPUs)")
    bench_resync(args.naive_up_to, [int(mb) for mb in args.resync_sizes.split(",")])
    if args.resync_only:
        return 0
    records = make_records(args.records)
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        write = bench_write(records, directory, args.repeat)
        read = bench_read(records, directory, args.repeat)
        tick = bench_tick(args.ticks, directory)
    raw_w = write["raw msgpack pack (reused Packer)"]
    print(f"\nwrite, {args.records} records (mix of one tick: 3 imu, 2 sonar, 1 tick), best of {args.repeat}")
    for name, rate in write.items():
        print(f"  {name:<45} {rate / 1e3:8.0f} k records/s   {rate / raw_w:5.2f} x raw")
    raw_r = read["raw msgpack unpackb"]
    print(f"\nread, best of {args.repeat}  ({read.pop('bytes per record'):.1f} bytes per record on disk)")
    for name, rate in read.items():
        print(f"  {name:<45} {rate / 1e3:8.0f} k records/s   {rate / raw_r:5.2f} x raw")
    print(f"\non the loop, per tick of 6 records, {args.ticks} ticks, 0.5 ms sleep between ticks")
    warm = tick.pop("warm")
    for name, row in tick.items():
        print(f"  {name:<45} median {row['median us']:6.1f} us   p99 {row['p99 us']:6.1f} us   max {row['max us']:7.1f} us")
    for name, mean in warm.items():
        print(f"  {name:<45} {mean:6.1f} us")
    logged = tick["sink.write, writer thread running"]
    print(f"  dropped by the sink: {int(logged['dropped'])}")
    goals = [
        ("write >= 300k records/s (LogWriter)", write["LogWriter: encode+frame+CRC+write+fsync"] >= 300e3),
        ("write >= 300k records/s (sink)", write["sink: write() + writer thread, to close"] >= 300e3),
        ("read >= 500k records/s", read["LogReader: check CRC+unpack+build records"] >= 500e3),
        ("on-loop median <= 20 us per tick", logged["median us"] <= 20.0),
        ("on-loop p99 <= 20 us per tick", logged["p99 us"] <= 20.0),
    ]
    print("\ngoals: " + "; ".join(f"{name}: {'met' if ok else 'MISSED'}" for name, ok in goals))
    return 0


if __name__ == "__main__":
    sys.exit(main())
