"""One course driven by ``trackd run``'s daemon through the firmware, on the firmware's clock.

:func:`drive_course` starts the firmware in the rig (``--uart ctl``, ``--speed max``) with a
world on its pins, puts :class:`~trackd.sim.mcu.rig_clock.RadioBridge` between its UART and a
serial link, and runs the daemon (:class:`trackd.runtime.daemon.Daemon`, the config's
controllers, mission and watchdog, unchanged) on a :class:`~trackd.sim.mcu.rig_clock.RigClockLoop`
until the course ends. The daemon's link is the serial link's own code (:class:`LinkSession`,
its silences, reopens and SafeStops) with the pty replaced by the bridge: transport
``"rig-bridge"``, registered here in the run's plugin host.

Used by bench/bench_hour_in_loop.py and tests/firmware/test_rig_clock.py.
"""

from __future__ import annotations

import asyncio
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trackd import hookimpl
from trackd.model.records import Event, Tick
from trackd.sim.mcu.radio import Radio, RadioSettings
from trackd.sim.mcu.rig_clock import STEP_MAX_US, ChargedPolicyWorker, RadioBridge, RigClockLoop
from trackd.sim.mcu.rig_world import FirmwareRig
from trackd.sim.mcu.world import make_world
from trackd.sim.sensors import ImuSettings

#: After the course's time limit, how much longer the run may go before it is stopped.
OVERTIME_S = 30.0


@dataclass
class CourseRun:
    """What one course through the firmware gave."""

    course: str
    outcome: str | None
    reason: str
    emulated_s: float
    wall_s: float
    ticks: int
    #: Each Tick record's time (emulated seconds), when kept.
    tick_times: list[float] = field(default_factory=list)
    #: (time, message) of each safe stop after READY and before the stop was asked for.
    safe_stops: list[tuple[float, str]] = field(default_factory=list)
    reopens: int = 0
    resets: int = 0
    wdt_resets: int = 0
    uart_lost: int = 0
    stack_high_water: int = 0
    final_stop_acked: bool | None = None
    crashed_tasks: list[str] = field(default_factory=list)
    radio: dict[str, int] = field(default_factory=dict)
    link: dict[str, int] = field(default_factory=dict)
    inference_wall_s: float = 0.0
    #: Wall seconds in the rig's exchanges (simavr and the socket), in the Python world and
    #: bridge besides, and the number of exchanges.
    rig_wall_s: float = 0.0
    world_wall_s: float = 0.0
    rig_calls: int = 0
    motor_log: list[tuple[float, int, int]] = field(default_factory=list)
    #: With ``keep_attitude``: (t, the tick's observed yaw, pitch, roll, the world's true yaw,
    #: pitch, roll) at each tick, degrees; the observed yaw is relative to the run's reference.
    attitude: list[tuple[float, ...]] = field(default_factory=list)

    @property
    def delivered(self) -> bool:
        return self.outcome == "delivered"


class _BridgePlugin:
    """Transport ``rig-bridge``: the serial link, its port the current course's bridge."""

    def __init__(self) -> None:
        self.bridge: RadioBridge | None = None
        self.world: Any = None

    @hookimpl
    def trackd_register_transports(self, register: Callable[..., None]) -> None:
        from trackd_plugins.serial_link import SerialOptions

        register("rig-bridge", self.make_link, options=SerialOptions,
                 description="the serial link to the firmware in the emulation rig, on its clock")

    def make_link(self, options: Any, context: Any) -> Any:
        from trackd.interfaces import CourseOutcome
        from trackd_plugins.serial_link import SerialLink, SerialOptions

        assert self.bridge is not None
        bridge: RadioBridge = self.bridge
        world = self.world

        class BridgedSerialLink(SerialLink):  # type: ignore[misc]
            async def _open(self, loop: asyncio.AbstractEventLoop) -> asyncio.Transport:
                return bridge.connect(loop, lambda: _LinkPort(self))

        class Outcome:
            @property
            def outcome(self) -> str | None:
                return getattr(world, "outcome", None)

        context.provide(CourseOutcome, Outcome())
        return BridgedSerialLink(options or SerialOptions(), emit=context.emit, clock=context.clock)


