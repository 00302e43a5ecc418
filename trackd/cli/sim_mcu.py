"""``trackd sim-mcu``: a simulated MCU on a pseudo-terminal, for a daemon or a bench to open."""

from __future__ import annotations

import argparse
import os
import tempfile

COMMAND = "sim-mcu"
HELP = "serve a simulated MCU (docs/protocol.md) on a pseudo-terminal; prints the device path"


def default_link_path() -> str:
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    return os.path.join(base, f"trackd-sim-mcu-{os.getuid()}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--link", default=None, metavar="PATH",
                        help=f"symlink that always points at the current pty (default {default_link_path()})")
    parser.add_argument("--course", default="paper-demo",
                        help='simulator course (name, TOML path, random:SEED) or "stationary"')
    parser.add_argument("--seed", type=int, default=0, help="sensor-noise and fault seed")
    parser.add_argument("--imu-period-ms", type=int, default=33)
    parser.add_argument("--sonar-period-ms", type=int, default=50)
    faults = parser.add_argument_group("fault injection")
    faults.add_argument("--drop-rate", type=float, default=0.0, help="probability an outgoing frame is lost")
    faults.add_argument("--flip-rate", type=float, default=0.0, help="probability per byte of a flipped bit")
    faults.add_argument("--garbage-per-s", type=float, default=0.0, help="mean bursts of random bytes per second")
    faults.add_argument("--stall-every", type=float, default=0.0, metavar="S", help="stall every S seconds")
    faults.add_argument("--stall-for", type=float, default=0.5, metavar="S")
    faults.add_argument("--disconnect-every", type=float, default=0.0, metavar="S", help="vanish every S seconds")
    faults.add_argument("--disconnect-for", type=float, default=1.0, metavar="S")


def run(args: argparse.Namespace) -> int:
    import asyncio
    import contextlib
    import signal

    from trackd.errors import UsageError
    from trackd.mcu.faults import FaultSettings
    from trackd.mcu.sim import SimulatedMcu
    from trackd.mcu.world import make_world
    from trackd.settings import parse_options

    table = {"drop_rate": args.drop_rate, "flip_rate": args.flip_rate, "garbage_per_s": args.garbage_per_s,
             "stall_every_s": args.stall_every, "stall_s": args.stall_for,
             "disconnect_every_s": args.disconnect_every, "disconnect_s": args.disconnect_for, "seed": args.seed}
    faults = parse_options(FaultSettings, table, "faults", file="command line")
    if not 1 <= args.imu_period_ms <= 1000 or not 1 <= args.sonar_period_ms <= 1000:
        raise UsageError("--imu-period-ms and --sonar-period-ms must lie in 1..1000")
    world = make_world(args.course, args.seed)
    link = args.link or default_link_path()
    mcu = SimulatedMcu(world, link_path=link, faults=faults,  # type: ignore[arg-type]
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
