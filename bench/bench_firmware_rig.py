"""The emulation rig: its speed, the SafeStop round trip through its pty, the 10^5-frame fuzz, and
the MPU-6050 build's yaw drift standing still.

    .venv/bin/python bench/bench_firmware_rig.py                   # all four (several minutes)
    .venv/bin/python bench/bench_firmware_rig.py --fuzz-frames 0   # speed and round trip only
    .venv/bin/python bench/bench_firmware_rig.py --round-trips 500
    .venv/bin/python bench/bench_firmware_rig.py --drift-only --drift-minutes 10 --drift-seeds 3

1. Speed at ``--speed max``: emulated seconds per wall second, for the rig alone (the firmware
   in a session, driven by a MotorCommand every 50 ms) and with the simulator's world stepped
   every 1 ms (the daemon's setting) and every 5 ms. 1.0 is what ``--speed real`` needs.
2. SafeStop -> SafeStopAck through the pty, the host's way (write the frame, read until the
   ack), p50/p99 over N; ``trackd sim-mcu --firmware`` (real time) against the baseline in the
   same process, the Python simulated MCU (``trackd sim-mcu``).
3. The UART fuzz of tests/firmware/test_rig_fuzz.py at 10^5 frames, in session and out of it.
4. Yaw drift of a still robot (the MPU-6050 build, firmware/build/trackd-fw.elf): ``--drift-minutes``
   of emulated time from power-up for each of ``--drift-seeds`` emulated parts (their own gyro
   offset, noise and bias wander: trackd/sim/mcu/rig_mpu.py), beside the baseline of an ideal part
   (no offset, no noise) in the same run, which shows what the filter itself adds.

Needs the firmware (``make -C firmware``) and the rig (``make -C firmware/rig``).
"""

from __future__ import annotations

import argparse
import os
import select
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from trackd.mcu import wire as p  # noqa: E402
from trackd.sim.mcu.rig_fuzz import run_fuzz  # noqa: E402
from trackd.sim.mcu.rig_mpu import MpuNoise  # noqa: E402
from trackd.sim.mcu.rig_world import FirmwareRig, still_yaw  # noqa: E402
from trackd.sim.mcu.world import StationaryWorld, make_world  # noqa: E402

ELF = ROOT / "firmware" / "build" / "trackd-fw.elf"


def speed(step_us: int, world: str, seconds: float) -> float:
    w = make_world("random:90001", 90001) if world == "sim" else StationaryWorld()
    enc = p.FrameEncoder()
    with FirmwareRig(w, str(ELF), step_us=step_us) as fr:
        fr.run_for(0.05, enc.encode(p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)))
        start_emu, start = fr.time_s, time.perf_counter()
        while fr.time_s - start_emu < seconds:
            fr.run_for(0.05, enc.encode(p.MotorCommand(400, 400)))
        return (fr.time_s - start_emu) / (time.perf_counter() - start)


def rig_alone(seconds: float) -> float:
    enc = p.FrameEncoder()
    with FirmwareRig(StationaryWorld(), str(ELF), step_us=1000) as fr:
        fr.run_for(0.05, enc.encode(p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)))
        rig = fr.rig
        cycles = 0
        start = time.perf_counter()
        first = rig.step(1000)[0].cycle
        while True:
            pins, _ = rig.step(50_000, uart=enc.encode(p.MotorCommand(400, 400)))
            cycles = pins.cycle - first
            if cycles >= seconds * 16e6:
                break
        return cycles / 16e6 / (time.perf_counter() - start)


