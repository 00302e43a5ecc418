"""``trackd run``: the daemon. Under systemd it is ``Type=notify``; by hand it runs until Ctrl-C."""

from __future__ import annotations

import argparse
import functools
from typing import Any

COMMAND = "run"
HELP = "run the daemon: drive the robot (or the simulator) from the configured policies"

#: A demo that has not finished by then has failed; the paper's course takes about a minute.
# A backstop only: a simulated course ends itself at its own time limit (a "timeout" failure).
DEMO_LIMIT_S = 600.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, metavar="FILE", help="the config file (etc/trackd-sim.toml, etc/trackd.toml)")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    parser.add_argument(
        "--demo",
        action="store_true",
        help=f"stop when the simulated course ends (at most {DEMO_LIMIT_S:g} s unless --duration) and print a summary",
    )


def run(args: argparse.Namespace) -> int:
    import asyncio

    from trackd.config import check_ready, load_config
    from trackd.errors import ConfigErrors, UsageError
    from trackd.logsetup import configure_logging
    from trackd.plugins import get_host
    from trackd.runtime.daemon import Daemon
    from trackd.runtime.summary import summary_lines

    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be a positive number of seconds, got {args.duration:g}")
    try:
        first = load_config(args.config)
        host = get_host(first.plugins.allow, first.plugins.deny)
    except ConfigErrors:
        host = get_host()
    config = load_config(args.config, host)
    # What `config check` checks, with its lines: a bad model or directory is refused before
    # the daemon opens anything.
    check_ready(config, host)
    configure_logging(args.log_level or config.daemon.log_level)
    duration = args.duration if args.duration is not None else (DEMO_LIMIT_S if args.demo else None)
    on_ready = None if args.demo else functools.partial(_announce_ready, args.config)
    daemon = Daemon(config, host, duration_s=duration, stop_when_done=args.demo, on_ready=on_ready)
    result = asyncio.run(daemon.run())
    if args.demo:
        print("\n".join(summary_lines(result)))
        return 0 if result.outcome == "delivered" else 1
    _announce_stopped(result)
    return 0 if not result.crashes else 1


def _announce_ready(config_path: str, daemon: Any) -> None:
    from trackd.logsetup import announce

    status = daemon.control.status()
    announce(
        "trackd ready",
        config=config_path,
        socket=daemon.config.control.socket or "none (no [control] socket)",
        log=(status.get("log") or {}).get("file") or "none (no frame sink)",
        after_s=round(daemon.result.ready_after_s or 0.0, 2),
    )


def _announce_stopped(result: Any) -> None:
    from trackd.logsetup import announce

    acked = {True: "acknowledged", False: "NOT acknowledged", None: "not sent"}[result.safe_stop_acked]
    announce(
        "trackd stopped",
        reason=result.reason or "start-up failed",
        duration_s=round(result.duration_s, 1),
        ticks=result.ticks,
        safe_stops_after_ready=dict(result.faults_after_ready),
        crashed_tasks=[name for name, _ in result.crashes],
        failed_stages=[stage.name for stage in result.stages if not stage.ok],
        final_stop=acked,
        log=", ".join(result.log_paths) or "none",
    )
