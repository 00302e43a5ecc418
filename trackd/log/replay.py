"""The robot's path in a simulated run, which its log does not hold: the run is driven again.

A lockstep run is a pure function of its course, seed, rates and applied actions
(trackd.sim.lockstep), and a simulator's log holds all four: the course description and seed in
its header, the rates in its config, the applied action and its source in every tick. Feeding the
logged ticks back to a fresh world in their order gives the same world states, hence the path;
the replay checks itself against the log (tick times, the outcome) and says where it parts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from trackd.interfaces import LinkState
from trackd.model.records import Event, ImuSample, Record, SonarSample, Tick

#: Tick times of log and replay agree to this (both are n / rate on virtual time).
TIME_TOLERANCE_S = 1e-6


@dataclass
class ReplayedPath:
    t: list[float] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    yaw_deg: list[float] = field(default_factory=list)
    #: "" when the replay matched the log to its end; else where and why it parted
    note: str = ""


class _LoggedTicks:
    """A controller that applies the logged ticks, one per runner tick, and reads nothing."""

    def __init__(self, ticks: list[Tick], primitives: Any) -> None:
        self.ticks = ticks
        self.primitives = primitives
        self.next = 0
        self.mismatch = ""
        self.parted_at = len(ticks)

    def on_imu(self, sample: ImuSample) -> None:
        pass

    def on_sonar(self, sample: SonarSample) -> None:
        pass

    def on_link_state(self, state: LinkState, reason: str) -> None:
        pass

    def emit(self, record: Any) -> None:
        pass

    def tick(self, now: float) -> Tick:
        if self.next >= len(self.ticks) or self.mismatch:
            # Past the log (the runner stops at the time limit it was given) or after a parting:
            # hold still, and the path is cut there.
            return Tick(now, -1, "mobility", [0.0] * 4, [0.0] * 4, None, 0, "safe-stop")
        tick = self.ticks[self.next]
        if abs(tick.t - now) > TIME_TOLERANCE_S:
            self.mismatch = f"tick {tick.tick} is at {tick.t:.3f} s in the log, {now:.3f} s on replay"
            self.parted_at = self.next
            return self.tick(now)
        self.next += 1
        return tick

    def actuation(self, tick: Tick) -> Any:
        from trackd.core.actuation import Actuation
        from trackd.core.arbiter import Decision

        # As trackd.core.controller.Controller.actuation: a stop holds, anything else drives.
        if Decision(tick.applied, tick.source).stopped:
            return Actuation(0, 0, None, True)
        action = self.primitives.decode(tick.applied)
        v_left, v_right = action.motors()
        return Actuation(v_left, v_right, action.arm, False)


#: (default, highest) rate_hz of each stream, as trackd.config's [imu], [sonar] and [tick] take them:
#: a header's rate beyond them is not one a run of this trackd had, and is not replayed.
RATES = {"imu": (30.0, 1000.0), "sonar": (20.0, 100.0), "tick": (10.0, 100.0)}
#: A replay steps the world once per sample and tick it makes, about as many as the log holds:
#: more than this many per logged record (plus :data:`SPARE_STEPS`) and the header's rates or the
#: records' times are not this run's. So a replay costs at most a multiple of reading the log.
STEPS_PER_RECORD = 4
SPARE_STEPS = 10_000


class _NotReplayable(Exception):
    pass


def _rate(config: dict[str, Any], section: str) -> float:
    default, highest = RATES[section]
    table = config.get(section)
    value = table.get("rate_hz", default) if isinstance(table, dict) else default
    if type(value) not in (int, float) or not 0 < value <= highest:
        raise _NotReplayable(f"the header's {section} rate_hz {_short(value)} is outside (0, {highest:g}] Hz")
    return float(value)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 24 else text[:21] + "..."


def replay_path(header: dict[str, Any], records: list[Record], primitives: Any) -> ReplayedPath | None:
    """The path of a simulated run (None when the log is not one: no course description)."""
    from trackd.errors import TrackdError
    from trackd.sim.course import parse_course
    from trackd.sim.lockstep import LockstepRunner
    from trackd.sim.world import SimWorld

    description, seed = header.get("course"), header.get("seed")
    if not isinstance(description, dict) or not isinstance(seed, int):
        return None
    try:
        course = parse_course(description, "header.course")
    except TrackdError as exc:
        return ReplayedPath(note=f"no path: the header's course does not load ({exc})")
    config = header.get("config") if isinstance(header.get("config"), dict) else {}
    ticks = [r for r in records if isinstance(r, Tick)]
    try:
        imu_hz, sonar_hz, tick_hz = _rate(config, "imu"), _rate(config, "sonar"), _rate(config, "tick")
        # Up to the log's last record (its sim-outcome event, which may come after the last tick).
        limit = max(r.t for r in records) + 0.5 / tick_hz if ticks else 0.0
        steps = max(limit, 0.0) * (imu_hz + sonar_hz + tick_hz)
        if steps > STEPS_PER_RECORD * len(records) + SPARE_STEPS:
            raise _NotReplayable(f"replaying to {limit:.3g} s at these rates takes {steps:.3g} steps, far more than "
                                 f"the log's {len(records)} records: its times or rates are not one run's")
    except _NotReplayable as exc:
        return ReplayedPath(note=f"no path: {exc}")
    world = SimWorld(course, seed, primitives=primitives)
    controller = _LoggedTicks(ticks, primitives)
    runner = LockstepRunner(world, controller, imu_hz=imu_hz,  # type: ignore[arg-type]
                            sonar_hz=sonar_hz, tick_hz=tick_hz, trace=True)
    try:
        result = runner.run(max_time_s=limit)
    except Exception as exc:  # a course or world this version cannot drive: say so, show the rest
        return ReplayedPath(note=f"no path: the simulator could not replay this run ({type(exc).__name__}: {exc})")
    trace = result.trace[: controller.parted_at]
    note = ""
    if controller.mismatch:
        note = f"path replayed up to {trace[-1].t:.2f} s: {controller.mismatch}" if trace else \
            f"no path: {controller.mismatch}"
    elif controller.next < len(ticks):
        note = (f"the replayed run ended ({result.outcome}) at {result.time_s:.2f} s, before the log's last tick "
                f"at {ticks[-1].t:.2f} s: the path is approximate")
    else:
        outcome = next((r for r in records if isinstance(r, Event) and r.kind == "sim-outcome"), None)
        logged = outcome.data.get("outcome") if outcome is not None and isinstance(outcome.data, dict) else None
        if logged is not None and logged != "timeout" and world.outcome != logged:
            note = f"replay ended {world.outcome or 'without an outcome'}, the log says {logged}: the path is approximate"
    path = ReplayedPath(note=note)
    for p in trace:
        path.t.append(p.t)
        path.x.append(p.x)
        path.y.append(p.y)
        path.yaw_deg.append(p.yaw_deg)
    return path
