"""``trackd sim-mcu``: a simulated MCU on a pseudo-terminal, for a daemon or a bench to open; with
``--firmware ELF``, the real firmware on an emulated ATmega328P (firmware/rig/) over the same world."""

from __future__ import annotations

import argparse
import os
import tempfile

COMMAND = "sim-mcu"
HELP = "serve a simulated MCU (docs/protocol.md), or the real firmware in the emulation rig, on a pseudo-terminal; prints the device path"


def default_link_path() -> str:
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    return os.path.join(base, f"trackd-sim-mcu-{os.getuid()}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # The default is named, not computed: every `trackd` command builds this parser, and finding
    # a temporary folder fails where none is writable (a hardened unit's read-only /tmp).
    parser.add_argument("--link", default=None, metavar="PATH",
                        help="symlink that always points at the current pty (default "
                             "$XDG_RUNTIME_DIR/trackd-sim-mcu-UID, else the same in the temporary folder)")
    parser.add_argument("--course", default="paper-demo",
                        help='simulator course (name, TOML path, random:SEED) or "stationary"')
    parser.add_argument("--seed", type=int, default=0, help="sensor-noise and fault seed")
    parser.add_argument("--imu-period-ms", type=int, default=33)
    rig = parser.add_argument_group("the real firmware on an emulated ATmega328P (firmware/rig/README.md)")
    rig.add_argument("--firmware", default=None, metavar="ELF",
                     help="run this firmware .elf (firmware/build/trackd-fw.elf) in the emulation rig instead of the Python MCU")
    rig.add_argument("--speed", choices=("real", "max"), default="real",
                     help="--firmware: emulated time follows the wall clock (real, for a daemon) or runs flat out (max)")
    rig.add_argument("--step-us", type=int, default=1000, metavar="US",
                     help="--firmware: emulated microseconds between exchanges with the world (default 1000)")
    rig.add_argument("--until-outcome", action="store_true",
                     help="--firmware: exit when the course ends (status 0 if delivered, 1 if not)")
    rig.add_argument("--daemon", default=None, metavar="CONFIG",
                     help="--firmware: also run `trackd run --config CONFIG` on the pty, and stop it when the course ends "
                          "(status 0 if delivered, 1 if not)")
    rig.add_argument("--rig", default=None, metavar="PATH", help="the trackd-rig binary (default: firmware/rig/build/trackd-rig)")
    parser.add_argument("--sonar-period-ms", type=int, default=50)
    faults = parser.add_argument_group("fault injection")
    faults.add_argument("--drop-rate", type=float, default=0.0, help="probability an outgoing frame is lost")
    faults.add_argument("--flip-rate", type=float, default=0.0, help="probability per byte of a flipped bit")
    faults.add_argument("--garbage-per-s", type=float, default=0.0, help="mean bursts of random bytes per second")
    faults.add_argument("--stall-every", type=float, default=0.0, metavar="S", help="stall every S seconds")
    faults.add_argument("--stall-for", type=float, default=0.5, metavar="S")
    faults.add_argument("--disconnect-every", type=float, default=0.0, metavar="S", help="vanish every S seconds")
    faults.add_argument("--disconnect-for", type=float, default=1.0, metavar="S")
    radio = parser.add_argument_group("radio (the link between host and MCU)")
    radio.add_argument("--radio", choices=("direct", "spp"), default="direct",
                       help="direct: a wire; spp: a Bluetooth SPP link with latency, jitter and gaps (never reorders)")
    radio.add_argument("--radio-latency-ms", type=float, nargs=2, default=(10.0, 60.0), metavar=("MIN", "MAX"),
                       help="spp: each chunk's latency, uniform in MIN..MAX ms (default 10 60)")
    radio.add_argument("--radio-gap-every", type=float, default=30.0, metavar="S",
                       help="spp: mean seconds between gaps (0: none; default 30)")
    radio.add_argument("--radio-gap-ms", type=float, nargs=2, default=(150.0, 250.0), metavar=("MIN", "MAX"),
                       help="spp: each gap's length, uniform in MIN..MAX ms (default 150 250)")


def run(args: argparse.Namespace) -> int:
    import asyncio
    import contextlib
    import signal

    from trackd.config.settings import parse_options
    from trackd.errors import UsageError
    from trackd.sim.mcu.faults import FaultSettings
    from trackd.sim.mcu.radio import RadioSettings
    from trackd.sim.mcu.sim import SimulatedMcu
    from trackd.sim.mcu.world import make_world

    table = {"drop_rate": args.drop_rate, "flip_rate": args.flip_rate, "garbage_per_s": args.garbage_per_s,
             "stall_every_s": args.stall_every, "stall_s": args.stall_for,
             "disconnect_every_s": args.disconnect_every, "disconnect_s": args.disconnect_for, "seed": args.seed}
    faults = parse_options(FaultSettings, table, "faults", file="command line")
    radio_table = {"kind": args.radio, "latency_min_ms": args.radio_latency_ms[0], "latency_max_ms": args.radio_latency_ms[1],
                   "gap_every_s": args.radio_gap_every, "gap_min_ms": args.radio_gap_ms[0],
                   "gap_max_ms": args.radio_gap_ms[1], "seed": args.seed}
    radio = parse_options(RadioSettings, radio_table, "radio", file="command line")
    if not 1 <= args.imu_period_ms <= 1000 or not 1 <= args.sonar_period_ms <= 1000:
        raise UsageError("--imu-period-ms and --sonar-period-ms must lie in 1..1000")
    world = make_world(args.course, args.seed)
    link = args.link or default_link_path()
    rig_only = {"--speed": args.speed != "real", "--step-us": args.step_us != 1000, "--until-outcome": args.until_outcome,
                "--daemon": args.daemon is not None, "--rig": args.rig is not None}
    if not args.firmware and any(rig_only.values()):
        given = ", ".join(k for k, v in rig_only.items() if v)
        raise UsageError(f"{given}: only with --firmware ELF (the emulation rig); the Python MCU runs in real time")
    if args.firmware:
        defaults = (0.0, 0.0, 0.0, 0.0, 0.0, "direct")
        given = (args.drop_rate, args.flip_rate, args.garbage_per_s, args.stall_every, args.disconnect_every, args.radio)
        if given != defaults:
            raise UsageError("--firmware runs the real firmware: fault injection and --radio spp are the Python MCU's; drop them")
        if not 100 <= args.step_us <= 100_000:
            raise UsageError(f"--step-us must lie in 100..100000, got {args.step_us}")
        from trackd.sim.mcu.rig_serve import serve_firmware

        return serve_firmware(world, args.firmware, link=link, speed=args.speed, step_us=args.step_us,
                              imu_period_ms=args.imu_period_ms, until_outcome=args.until_outcome, rig=args.rig,
                              daemon=args.daemon)
    mcu = SimulatedMcu(world, link_path=link, faults=faults, radio=radio,
                       imu_period_ms=args.imu_period_ms, sonar_period_ms=args.sonar_period_ms)

    async def serve() -> None:
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, task.cancel)
        print(mcu.open(), flush=True)
        with contextlib.suppress(asyncio.CancelledError):
            await mcu.serve()

    try:
        asyncio.run(serve())
    finally:
        mcu.close()
    return 0
