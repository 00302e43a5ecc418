"""Lockstep runs: the daemon's parts and tick driver on virtual time, skipping the wire bytes.

The world stands in for the MCU link (:class:`WorldLink`): its IMU and sonar are the link's
channels, its tracks and arm take the link's commands. The link's IMU and sonar streams, the
policy ticks and the plugins' own tasks (a sensor plugin's ``run``, on a
:class:`~trackd.sim.virtual_time.VirtualTimeLoop`) are merged in time order; at each event the
world is advanced to that instant, then the link's sample is read and delivered, the tasks due
run, or the tick is run — all through the daemon's :class:`~trackd.runtime.tick_driver.TickDriver`,
so ``[channels]`` routes the samples and the command gate sends the actuation as in the daemon.
At one instant the link's IMU sample comes first, then its sonar sample, then the tasks due, then
the tick. Nothing here sleeps or reads a clock, so a run is a pure function of its course, seed
and configuration.

With a radio (:class:`~trackd.sim.mcu.radio.Radio`, the ``[link.options.radio]`` of the ``sim``
transport: a Bluetooth SPP link's latency and gaps), the link's samples and commands travel it
as they would over the wire: a sample is read from the world at its instant and reaches the
host (stamped with its arrival, as the serial link stamps it) when the radio delivers it, and a
command or a safe stop reaches the world when the radio delivers it, in order. Deliveries due at
an instant come before everything else there, commands first.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING, Any, Protocol

from trackd.core.tick import CommandGate
from trackd.errors import TrackdError
from trackd.interfaces import LinkState, SampleSink
from trackd.model.records import Event, ImuSample, SonarSample, Tick
from trackd.runtime.tick_driver import TickDriver
from trackd.sim.world import SimWorld

if TYPE_CHECKING:
    from trackd.runtime.assembly import Parts
    from trackd.sim.mcu.radio import Radio
    from trackd.sim.virtual_time import VirtualTimeLoop


class LockstepController(Protocol):
    """What the runner needs of :class:`trackd.core.controller.Controller` (a log's replay
    passes a stand-in that re-applies logged ticks)."""

    def on_imu(self, sample: ImuSample) -> None: ...
    def on_sonar(self, sample: SonarSample) -> None: ...
    def on_link_state(self, state: LinkState, reason: str) -> None: ...
    def tick(self, now: float) -> Tick: ...
    def actuation(self, tick: Tick) -> Any: ...
    def emit(self, record: Any) -> None: ...


@dataclass(frozen=True, slots=True)
class TracePoint:
    t: float
    x: float
    y: float
    z: float
    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    applied: int
    source: str
    mode: str
    toppled: bool


@dataclass
class CourseResult:
    """How one lockstep run on one course ended (the daemon's process run is
    :class:`trackd.runtime.summary.RunResult`)."""

    course: str
    seed: int
    outcome: str
    reason: str
    time_s: float
    delivered_at_s: float | None
    ticks: int
    sources: dict[str, int] = field(default_factory=dict)
    trace: list[TracePoint] = field(default_factory=list)

    @property
    def success(self) -> bool:
        return self.outcome == "delivered"

    def summary(self) -> dict[str, Any]:
        return {
            "course": self.course, "seed": self.seed, "outcome": self.outcome, "reason": self.reason,
            "time_s": round(self.time_s, 3),
            "delivered_at_s": None if self.delivered_at_s is None else round(self.delivered_at_s, 3),
            "ticks": self.ticks, "sources": dict(self.sources),
        }


class WorldLink:
    """The simulated world as the run's MCU link (:class:`trackd.interfaces.Link`): the runner
    reads its IMU and sonar at their instants, and commands drive its tracks and arm. A held stop
    is motors 0 with the arm holding its pose, as the MCU's SafeStop does."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self.held = False
        #: With a radio: the commands on their way to the world, (arrival, what it does).
        self.radio: Radio | None = None
        self.in_flight: deque[tuple[float, Callable[[], None]]] = deque()
        self.now = 0.0  # the runner's instant, for the radio's delivery times

    def _command(self, apply: Callable[[], None]) -> None:
        if self.radio is None:
            apply()
        else:
            self.in_flight.append((self.radio.schedule("to_mcu", self.now), apply))

    def deliver(self, now: float) -> None:
        """Apply the commands the radio has delivered by ``now``, in the order they were sent."""
        while self.in_flight and self.in_flight[0][0] <= now:
            self.in_flight.popleft()[1]()

    def next_due(self) -> float:
        return self.in_flight[0][0] if self.in_flight else math.inf

    @property
    def state(self) -> LinkState:
        return LinkState.UP

    def counters(self) -> Mapping[str, int]:
        return {}

    async def run(self, sink: SampleSink) -> None:  # pragma: no cover - the runner reads the world
        raise RuntimeError("the lockstep runner reads the world's sensors itself")

    def send_motors(self, v_left: float, v_right: float) -> None:
        if not self.held:
            world = self.world
            self._command(lambda: world.set_motors(v_left, v_right))

    def send_arm(self, primitive_index: int) -> None:
        if not self.held:
            world = self.world
            self._command(lambda: world.set_arm(primitive_index))

    def stop_now(self) -> None:
        self.held = True
        world = self.world
        self._command(lambda: world.set_motors(0.0, 0.0))

    def release_stop(self) -> None:
        self.held = False  # the next tick's commands drive again

    async def safe_stop(self, timeout_s: float) -> bool:
        self.stop_now()
        return True

    def health(self) -> list[str]:
        return []

    async def close(self) -> None:
        pass


