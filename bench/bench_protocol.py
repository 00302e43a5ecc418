"""MCU protocol benchmark: decoder throughput, and command → answer round trips over a pty.

    .venv/bin/python bench/bench_protocol.py [--frames 200000] [--trips 300] [--gaps 10]

Throughput is compared, in the same run, with the plain delimiter split that every framing
scheme needs (the floor) and with the link's own budget (115200 baud ≈ 11.5 kB/s). Round trips
run the real serial transport (pyserial-asyncio-fast) against the simulated MCU, beside a raw pty
echo on the same event loop as the baseline. Report medians and p99; the machine is noisy.

Gaps: the MCU goes quiet for 150–250 ms (it reads and sends nothing) while a 10 Hz "daemon"
drives; that daemon stops on a stale IMU sample (3 periods) and drives again at its first fresh
tick, so the figure is the link's share of the recovery: from the end of the gap to the MCU's
motors turning again.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import sys
import tempfile
import time
import tty
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from trackd.interfaces import LinkState  # noqa: E402
from trackd.mcu import wire as p  # noqa: E402
from trackd.sim.mcu.sim import SimulatedMcu  # noqa: E402
from trackd.sim.mcu.world import StationaryWorld  # noqa: E402
from trackd_plugins.serial_link import SerialLink, SerialOptions  # noqa: E402

LINK_BYTES_PER_S = 115200 / 10


def mixed_stream(n: int) -> bytes:
    # The MCU's real mix: 30 IMU : 20 sonar : 5 heartbeat per second.
    kinds = [p.ImuReport(0, -4512, 250, 1200)] * 6 + [p.SonarReport(0, 1234)] * 4 + [p.Heartbeat(0, 1, 0, 0)]
    encoder = p.FrameEncoder()
    return b"".join(encoder.encode(kinds[i % len(kinds)]) for i in range(n))


def best_of(fn, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_decoder(n_frames: int) -> None:
    data = mixed_stream(n_frames)
    chunks = [data[i : i + 256] for i in range(0, len(data), 256)]

    def messages() -> None:
        stream = p.MessageStream()
        for c in chunks:
            stream.feed(c)
        assert stream.all_counters()["frames"] == n_frames

    def frames_only() -> None:
        decoder = p.FrameDecoder()
        for c in chunks:
            decoder.feed(c)

    def split_floor() -> None:
        rest = b""
        for c in chunks:
            *_, rest = (rest + c).split(b"\x00")

    t_msg, t_frame, t_split = best_of(messages), best_of(frames_only), best_of(split_floor)
    mb = len(data) / 1e6
    print(f"decoder, {n_frames} frames ({mb:.1f} MB, 256-byte reads), best of 5:")
    print(f"  frames + messages : {n_frames / t_msg:12,.0f} frames/s  {mb / t_msg:6.2f} MB/s")
    print(f"  frames only       : {n_frames / t_frame:12,.0f} frames/s  {mb / t_frame:6.2f} MB/s")
    print(f"  split floor       : {n_frames / t_split:12,.0f} frames/s  {mb / t_split:6.2f} MB/s  "
          f"(decoder costs {t_msg / t_split:.0f}x the bare split)")
    print(f"  headroom over the 115200-baud link: {len(data) / t_msg / LINK_BYTES_PER_S:,.0f}x")


def percentiles(samples: list[float]) -> str:
    ms = sorted(s * 1000 for s in samples)
    p99 = ms[min(len(ms) - 1, int(round(0.99 * (len(ms) - 1))))]
    return f"median {statistics.median(ms):7.3f} ms   p99 {p99:7.3f} ms   (n={len(ms)})"


async def raw_pty_echo(trips: int) -> list[float]:
    """Baseline: one byte out and back through a pty on this event loop, no protocol."""
    loop = asyncio.get_running_loop()
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    os.set_blocking(slave, False)
    got = asyncio.Event()
    loop.add_reader(master, lambda: os.write(master, os.read(master, 64)))
    loop.add_reader(slave, lambda: (os.read(slave, 64), got.set()))
    out = []
    try:
        for _ in range(trips):
            got.clear()
            t0 = time.perf_counter()
            os.write(slave, b"x")
            await got.wait()
            out.append(time.perf_counter() - t0)
            await asyncio.sleep(0.002)
    finally:
        loop.remove_reader(master)
        loop.remove_reader(slave)
        os.close(master)
        os.close(slave)
    return out


class ArrivalSink:
    def __init__(self) -> None:
        self.imu = asyncio.Event()

    def on_imu(self, sample) -> None:
        self.imu.set()

    def on_sonar(self, sample) -> None:
        pass

    def on_link_state(self, state, reason) -> None:
        pass


async def link_round_trips(trips: int) -> tuple[list[float], list[float]]:
    directory = tempfile.mkdtemp(prefix="trackd-bench-")
    mcu = SimulatedMcu(StationaryWorld(), link_path=os.path.join(directory, "mcu"), step_s=0.001)
    link = SerialLink(SerialOptions(device=mcu.open()))
    sink = ArrivalSink()
    tasks = [asyncio.create_task(mcu.serve()), asyncio.create_task(link.run(sink))]
    safe_stop, to_sample = [], []
    try:
        while link.state is not LinkState.UP:
            await asyncio.sleep(0.01)
        for i in range(trips):
            t0 = time.perf_counter()
            assert await link.safe_stop(1.0)
            safe_stop.append(time.perf_counter() - t0)
            sink.imu.clear()
            t0 = time.perf_counter()
            link.send_motors(0.001 * (i % 2), 0.0)
            await sink.imu.wait()
            to_sample.append(time.perf_counter() - t0)
    finally:
        await link.close()
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        os.rmdir(directory) if not os.listdir(directory) else None
    return safe_stop, to_sample


async def bench_round_trips(trips: int) -> None:
    echo = await raw_pty_echo(trips)
    safe_stop, to_sample = await link_round_trips(trips)
    print(f"round trips over a pty, {trips} each (same event loop):")
    print(f"  raw pty echo (baseline)        : {percentiles(echo)}")
    print(f"  SafeStop → SafeStopAck         : {percentiles(safe_stop)}   "
          f"({statistics.median(safe_stop) / statistics.median(echo):.1f}x baseline)")
    print(f"  MotorCommand → next ImuReport  : {percentiles(to_sample)}   (bounded by the 33 ms IMU period)")


class GapSink(ArrivalSink):
    def __init__(self) -> None:
        super().__init__()
        self.last_imu = 0.0

    def on_imu(self, sample) -> None:
        self.last_imu = time.monotonic()


async def gap_recoveries(gaps: int, seed: int = 1) -> tuple[list[float], dict[str, int]]:
    import random

    rng = random.Random(seed)
    directory = tempfile.mkdtemp(prefix="trackd-bench-")
    world = StationaryWorld()
    driving_at: list[float] = []
    set_motors = world.set_motors

    def record(v_left: float, v_right: float) -> None:
        if v_left and not world.motors[0]:
            driving_at.append(time.monotonic())
        set_motors(v_left, v_right)

    world.set_motors = record  # type: ignore[method-assign]
    mcu = SimulatedMcu(world, link_path=os.path.join(directory, "mcu"), step_s=0.002)
    link = SerialLink(SerialOptions(device=mcu.open()))
    sink = GapSink()
    held = hasattr(link, "stop_now")

    async def daemon() -> None:
        stopped = False
        while True:
            await asyncio.sleep(0.1)
            fresh = link.state is LinkState.UP and time.monotonic() - sink.last_imu <= 0.1
            if not fresh and not stopped and held:
                link.stop_now()
            elif fresh and stopped and held:
                link.release_stop()
            stopped = not fresh
            link.send_motors(0.0 if stopped else 0.5, 0.0 if stopped else 0.5)

    tasks = [asyncio.create_task(mcu.serve()), asyncio.create_task(link.run(sink)), asyncio.create_task(daemon())]
    recoveries = []
    try:
        while not driving_at:
            await asyncio.sleep(0.01)
        for _ in range(gaps):
            await asyncio.sleep(1.5)
            length = rng.uniform(0.15, 0.25)
            mcu.stall(length)
            end = time.monotonic() + length
            driving_at.clear()
            while not driving_at and time.monotonic() < end + 10:
                await asyncio.sleep(0.005)
            if driving_at:
                recoveries.append(max(0.0, driving_at[0] - end))
        counters = dict(link.counters())
    finally:
        await link.close()
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    return recoveries, counters


def bench_gaps(gaps: int) -> None:
    recoveries, counters = asyncio.run(gap_recoveries(gaps))
    print(f"gaps of 150–250 ms over a pty, {gaps} of them, a 10 Hz driver that stops on a stale IMU:")
    print(f"  end of gap → motors turning    : {percentiles(recoveries)}   max {max(recoveries) * 1000:.0f} ms")
    print(f"  reconnects {counters.get('reconnects', 0)}, handshakes {counters.get('handshakes', 0)}, "
          f"silences {counters.get('silences', 0)}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200_000)
    parser.add_argument("--trips", type=int, default=300)
    parser.add_argument("--gaps", type=int, default=10, help="gaps to recover from (0: skip)")
    args = parser.parse_args()
    print(f"command: {sys.executable} bench/bench_protocol.py --frames {args.frames} --trips {args.trips} --gaps {args.gaps}")
    if args.frames:
        bench_decoder(args.frames)
    if args.trips:
        asyncio.run(bench_round_trips(args.trips))
    if args.gaps:
        bench_gaps(args.gaps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