class _LinkPort(asyncio.Protocol):
    def __init__(self, link: Any) -> None:
        self.link = link

    def data_received(self, data: bytes) -> None:
        self.link._on_data(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self.link._on_lost(exc)


def bench_config(source: Path, directory: Path, *, sinks: str = "[]", stale_periods: float | None = None) -> Path:
    """``source`` (a config like etc/trackd-firmware-learned.toml) with the ``rig-bridge``
    transport, its relative paths made absolute, its directories in ``directory``, no control
    socket, and ``sinks`` for the log."""
    text = source.read_text()
    base = source.resolve().parent
    lines = []
    table = ""
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("["):
            table = stripped
        key = stripped.split("=", 1)[0].strip() if "=" in stripped and not stripped.startswith("#") else ""
        if table == "[link]" and key == "transport":
            line = 'transport = "rig-bridge"'
        elif key in ("runtime_dir", "state_dir"):
            line = f'{key} = "{directory}"'
        elif table == "[control]" and key == "socket":
            line = 'socket = ""'
        elif table == "[log]" and key == "sinks":
            line = f"sinks = {sinks}"
        elif key in ("model", "device") and '"../' in line:
            value = line.split("=", 1)[1].strip().strip('"')
            line = f'{key} = "{(base / value).resolve()}"'
        lines.append(line)
    if stale_periods is not None:
        lines += ["", "[watchdog]", f"stale_periods = {stale_periods}"]
        # The link's silence_periods goes in [link.options].
        at = lines.index('transport = "rig-bridge"')
        options = [i for i, ln in enumerate(lines) if ln.strip() == "[link.options]"]
        if options:
            lines.insert(options[0] + 1, f"silence_periods = {stale_periods}")
        else:
            lines[at + 1:at + 1] = ["", "[link.options]", f"silence_periods = {stale_periods}"]
    out = directory / "trackd-rig-bridge.toml"
    out.write_text("\n".join(lines) + "\n")
    return out


def drive_course(config: Path, elf: str, course: str, seed: int, *, radio: RadioSettings | None = None,
                 step_max_us: int = STEP_MAX_US, rig: str | None = None, mpu_seed: int = 0,
                 keep_ticks: bool = False, keep_attitude: bool = False, max_emulated_s: float | None = None,
                 dead_link_at_s: float | None = None, boot_s: float = 0.05, imu: ImuSettings | None = None) -> CourseRun:
    """Drive ``course`` once; ``config`` from :func:`bench_config`. ``max_emulated_s`` stops
    the run early (a test's short run); ``dead_link_at_s`` kills the radio then; ``boot_s``:
    how long the firmware runs, the robot still, before the daemon starts. ``imu``: the world's
    IMU (the simulator's default, the MPU-6050's drifting yaw, when None), which the BNO055
    build's registers read; the MPU-6050 build reads the rig's own gyro and accelerometer."""
    from trackd.config import load_config
    from trackd.plugins import PluginHost
    from trackd.runtime.daemon import Daemon

    world: Any = make_world(course, seed, imu=imu)
    plugin = _BridgePlugin()
    host = PluginHost()
    host.register(plugin, "rig-bridge")
    cfg = load_config(config, host)
    wall0 = time.perf_counter()
    with FirmwareRig(world, elf, uart="ctl", speed="max", step_us=step_max_us, rig=rig, mpu_seed=mpu_seed) as fr:
        bridge = RadioBridge(fr, Radio(radio or RadioSettings(), now=0.0), step_max_us=step_max_us)
        bridge.dead_from = dead_link_at_s
        plugin.bridge, plugin.world = bridge, world
        loop = RigClockLoop(bridge)
        limit = max_emulated_s if max_emulated_s is not None else world.course.time_limit_s + OVERTIME_S
        run = CourseRun(course, None, "", 0.0, 0.0, 0)
        try:
            daemon = Daemon(cfg, host, clock=loop.time, control=False, install_signals=False,
                            stop_when_done=max_emulated_s is None, policy_worker=ChargedPolicyWorker)
            _watch(daemon, run, keep_ticks, world if keep_attitude else None)
            bridge.after_step = lambda: world.outcome is not None or fr.time_s >= limit
            fr.run_for(boot_s)  # the firmware boots before the host opens the port
            stopper = loop.call_at(limit, daemon.request_stop, "emulated time limit")
            result = loop.run_until_complete(daemon.run())
            stopper.cancel()
            run.inference_wall_s = getattr(daemon.worker, "charged_s", 0.0)
        finally:
            _close(loop)
        pins = fr.pins
        assert pins is not None
        run.outcome = getattr(world, "outcome", None)
        run.reason = getattr(world, "outcome_reason", "") or result.reason or ""
        run.emulated_s = fr.time_s
        run.ticks = result.ticks
        run.final_stop_acked = result.safe_stop_acked
        run.crashed_tasks = [f"{name}: {why}" for name, why in result.crashes]
        run.reopens = max(0, bridge.opens - 1)
        run.resets, run.wdt_resets, run.uart_lost = pins.resets, pins.wdt_resets, pins.uart_dropped
        run.stack_high_water = fr.stack_high_water()
        run.radio = dict(bridge.radio.counters)
        link = daemon.parts.link if daemon.parts is not None else None
        run.link = dict(link.counters()) if link is not None else {}
        run.motor_log = list(fr.motor_log)
        run.rig_wall_s, run.rig_calls = fr.rig.call_wall_s, fr.rig.calls
        run.world_wall_s = bridge.advance_wall_s - fr.rig.call_wall_s
    run.wall_s = time.perf_counter() - wall0
    return run


def _watch(daemon: Any, run: CourseRun, keep_ticks: bool, world: Any = None) -> None:
    """Keep the safe stops (after READY, before the stop was asked for), the tick times and,
    with a ``world``, the observed and the true attitude."""
    emit = daemon._emit

    def record(r: Any) -> None:
        if isinstance(r, Event) and r.kind == "safe-stop" and daemon.is_ready and not daemon._stop_requested.is_set():
            run.safe_stops.append((r.t, r.message))
        elif isinstance(r, Tick):
            if keep_ticks:
                run.tick_times.append(r.t)
            if world is not None and len(r.obs) >= 3:
                robot = world.robot
                run.attitude.append((r.t, *r.obs[:3], robot.yaw_deg, robot.pitch_deg, robot.roll_deg))
        emit(r)

    daemon._emit = record


def _close(loop: asyncio.AbstractEventLoop) -> None:
    try:
        pending = [t for t in asyncio.all_tasks(loop) if not t.done()]
        for task in pending:
            task.cancel()
        if pending:
            loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
        loop.run_until_complete(loop.shutdown_asyncgens())
    finally:
        loop.close()


def temp_dir() -> tempfile.TemporaryDirectory[str]:
    return tempfile.TemporaryDirectory(prefix="trackd-rig-clock-")
