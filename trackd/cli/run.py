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
    import sys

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
    configure_logging(demo_log_level(args.log_level, args.config, config) if args.demo
                      else args.log_level or config.daemon.log_level)
    duration = args.duration if args.duration is not None else (DEMO_LIMIT_S if args.demo else None)
    on_ready = None if args.demo else functools.partial(_announce_ready, args.config)
    daemon = Daemon(config, host, duration_s=duration, stop_when_done=args.demo, on_ready=on_ready)
    if args.demo:
        progress = DemoProgress(daemon, sys.stdout)
        result = asyncio.run(progress.run_daemon())
        print("\n".join(summary_lines(result)))
        print("\n".join(next_steps(config, result, args.config)))
        return 0 if result.outcome == "delivered" else 1
    result = asyncio.run(daemon.run())
    _announce_stopped(result)
    return 0 if not result.crashes else 1


#: ``--demo``'s log level when neither --log-level nor the config's ``[daemon] log_level`` says:
#: the progress line is the display, and only what needs the user (a safe stop, an error) is
#: logged beside it, starting on a line of its own.
DEMO_LOG_LEVEL = "warning"


def demo_log_level(cli_level: str | None, config_path: str, config: Any) -> str:
    """--log-level, else the config's ``[daemon] log_level`` if the file sets it, else
    :data:`DEMO_LOG_LEVEL` (the daemon's own default, info, would fill the progress display with
    the link's, the stages' and every auto-resume's lines)."""
    if cli_level:
        return cli_level
    from trackd.inputfiles import CONFIG, read_toml

    daemon = read_toml(config_path, CONFIG).get("daemon")
    if isinstance(daemon, dict) and "log_level" in daemon:
        return str(config.daemon.log_level)
    return DEMO_LOG_LEVEL


