"""Lockstep runs: the daemon's own controller driven on virtual time, skipping the wire bytes.

The IMU, sonar and policy tick streams are merged in time order at their configured rates; at
each event the world is advanced to that instant, then the sample is read (and handed to the
controller) or the tick is run and its actuation applied to the world. Nothing here sleeps or
reads a clock, so a run is a pure function of its course, seed and configuration.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

from trackd.core.tick import CommandGate
from trackd.interfaces import LinkState
from trackd.records import Event, ImuSample, SonarSample, Tick
from trackd.sim.world import SimWorld


class LockstepController(Protocol):
    """What the runner needs of :class:`trackd.core.controller.Controller`."""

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
class RunResult:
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


class WorldActuators:
    """The world's tracks and arm as the tick's actuators. A held stop is motors 0 with the arm
    holding its pose, as the MCU's SafeStop does."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world

    def send_motors(self, v_left: float, v_right: float) -> None:
        self.world.set_motors(v_left, v_right)

    def send_arm(self, primitive_index: int) -> None:
        self.world.set_arm(primitive_index)

    def stop_now(self) -> None:
        self.world.set_motors(0.0, 0.0)

    def release_stop(self) -> None:
        pass  # the next tick's commands drive again


class LockstepRunner:
    def __init__(self, world: SimWorld, controller: LockstepController, *, imu_hz: float = 30.0,
                 sonar_hz: float = 20.0, tick_hz: float = 10.0, trace: bool = False) -> None:
        self.world = world
        self.controller = controller
        self.rates = (imu_hz, sonar_hz, tick_hz)
        self.keep_trace = trace

    def run(self, max_time_s: float | None = None) -> RunResult:
        """Run until the world has an outcome (or ``max_time_s`` of virtual time has passed)."""
        world, ctl = self.world, self.controller
        limit = world.course.time_limit_s + 1.0 if max_time_s is None else max_time_s
        counts = [0, 0, 0]  # events of each stream so far; event n of a stream is at n / rate
        imu_hz, sonar_hz, tick_hz = self.rates
        sources: dict[str, int] = {}
        trace: list[TracePoint] = []
        ticks = 0
        gate = CommandGate(WorldActuators(world))
        ctl.on_link_state(LinkState.UP, "lockstep simulation")
        while world.outcome is None:
            t_imu, t_sonar, t_tick = counts[0] / imu_hz, counts[1] / sonar_hz, counts[2] / tick_hz
            now = min(t_imu, t_sonar, t_tick)
            if now > limit:
                break
            if now > world.time_s:
                world.advance(now - world.time_s)
                if world.outcome is not None:
                    break
            ms = int(round(now * 1000))
            # Samples of an instant come before the tick of that instant, IMU first.
            if now == t_imu:
                counts[0] += 1
                reading = world.read_imu()
                if reading is not None:
                    ctl.on_imu(ImuSample(now, ms, *reading))
            elif now == t_sonar:
                counts[1] += 1
                ctl.on_sonar(SonarSample(now, ms, world.read_sonar()))
            else:
                counts[2] += 1
                tick = ctl.tick(now)
                ticks += 1
                sources[tick.source] = sources.get(tick.source, 0) + 1
                gate.apply(ctl.actuation(tick))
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
        return RunResult(world.course.name, world.seed, outcome, reason, end, world.delivered_at_s, ticks, sources, trace)