class LockstepRunner:
    def __init__(self, world: SimWorld, controller: LockstepController, *, imu_hz: float = 30.0,
                 sonar_hz: float = 20.0, tick_hz: float = 10.0, trace: bool = False,
                 parts: Parts | None = None, loop: VirtualTimeLoop | None = None,
                 radio: Radio | None = None) -> None:
        """``parts`` (from :func:`trackd.runtime.assembly.build_parts`, its link a
        :class:`WorldLink`) and ``loop`` (where they were built): the run's sensor and actuator
        plugins; without them the world is every channel. ``radio``: what lies between the
        world's MCU and the host (None or a direct one: nothing)."""
        self.world = world
        self.controller = controller
        self.rates = (imu_hz, sonar_hz, tick_hz)
        self.keep_trace = trace
        self.parts = parts
        self.loop = loop
        self.radio = radio if radio is not None and not radio.direct else None
        self._own_link: WorldLink | None = None
        #: The run's tick driver, once :meth:`run` has started.
        self.driver: TickDriver | None = None

    def _world_link(self) -> WorldLink | None:
        link = self.parts.link if self.parts is not None else None
        return link if isinstance(link, WorldLink) else None

    def _driver(self) -> TickDriver:
        parts, ctl = self.parts, self.controller
        if parts is None:
            own = WorldLink(self.world)
            own.radio = self.radio
            self._own_link = own
            return TickDriver(ctl, CommandGate(own))
        errors = getattr(ctl, "plugin_errors", None)
        record = errors.record if errors is not None else (lambda kind, name, exc: None)
        return TickDriver(ctl, parts.command_gate(record), parts.channel_names, health=lambda: parts.health(record))

    def _start_tasks(self, driver: TickDriver) -> None:
        """What the daemon spawns besides its own loops: each sensor plugin's ``run`` into its
        routed sink and the teleop source's ``run``."""
        if self.parts is None or self.loop is None:
            return
        for channel, sensor in self.parts.sensors.items():
            self.loop.spawn(f"sensor:{channel}", sensor.run(driver.for_sensor(channel)))
        if self.parts.teleop is not None:
            self.loop.spawn("teleop", self.parts.teleop.run())

    def run(self, max_time_s: float | None = None) -> CourseResult:
        """Run until the world has an outcome (or ``max_time_s`` of virtual time has passed)."""
        world, ctl, loop = self.world, self.controller, self.loop
        limit = world.course.time_limit_s + 1.0 if max_time_s is None else max_time_s
        counts = [0, 0, 0]  # events of each stream so far; event n of a stream is at n / rate
        imu_hz, sonar_hz, tick_hz = self.rates
        trace: list[TracePoint] = []
        ticks = 0
        self._own_link = None
        driver = self.driver = self._driver()
        link = driver.for_link()
        radio = self.radio
        wire = self._world_link() or self._own_link
        if wire is not None:
            wire.radio = radio
        # Samples on their way to the host: (arrival, the sample once it has arrived).
        to_host: deque[tuple[float, Callable[[float], None]]] = deque()

        def report(now: float, hand: Callable[[float], None]) -> None:
            if radio is None:
                hand(now)
            else:
                to_host.append((radio.schedule("to_host", now), hand))

        def imu_arrives(at: float, *, ms: int, reading: tuple[float, ...]) -> None:
            link.on_imu(ImuSample(at, ms, *reading))

        def sonar_arrives(at: float, *, ms: int, distance: float) -> None:
            link.on_sonar(SonarSample(at, ms, distance))

        link.on_link_state(LinkState.UP, "lockstep simulation")
        self._start_tasks(driver)
        while world.outcome is None:
            t_imu, t_sonar, t_tick = counts[0] / imu_hz, counts[1] / sonar_hz, counts[2] / tick_hz
            t_tasks = loop.next_due() if loop is not None else math.inf
            t_mcu = wire.next_due() if wire is not None else math.inf
            t_host = to_host[0][0] if to_host else math.inf
            now = min(t_imu, t_sonar, t_tick, t_tasks, t_mcu, t_host)
            if now > limit:
                break
            if now > world.time_s:
                world.advance(now - world.time_s)
                if world.outcome is not None:
                    break
            if wire is not None:
                wire.now = now
            ms = int(round(now * 1000))
            if now == t_mcu and wire is not None:
                wire.deliver(now)
            elif now == t_host:
                while to_host and to_host[0][0] <= now:
                    to_host.popleft()[1](now)
            elif now == t_imu:
                counts[0] += 1
                reading = world.read_imu()
                if reading is not None:
                    report(now, partial(imu_arrives, ms=ms, reading=reading))
            elif now == t_sonar:
                counts[1] += 1
                report(now, partial(sonar_arrives, ms=ms, distance=world.read_sonar()))
            elif now == t_tasks and loop is not None:
                loop.run_until(now)
                if loop.crashes:
                    driver.gate.hold()
                    name, exc = loop.crashes[0]
                    raise TrackdError(f"lockstep on {world.course.name}: task {name} crashed at {now:.2f} s: "
                                      f"{type(exc).__name__}: {exc}") from exc
            else:
                counts[2] += 1
                tick = driver.tick(now)
                ticks += 1
                if self.keep_trace:
                    r = world.robot
                    trace.append(TracePoint(now, r.x, r.y, r.z, r.yaw_deg, r.pitch_deg, r.roll_deg,
                                            tick.applied, tick.source, tick.mode, r.toppled is not None))
        outcome = world.outcome or "timeout"
        reason = world.outcome_reason or "run stopped before an outcome"
        end = world.outcome_time_s if world.outcome_time_s is not None else world.time_s
        ctl.emit(Event(end, "sim-outcome", reason, {
            "outcome": outcome, "course": world.course.name, "seed": world.seed,
            "delivered_at_s": world.delivered_at_s,
        }))
        return CourseResult(world.course.name, world.seed, outcome, reason, end, world.delivered_at_s, ticks,
                            dict(driver.sources), trace)