def _announce_ready(config_path: str, daemon: Any) -> None:
    from trackd.logsetup import announce

    status = daemon.control.status()
    announce(
        "trackd ready",
        config=config_path,
        socket=daemon.config.control.socket or "none (no [control] socket)",
        log=(status.get("log") or {}).get("file") or "none (no log sink: msgpack)",
        **({"web": _web_url(daemon)} if _web_url(daemon) else {}),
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


# -- the demo's progress -------------------------------------------------------------------------

#: Seconds between progress lines: redrawn in place on a terminal; a line of its own otherwise
#: (a CI log, a pipe), where a line per tick would drown the summary.
TTY_PERIOD_S = 0.5
PIPE_PERIOD_S = 5.0


class DemoProgress:
    """What ``trackd run --demo`` shows while the robot drives: where it is on the course, the
    mode, the last action, and the time so far against where this pace ends."""

    def __init__(self, daemon: Any, stream: Any, *, tty: bool | None = None) -> None:
        self.daemon = daemon
        self.stream = stream
        self.tty = stream.isatty() if tty is None else tty
        self.period_s = TTY_PERIOD_S if self.tty else PIPE_PERIOD_S
        self._drawn = False

    async def run_daemon(self) -> Any:
        """The daemon's run, with this progress beside it (its own task: it only reads)."""
        import asyncio
        import contextlib
        import sys

        shown = asyncio.create_task(self._show())
        stderr = sys.stderr
        if self.tty:  # a log line (a safe stop's warning) starts on a clean line, not after ours
            sys.stderr = _ClearsProgress(stderr, self)  # type: ignore[assignment]
        try:
            return await self.daemon.run()
        finally:
            sys.stderr = stderr
            shown.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await shown
            self._clear()

    async def _show(self) -> None:
        import asyncio

        await self.daemon.ready.wait()
        url = _web_url(self.daemon)
        if url:
            self._write_line(f"live view: {url} (while the daemon runs)")
        while True:
            try:
                text = self.line()
            except Exception as exc:  # a progress line must never end the demo
                text = f"(progress unavailable: {type(exc).__name__}: {exc})"
            if self.tty:
                width = _columns(self.stream)
                self.stream.write("\r\x1b[2K" + text[: width - 1])
                self._drawn = True
                self.stream.flush()
            else:
                self._write_line(text)
            await asyncio.sleep(self.period_s)

    def _write_line(self, text: str) -> None:
        self._clear()
        self.stream.write(text + "\n")
        self.stream.flush()

    def _clear(self) -> None:
        if self._drawn:
            self.stream.write("\r\x1b[2K")
            self.stream.flush()
            self._drawn = False

    def line(self) -> str:
        """One line: course position, mode, last action, elapsed against this pace's end."""
        from trackd.sim.mcu.world import WorldPort

        d = self.daemon
        world = d.context.capability(WorldPort) if d.context is not None else None
        status = d.control.status()
        parts = []
        elapsed = getattr(world, "time_s", None)
        if elapsed is None:
            elapsed = status.get("uptime_s", 0.0)
        robot, course = getattr(world, "robot", None), getattr(world, "course", None)
        expected = ""
        if robot is not None and course is not None:
            from trackd.sim.course import START_X_M

            done = max(0.0, min(1.0, (robot.x - START_X_M) / max(1e-6, course.length_m - START_X_M)))
            parts.append(f"course {robot.x:4.1f}/{course.length_m:g} m {done:4.0%}")
            pace = f"~{elapsed / done:.0f} s at this pace, " if done >= 0.05 else ""
            expected = f" ({pace}limit {course.time_limit_s:g} s)"
        mode = status.get("mission_mode") or "?"
        if status.get("mode") not in (None, "auto"):
            mode += f"/{status['mode']}"
        if (status.get("estop") or {}).get("latched"):
            mode += " E-STOP"
        parts.append(f"mode {mode}")
        action = status.get("action") or {}
        if action.get("applied") is not None:
            label = d.host.primitives().describe(action["applied"]) if d.host is not None else str(action["applied"])
            parts.append(f"action {label} ({action.get('source')})")
        parts.append(f"{elapsed:5.1f} s{expected}")
        return "  ".join(parts)


class _ClearsProgress:
    """stderr, with the progress line erased before anything is written to it (it is redrawn at
    the next period, below what was written)."""

    def __init__(self, stream: Any, progress: DemoProgress) -> None:
        self._stream = stream
        self._progress = progress

    def write(self, text: str) -> int:
        self._progress._clear()
        return self._stream.write(text)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def _columns(stream: Any) -> int:
    import os

    try:
        return os.get_terminal_size(stream.fileno()).columns
    except (OSError, ValueError, AttributeError):
        return 120


def _web_url(daemon: Any) -> str | None:
    for name, sink in (daemon.parts.sinks if daemon.parts is not None else []):
        if name == "web":
            return getattr(sink, "url", None)
    return None


def next_steps(config: Any, result: Any, config_path: str) -> list[str]:
    """Where to look next, after the summary: the live view, the run's plot, the course."""
    lines = ["where to look next:"]
    if "web" in config.log.sinks:
        web = config.log.options.get("web", {})
        host, port = web.get("host", "127.0.0.1"), web.get("port", 8080)
        lines.append(f"  live view   http://{'127.0.0.1' if host in ('0.0.0.0', '::') else host}:{port}/ while "
                     f"trackd runs: trackd run --config {config_path} (docs/webview.md)")
    else:
        lines.append('  live view   off; add "web" to [log] sinks to watch the next run in a browser (docs/webview.md)')
    if result.log_paths:
        lines.append(f"  this run    trackd log plot -o run.png {' '.join(result.log_paths)}")
    link = config.link.options if isinstance(config.link.options, dict) else {}
    if config.link.transport == "sim":
        course, seed = link.get("course", "paper-demo"), link.get("seed", 0)
        lines.append(f"  the course  trackd sim show --config {config_path} --course {course} --seed {seed} -o course.png")
    return lines