def round_trips(argv: list[str], n: int) -> list[float]:
    """Start ``trackd sim-mcu ARGV`` on a fresh link; SafeStop -> SafeStopAck n times (seconds)."""
    with tempfile.TemporaryDirectory() as tmp:
        link = os.path.join(tmp, "mcu")
        proc = subprocess.Popen([sys.executable, "-m", "trackd", "sim-mcu", "--course", "stationary",
                                 "--link", link, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            for _ in range(200):
                if os.path.exists(link):
                    break
                time.sleep(0.05)
            fd = os.open(link, os.O_RDWR | os.O_NOCTTY)
            import tty

            tty.setraw(fd)
            enc = p.FrameEncoder()
            stream = p.MessageStream(to_mcu=False)

            def wait_for(kind: type, token: int | None = None, limit: float = 2.0) -> None:
                end = time.perf_counter() + limit
                while time.perf_counter() < end:
                    ready, _, _ = select.select([fd], [], [], 0.05)
                    if ready:
                        for _, m in stream.feed(os.read(fd, 4096)):
                            if isinstance(m, kind) and (token is None or m.token == token):
                                return
                raise RuntimeError(f"no {kind.__name__} within {limit} s")

            time.sleep(0.3)  # boot
            os.write(fd, enc.encode(p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)))
            wait_for(p.HelloAck)
            times = []
            for i in range(n):
                token = i & 0xFF
                t0 = time.perf_counter()
                os.write(fd, enc.encode(p.SafeStop(token)))
                wait_for(p.SafeStopAck, token)
                times.append(time.perf_counter() - t0)
                os.write(fd, enc.encode(p.HostHeartbeat(i)))  # keeps the session open
                time.sleep(0.02)
            os.close(fd)
            return times
        finally:
            proc.terminate()
            proc.wait(timeout=10)


def percentile(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def fuzz(frames: int, sessions: bool) -> None:
    enc = p.FrameEncoder()
    with FirmwareRig(StationaryWorld(), str(ELF), step_us=2000) as fr:
        fr.run_for(0.05)
        if sessions:
            fr.run_for(0.05, enc.encode(p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)))
        start = time.perf_counter()
        result = run_fuzz(fr, frames, seed=7 if sessions else 8, hellos=sessions)
        wall = time.perf_counter() - start
        fr.run_for(1.1)
        ack = []
        stream = p.MessageStream(to_mcu=False)
        out = fr.run_for(0.1, enc.encode(p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)))
        ack = [m for _, m in stream.feed(out) if isinstance(m, p.HelloAck)]
        print(f"fuzz {'in' if sessions else 'out of'} session: {result.frames} frames, {result.bytes} bytes, "
              f"{result.emulated_s:.1f} s emulated in {wall:.1f} s")
        print(f"  firmware counted {result.counted} frames: {result.got}")
        print(f"  spec differs: {result.mismatches() or 'nowhere'}; misfiled {result.misfiled()}")
        print(f"  resets {result.resets} (watchdog {result.wdt_resets}, jumps to 0 {result.soft_resets}), "
              f"USART overruns in the rig {result.uart_dropped}; fresh handshake after: "
              f"{'accepted' if ack and ack[0].result == p.HELLO_ACCEPTED else 'FAILED'}")
        print(f"  stack high-water mark: {fr.stack_high_water()} bytes (deepest SP: {0x900 - fr.pins.sp_min} bytes)")


def drift(minutes: float, seeds: int) -> None:
    seconds = 60 * minutes
    print(f"yaw drift of a still robot, MPU-6050 build, {minutes:g} min emulated from power-up "
          "(yaw at the first report after the 1 s calibration, then at the end; hundredths of a degree):")
    for name, seed, noise in [("ideal part (baseline)", 0, MpuNoise.none())] + [
            (f"emulated part, seed {s}", s, None) for s in range(seeds)]:
        start = time.perf_counter()
        yaw = still_yaw(str(ELF), seconds, seed=seed, noise=noise)
        wall = time.perf_counter() - start
        after = [y for t, y in yaw if t >= 1.1]
        if not after:
            print(f"  {name:26s} no ImuReport after calibration: FAILED")
            continue
        worst = max(abs(y - after[0]) for y in after)
        print(f"  {name:26s} drift {after[-1] - after[0]:+6d}  worst {worst:5d}  "
              f"({len(yaw)} reports, {seconds / wall:.1f}x real time)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="emulated seconds per speed measurement")
    parser.add_argument("--round-trips", type=int, default=200)
    parser.add_argument("--fuzz-frames", type=int, default=100_000)
    parser.add_argument("--drift-minutes", type=float, default=10.0, help="emulated minutes of the drift run (0: none)")
    parser.add_argument("--drift-seeds", type=int, default=3, help="emulated MPU-6050 parts in the drift run")
    parser.add_argument("--drift-only", action="store_true", help="only the drift run")
    args = parser.parse_args()
    if not ELF.exists():
        print(f"{ELF}: missing; build it with: make -C firmware", file=sys.stderr)
        return 2
    if args.drift_only:
        drift(args.drift_minutes, args.drift_seeds)
        return 0

    print(f"rig speed at --speed max (emulated s / wall s; 1.0 is real time), {args.seconds:g} s emulated each:")
    print(f"  rig alone, 50 ms steps:          {rig_alone(args.seconds):6.2f}")
    print(f"  with the world, 1 ms steps:      {speed(1000, 'sim', args.seconds):6.2f}")
    print(f"  with the world, 5 ms steps:      {speed(5000, 'sim', args.seconds):6.2f}")

    fw = round_trips(["--firmware", str(ELF), "--speed", "real"], args.round_trips)
    py = round_trips([], args.round_trips)
    print(f"SafeStop -> SafeStopAck through the pty, {args.round_trips} round trips (ms):")
    for name, t in (("firmware in the rig", fw), ("Python simulated MCU", py)):
        print(f"  {name:22s} p50 {1000 * statistics.median(t):6.2f}  p99 {1000 * percentile(t, 0.99):6.2f}  "
              f"max {1000 * max(t):6.2f}")
    print(f"  ratio firmware / Python: p50 {statistics.median(fw) / statistics.median(py):.2f}")

    if args.fuzz_frames:
        fuzz(args.fuzz_frames, sessions=False)
        fuzz(args.fuzz_frames, sessions=True)
    if args.drift_minutes:
        drift(args.drift_minutes, args.drift_seeds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
