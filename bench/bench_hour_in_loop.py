"""An hour in the loop: the learned controllers, course after course, through the firmware.

    .venv/bin/python bench/bench_hour_in_loop.py --minutes 60          # the hour (about 10 min here)
    .venv/bin/python bench/bench_hour_in_loop.py --minutes 5           # a short run
    .venv/bin/python bench/bench_hour_in_loop.py --imu mpu6050         # the MPU-6050 build
    .venv/bin/python bench/bench_hour_in_loop.py --profile 1           # cProfile of the first course

The daemon (``trackd run``'s code: etc/trackd-firmware-learned.toml's controllers, mission and
watchdog) drives random courses ``random:SEED`` for SEED = ``--seed``, ``--seed`` + 1, ... through
the real firmware on the emulated ATmega328P (firmware/rig, ``--speed max``), over the Bluetooth
SPP link model (10–60 ms latency, a 150–250 ms gap every 30 s on average, trackd/sim/mcu/radio.py),
until ``--minutes`` of robot (emulated) time have been driven. Each course is a power-up of the
firmware and a fresh daemon. The daemon runs on the firmware's clock
(trackd/sim/mcu/rig_clock.py; docs/firmware.md, "The time base").

It prints, per course and in total: deliveries, spurious safe stops (every safe stop after READY:
nothing is wrong with the robot or the link, so each is spurious) against docs/protocol.md's
figure for the link settings, link reopens, rig resets, UART bytes lost, the firmware's stack
high-water mark, and emulated seconds per wall second. The machine is shared, so the speed is
also given as a ratio against a baseline measured in the same process before and after the run:
the rig alone (the firmware in a session, 50 ms steps, no world, no daemon: what simavr itself
does on this machine now).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from trackd.logsetup import configure_logging  # noqa: E402
from trackd.mcu import wire as p  # noqa: E402
from trackd.sim.mcu.radio import RadioSettings  # noqa: E402
from trackd.sim.mcu.rig_daemon import CourseRun, bench_config, drive_course, temp_dir  # noqa: E402
from trackd.sim.mcu.rig_world import FirmwareRig  # noqa: E402
from trackd.sim.mcu.world import StationaryWorld  # noqa: E402
from trackd.sim.sensors import ImuSettings  # noqa: E402

CONFIG = ROOT / "etc" / "trackd-firmware-learned.toml"
ELF = {"bno055": ROOT / "firmware" / "build" / "bno055" / "trackd-fw.elf",
       "mpu6050": ROOT / "firmware" / "build" / "trackd-fw.elf"}
#: Seeds of the hour's courses start here (used by no other bench or demo set).
FIRST_SEED = 260001
#: docs/protocol.md, "Safety against availability": spurious safe stops per 10 minutes on the
#: simulated SPP link, by staleness limit in IMU periods.
DOC_STOPS_PER_10MIN = {3.0: 26.0, 9.0: 1.0}


def rig_alone(elf: Path, seconds: float) -> float:
    """Emulated seconds per wall second of the rig by itself (bench_firmware_rig's baseline)."""
    enc = p.FrameEncoder()
    with FirmwareRig(StationaryWorld(), str(elf), step_us=1000) as fr:
        fr.run_for(0.05, enc.encode(p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)))
        start, first = time.perf_counter(), fr.rig.step(1000)[0].cycle
        while True:
            pins, _ = fr.rig.step(50_000, uart=enc.encode(p.MotorCommand(400, 400)))
            if pins.cycle - first >= seconds * 16e6:
                return (pins.cycle - first) / 16e6 / (time.perf_counter() - start)


