"""One simulated run, assembled the way the daemon assembles one: config → parts → controller.

:func:`assemble` builds the run's parts with the daemon's own assembly
(:func:`trackd.runtime.assembly.build_parts`: every choice checked, async factories awaited,
``[channels]`` honoured), on a virtual-time loop, with the world as the link. So a policy, a
mission controller, a teleop source, a sensor or an actuator plugin evaluated here is built
exactly as the daemon builds it, and drives the same controller through the same tick driver.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from trackd.config import Config, PolicySlot, TeleopSection
from trackd.config.settings import parse_options
from trackd.errors import TrackdError
from trackd.interfaces import CourseOutcome, PluginContext
from trackd.model.records import MODES, Record
from trackd.plugins import get_host
from trackd.runtime.assembly import build_parts, make_controller
from trackd.sim import build_world
from trackd.sim.course import Course
from trackd.sim.lockstep import CourseResult, LockstepRunner, WorldLink
from trackd.sim.mcu.radio import Radio, RadioSettings
from trackd.sim.mcu.world import WorldPort
from trackd.sim.sensors import ImuSettings
from trackd.sim.virtual_time import NothingToWaitFor, VirtualTimeLoop
from trackd.sim.world import SimWorld

if TYPE_CHECKING:
    from trackd.core.controller import Controller
    from trackd.runtime.assembly import Parts

def sim_config(config: Config | None = None, *, policy: str | None = None,
               policy_options: dict[str, Any] | None = None, teleop: str | None = None,
               teleop_options: dict[str, Any] | None = None) -> Config:
    """A copy of ``config`` (or the defaults) with the policy of every mode and the teleop
    source replaced where given."""
    config = config or Config()
    if policy is not None:
        slot = PolicySlot(policy, dict(policy_options or {}))
        config = replace(config, policies={mode: slot for mode in MODES})
    if teleop is not None:
        config = replace(config, teleop=TeleopSection(teleop, dict(teleop_options or {})))
    return config


def world_imu(config: Config) -> ImuSettings | None:
    """The robot's IMU as ``config``'s ``sim`` transport gives it (``[link.options.imu]``); None:
    the default (the paper's MPU-6050), or another transport."""
    if config.link.transport != "sim" or "imu" not in config.link.options:
        return None
    return parse_options(ImuSettings, config.link.options["imu"], "link.options.imu", config.source or "<config>")


def world_for(course: str | Course, seed: int, config: Config, host: Any) -> SimWorld:
    """A fresh world on ``course`` with sensor seed ``seed``, for a run of ``config``: the robot its
    ``sim`` transport describes (the IMU), the action table of ``host``."""
    return build_world(course, seed, primitives=host.primitives(), imu=world_imu(config))


def lockstep_radio(config: Config, seed: int) -> Radio | None:
    """The radio of ``config``'s ``sim`` transport (``[link.options.radio]``) for a lockstep run
    with sensor seed ``seed``, its own seed mixed with the run's so that every course draws its
    own gaps; None for a wire, or for another transport."""
    if config.link.transport != "sim" or "radio" not in config.link.options:
        return None
    settings = parse_options(RadioSettings, config.link.options["radio"], "link.options.radio", config.source or "<config>")
    if settings is None or settings.kind == "direct":
        return None
    return Radio(replace(settings, seed=settings.seed * 1_000_003 + seed))


@dataclass
class SimRun:
    """An assembled lockstep run: its world, parts, controller and the loop they were built on."""

    world: SimWorld
    config: Config
    parts: Parts
    controller: Controller
    loop: VirtualTimeLoop
    context: PluginContext
    _runner: LockstepRunner | None = field(default=None, init=False, repr=False)

    def runner(self, trace: bool = False) -> LockstepRunner:
        c = self.config
        self._runner = LockstepRunner(self.world, self.controller, imu_hz=c.imu.rate_hz, sonar_hz=c.sonar.rate_hz,
                                      tick_hz=c.tick.rate_hz, trace=trace, parts=self.parts, loop=self.loop,
                                      radio=lockstep_radio(c, self.world.seed))
        return self._runner

    def estop(self, reason: str) -> None:
        """``PluginContext.estop`` in lockstep, as in the daemon: latched, and the stop held at once."""
        self.controller.estop(reason or "e-stop")
        runner = self._runner
        if runner is not None and runner.driver is not None:
            runner.driver.gate.hold()

    def run(self, max_time_s: float | None = None, *, trace: bool = False) -> CourseResult:
        return self.runner(trace).run(max_time_s)

    def close(self) -> None:
        """As the daemon's shutdown: the tasks cancelled, the channel plugins closed, then each
        policy once (the lstm plugin's worker thread ends with it: an evaluation of many courses
        would otherwise leave one behind per course)."""
        loop = self.loop
        try:
            loop.cancel_all()
            for _channel, plugin in self.parts.channel_plugins():
                closed = plugin.close()
                if inspect.isawaitable(closed):
                    loop.run_until_complete(closed)
        finally:
            close_policies(self.controller)
            loop.close()


def assemble(world: SimWorld, config: Config, *, emit: Callable[[Record], None] | None = None,
             host: Any = None, loop: Any = None) -> SimRun:
    """The daemon's parts and :class:`~trackd.core.controller.Controller` over ``world``, with
    the world offered as ``context.capability(WorldPort)`` and as the run's
    :class:`~trackd.interfaces.CourseOutcome`, and as the link; records go to ``emit``.
    ``loop``: what the run's clock is (default a fresh :class:`VirtualTimeLoop`; a person at the
    sticks drives on :class:`trackd.sim.real_time.RealTimeLoop`, the wall clock).
    Raises :class:`~trackd.errors.TrackdError` with one line for a bad plugin choice."""
    host = host or get_host()
    loop = loop if loop is not None else VirtualTimeLoop()
    context = PluginContext(config, host.primitives(), spawn=loop.spawn, emit=emit, clock=loop.time)
    context.provide(WorldPort, world)
    context.provide(CourseOutcome, world)
    try:
        parts = loop.run_until_complete(build_parts(config, host, context, link=WorldLink(world), sinks=False))
    except NothingToWaitFor:
        loop.close()
        raise TrackdError("lockstep: a plugin factory of this config waits on a device or a socket, which never "
                          "answers on virtual time; choose plugins the simulator can run (docs/plugins.md)") from None
    except BaseException:
        loop.close()
        raise
    run = SimRun(world, config, parts, make_controller(config, parts, context), loop, context)
    context.estop = run.estop
    return run


def run_course(course: str | Course, seed: int, config: Config, *, emit: Callable[[Record], None] | None = None,
               trace: bool = False, host: Any = None, world: SimWorld | None = None) -> CourseResult:
    """One lockstep run of ``config`` on ``course`` with sensor noise from ``seed``."""
    host = host or get_host()
    if world is None:
        world = world_for(course, seed, config, host)
    run = assemble(world, config, emit=emit, host=host)
    try:
        return run.run(trace=trace)
    finally:
        run.close()


def close_policies(controller: Any) -> None:
    """Close each policy of ``controller`` once."""
    for policy in {id(p): p for p in controller.policies.values()}.values():
        close = getattr(policy, "close", None)
        if close is not None:
            close()
