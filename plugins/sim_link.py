"""Transport "sim": the simulator behind the real wire protocol.

It builds the simulated world (``trackd.sim.build_world``; a stationary world if the simulator
is absent or ``course = "stationary"``), offers it to the other plugins as
``context.capability(WorldPort)`` (the scripted expert drives by it) and itself as the run's
:class:`~trackd.interfaces.CourseOutcome` (``trackd run --demo`` stops on it), serves a simulated
MCU on a pseudo-terminal, and returns the ordinary serial link opened on that pty, so the
daemon's serial path is the one that runs.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from trackd import hookimpl
from trackd.config.settings import setting
from trackd.interfaces import CourseOutcome
from trackd.mcu.port_holder import refuse_if_held
from trackd.sim.mcu.faults import FaultSettings
from trackd.sim.mcu.radio import RadioSettings
from trackd.sim.mcu.sim import SimulatedMcu
from trackd.sim.mcu.world import WorldPort, make_world
from trackd.sim.sensors import ImuSettings
from trackd_plugins.serial_link import SerialLink, SerialOptions

if TYPE_CHECKING:
    from trackd.interfaces import PluginContext, SampleSink


@dataclass
class SimLinkOptions:
    #: A shipped course name, a TOML path, ``random:SEED[:DIFFICULTY]``, or "stationary".
    course: str = "paper-demo"
    seed: int = 0
    imu_period_ms: int = setting(33, ge=1, le=1000)
    sonar_period_ms: int = setting(50, ge=1, le=1000)
    #: As the serial link's option: silent (DOWN, port and session kept) after this many IMU periods.
    silence_periods: float = setting(3.0, gt=0, le=30)
    #: Where the pty's symlink goes ("": a fresh temporary directory).
    link_path: str = ""
    faults: FaultSettings = field(default_factory=FaultSettings)
    #: ``kind = "spp"``: a Bluetooth SPP link between host and MCU (latency, jitter, gaps).
    radio: RadioSettings = field(default_factory=RadioSettings)
    #: The robot's IMU: ``kind = "mpu6050"`` (the paper's, yaw drifts) or ``"bno055"`` (a compass heading).
    imu: ImuSettings = field(default_factory=ImuSettings)


class SimLink(SerialLink):
    """The serial link, plus the simulated MCU it talks to (served here unless the runtime spawned it)."""

    def __init__(self, mcu: SimulatedMcu, options: SerialOptions, *, spawned: bool,
                 cleanup_dir: str | None = None, **kwargs: Any) -> None:
        super().__init__(options, **kwargs)
        self.mcu = mcu
        self._spawned = spawned
        self._cleanup_dir = cleanup_dir

    async def run(self, sink: SampleSink) -> None:
        if self._spawned:
            await super().run(sink)
            return
        serving = asyncio.ensure_future(self.mcu.serve())
        try:
            await super().run(sink)
        finally:
            serving.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await serving

    def _on_lost(self, exc: Exception | None) -> None:
        if self.mcu.shut_down:
            # Our own MCU was stopped (shutdown cancels its task, often before ours): a close, not a loss.
            self._closed = True
            self._drop_transport()
            if self._lost is not None:
                self._lost.set()
            self.session.closed()
            self._report()
            return
        super()._on_lost(exc)

    @property
    def outcome(self) -> str | None:
        """The simulated course's outcome once it has one (:class:`CourseOutcome`); None on a
        stationary world, which never ends."""
        return getattr(self.mcu.world, "outcome", None)

    def status(self) -> dict[str, Any]:
        status = super().status()
        status["sim"] = {"pty": self.mcu.path, "radio": self.mcu.radio.settings.kind, **self.mcu.counters,
                         **self.mcu.faults.counters, **{f"radio_{k}": v for k, v in self.mcu.radio.counters.items()}}
        return status

    async def close(self) -> None:
        await super().close()
        self.mcu.close()
        if self._cleanup_dir:
            shutil.rmtree(self._cleanup_dir, ignore_errors=True)


def make_sim_link(options: SimLinkOptions | None, context: PluginContext) -> SimLink:
    options = options or SimLinkOptions()
    world = make_world(options.course, options.seed, primitives=context.primitives, imu=options.imu)
    cleanup = None
    link_path = options.link_path
    if link_path and os.path.islink(link_path):
        refuse_if_held(link_path)  # another daemon's simulated MCU is there: do not take its link
    if not link_path:
        cleanup = tempfile.mkdtemp(prefix="trackd-sim-")
        link_path = os.path.join(cleanup, "mcu")
    mcu = SimulatedMcu(
        world,
        link_path=link_path,
        faults=options.faults,
        radio=options.radio,
        imu_period_ms=options.imu_period_ms,
        sonar_period_ms=options.sonar_period_ms,
        primitive_count=len(context.primitives),
    )
    serial = SerialOptions(device=mcu.open(), silence_periods=options.silence_periods)
    spawned = context.spawn is not None
    if context.spawn is not None:
        context.spawn("sim-mcu", mcu.serve())
    link = SimLink(mcu, serial, spawned=spawned, cleanup_dir=cleanup, emit=context.emit)
    context.provide(WorldPort, world)
    context.provide(CourseOutcome, link)
    return link


@hookimpl
def trackd_register_transports(register: Callable[..., None]) -> None:
    register("sim", make_sim_link, options=SimLinkOptions,
             description="the simulator behind a simulated MCU on a pseudo-terminal (docs/protocol.md)")