def course_line(seed: int, r: CourseRun) -> str:
    outcome = r.outcome or f"none ({r.reason})"
    return (f"  random:{seed}  {outcome:<10s} {r.emulated_s:6.1f} s emulated in {r.wall_s:5.1f} s "
            f"({r.emulated_s / r.wall_s:4.1f}x)  safe stops {len(r.safe_stops):2d}  gaps {r.radio.get('gaps', 0):2d}  "
            f"reopens {r.reopens}  resets {r.resets}  uart lost {r.uart_lost}  stack {r.stack_high_water} B"
            + ("" if r.final_stop_acked else "  FINAL SAFESTOP NOT ACKNOWLEDGED")
            + (f"  CRASHED {r.crashed_tasks}" if r.crashed_tasks else ""))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="robot (emulated) minutes to drive (default 60)")
    parser.add_argument("--seed", type=int, default=FIRST_SEED, help=f"first course seed (default {FIRST_SEED})")
    parser.add_argument("--imu", choices=sorted(ELF), default="bno055",
                        help="firmware build (default bno055: the robot of etc/trackd-firmware-learned.toml)")
    parser.add_argument("--radio", choices=("spp", "direct"), default="spp", help="the link (default spp)")
    parser.add_argument("--stale-periods", type=float, default=None,
                        help="both staleness limits in IMU periods (default: the config's, 3)")
    parser.add_argument("--step-max-us", type=int, default=2000,
                        help="longest rig step between exchanges with the world (default 2000)")
    parser.add_argument("--baseline-seconds", type=float, default=5.0,
                        help="emulated seconds of each rig-alone baseline (default 5)")
    parser.add_argument("--profile", type=int, default=0, metavar="N", help="cProfile the first N courses, print the top")
    parser.add_argument("--verbose", action="store_true", help="print each safe stop")
    args = parser.parse_args()
    elf = ELF[args.imu]
    # The BNO055 build reads the world's IMU into its registers: a BNO055's compass heading. The
    # MPU-6050 build integrates the rig's own gyro (trackd/sim/mcu/rig_mpu.py).
    imu = ImuSettings(kind="bno055") if args.imu == "bno055" else None
    if not elf.exists():
        print(f"{elf}: missing; build it with: make -C firmware{' IMU=bno055' if args.imu == 'bno055' else ''}",
              file=sys.stderr)
        return 2
    if args.minutes <= 0:
        parser.error("--minutes must be positive")
    print(f"command: {sys.executable} bench/bench_hour_in_loop.py --minutes {args.minutes:g} --seed {args.seed} "
          f"--imu {args.imu} --radio {args.radio} --step-max-us {args.step_max_us}"
          + (f" --stale-periods {args.stale_periods:g}" if args.stale_periods else ""))
    configure_logging("error")  # the daemon's safe-stop warnings are counted, not printed
    before = rig_alone(elf, args.baseline_seconds)
    print(f"baseline, rig alone: {before:.2f}x real time")
    runs: list[tuple[int, CourseRun]] = []
    wall0 = time.perf_counter()
    with temp_dir() as directory:
        config = bench_config(CONFIG, Path(directory), stale_periods=args.stale_periods)
        text = config.read_text().replace('log_level = "warning"', 'log_level = "error"')
        config.write_text(text)
        seed = args.seed
        while sum(r.emulated_s for _, r in runs) < args.minutes * 60:
            radio = RadioSettings(kind=args.radio, seed=seed)
            profiler = cProfile.Profile() if len(runs) < args.profile else None
            if profiler is not None:
                profiler.enable()
            run = drive_course(config, str(elf), f"random:{seed}", seed, radio=radio, step_max_us=args.step_max_us,
                               mpu_seed=seed, imu=imu)
            if profiler is not None:
                profiler.disable()
                pstats.Stats(profiler).sort_stats("tottime").print_stats(12)
            runs.append((seed, run))
            print(course_line(seed, run), flush=True)
            if args.verbose:
                for t, why in run.safe_stops:
                    print(f"      {t:7.2f} s  {why}")
            seed += 1
    wall = time.perf_counter() - wall0
    after = rig_alone(elf, args.baseline_seconds)
    report(runs, wall, statistics.mean([before, after]), before, after, args)
    return 0


def report(runs: list[tuple[int, CourseRun]], wall: float, baseline: float, before: float, after: float,
           args: argparse.Namespace) -> None:
    rs = [r for _, r in runs]
    emulated = sum(r.emulated_s for r in rs)
    stops = sum(len(r.safe_stops) for r in rs)
    gaps = sum(r.radio.get("gaps", 0) for r in rs)
    per10 = stops / emulated * 600
    stale = args.stale_periods or 3.0
    doc = DOC_STOPS_PER_10MIN.get(stale) if args.radio == "spp" else None
    reopens, resets = sum(r.reopens for r in rs), sum(r.resets for r in rs)
    lost, stack = sum(r.uart_lost for r in rs), max(r.stack_high_water for r in rs)
    delivered = sum(r.delivered for r in rs)
    speed = emulated / wall
    rig_s, world_s = sum(r.rig_wall_s for r in rs), sum(r.world_wall_s for r in rs)
    infer_s = sum(r.inference_wall_s for r in rs)
    daemon_s = wall - rig_s - world_s
    print(f"the hour in the loop, {args.imu} build, {args.radio} link, seeds {runs[0][0]}..{runs[-1][0]}:")
    print(f"  robot time        {emulated / 60:.1f} min emulated in {wall / 60:.1f} min wall = {speed:.2f}x real time")
    print(f"  baseline          rig alone {before:.2f}x before, {after:.2f}x after; the run at "
          f"{speed / baseline:.2f} of the rig alone")
    print(f"  wall time         rig exchanges (simavr, socket) {rig_s / wall:.0%}, Python world and bridge "
          f"{world_s / wall:.0%}, daemon and start-up {daemon_s / wall:.0%} (inference {infer_s / wall:.0%}); "
          f"{sum(r.rig_calls for r in rs) / emulated:.0f} exchanges per emulated second")
    print(f"  deliveries        {delivered} of {len(rs)} courses")
    limit = f"docs/protocol.md: {doc:g} per 10 min at {stale:g} periods" if doc is not None else "no documented figure"
    print(f"  spurious stops    {stops} = {per10:.1f} per 10 min ({limit}); radio gaps {gaps} "
          f"({stops / gaps if gaps else 0:.2f} stops per gap)")
    print(f"  link reopens      {reopens}")
    print(f"  rig resets        {resets} (watchdog {sum(r.wdt_resets for r in rs)})")
    print(f"  UART bytes lost   {lost}")
    print(f"  stack high-water  {stack} bytes (of the 384-byte reserve)")
    unacked = sum(not r.final_stop_acked for r in rs)
    crashed = sum(bool(r.crashed_tasks) for r in rs)
    print(f"  final SafeStops   {len(rs) - unacked} of {len(rs)} acknowledged; runs with a crashed task: {crashed}")
    goals = {"0 resets": resets == 0, "0 bytes lost": lost == 0, "0 reopens": reopens == 0,
             "spurious stops within the docs": doc is None or per10 <= doc}
    print("  goals             " + ", ".join(f"{name}: {'met' if ok else 'MISSED'}" for name, ok in goals.items()))


if __name__ == "__main__":
    sys.exit(main())
