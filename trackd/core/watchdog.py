"""Watchdog rules, sans-IO: which faults hold the robot in a safe stop, and when it may go again.

Every tick the controller reports what it saw; the watchdog answers with the active faults. Any
active fault means a safe stop: motors 0, arm hold, from that very tick.

Resume rules (the e-stop is not a fault here: it latches in the arbiter and never auto-resumes):

* *Data* faults — a stale IMU or sonar, the link not up — clear by themselves at the first tick
  the data flows again (``sensor_resume_after_ticks``, default 1): the staleness limit already
  is their debounce, and a robot that waits five more ticks after a 200 ms radio gap loses half a
  second of every gap. The MCU's own session is kept through such a gap (docs/protocol.md).
* *Performance* faults — a tick overrun, a hung plugin call — clear once the condition has been
  absent for ``resume_after_ticks`` consecutive ticks (default 5), so a policy that overruns now
  and then does not make the robot lurch.
* *Latched* faults — a policy that raised or returned a non-finite or unknown action, a mission
  controller or teleop source that raised — stay until an explicit resume (``trackctl resume``):
  a broken plugin does not heal, and driving on its next output is unsafe.

A plugin call that blocks the event loop itself cannot be seen from inside; there the MCU's own
dead-man timeout stops the motors, and systemd's watchdog (no WATCHDOG=1 any more) restarts us.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

IMU_STALE = "imu-stale"
SONAR_STALE = "sonar-stale"
LINK_DOWN = "link-down"
TICK_OVERRUN = "tick-overrun"
PLUGIN_HUNG = "plugin-hung"
POLICY_ERROR = "policy-error"
POLICY_INVALID = "policy-invalid"
#: A mission controller or teleop source that raised.
PLUGIN_ERROR = "plugin-error"

DATA = frozenset({IMU_STALE, SONAR_STALE, LINK_DOWN})
LATCHED = frozenset({POLICY_ERROR, POLICY_INVALID, PLUGIN_ERROR})


@dataclass(frozen=True, slots=True)
class WatchdogReport:
    faults: tuple[str, ...]
    """Active faults, sorted; empty means healthy."""
    raised: tuple[str, ...]
    """Faults that became active at this tick."""
    cleared: tuple[str, ...]
    """Faults that cleared at this tick."""
    reasons: dict[str, str]

    @property
    def healthy(self) -> bool:
        return not self.faults


@dataclass
class Watchdog:
    imu_period_s: float
    sonar_period_s: float
    tick_period_s: float
    stale_periods: float = 3.0
    tick_budget: float = 0.8
    resume_after_ticks: int = 5
    sensor_resume_after_ticks: int = 1
    _active: dict[str, str] = field(default_factory=dict)
    _healthy_for: dict[str, int] = field(default_factory=dict)
    trips: dict[str, int] = field(default_factory=dict)

    @property
    def budget_ms(self) -> float:
        return self.tick_budget * self.tick_period_s * 1000.0

    def conditions(
        self, now: float, imu_t: float, sonar_t: float, link_up: bool, latency_ms: float, link_reason: str = ""
    ) -> dict[str, str]:
        """The transient conditions present now, with a reason each."""
        found: dict[str, str] = {}
        imu_limit = self.stale_periods * self.imu_period_s
        if now - imu_t > imu_limit:
            found[IMU_STALE] = _age_reason("IMU", now - imu_t, imu_limit)
        sonar_limit = self.stale_periods * self.sonar_period_s
        if now - sonar_t > sonar_limit:
            found[SONAR_STALE] = _age_reason("sonar", now - sonar_t, sonar_limit)
        if not link_up:
            found[LINK_DOWN] = f"link not up{': ' + link_reason if link_reason else ''}"
        if latency_ms > self.budget_ms:
            found[TICK_OVERRUN] = f"policy tick took {latency_ms:.1f} ms, budget {self.budget_ms:.1f} ms"
        return found

    def update(self, present: dict[str, str]) -> WatchdogReport:
        """Fold this tick's conditions (transient and latched ones) into the active set."""
        raised, cleared = [], []
        for name, reason in present.items():
            if name not in self._active:
                raised.append(name)
                self.trips[name] = self.trips.get(name, 0) + 1
            self._active[name] = reason
            self._healthy_for[name] = 0
        for name in list(self._active):
            if name in present or name in LATCHED:
                continue
            self._healthy_for[name] = self._healthy_for.get(name, 0) + 1
            needed = self.sensor_resume_after_ticks if name in DATA else self.resume_after_ticks
            if self._healthy_for[name] >= needed:
                del self._active[name]
                del self._healthy_for[name]
                cleared.append(name)
        return WatchdogReport(tuple(sorted(self._active)), tuple(raised), tuple(cleared), dict(self._active))

    def clear(self, names: Iterable[str] | None = None) -> list[str]:
        """Explicit resume: drop latched faults (and any named ones); returns what was dropped."""
        wanted = set(LATCHED if names is None else names)
        dropped = [n for n in self._active if n in wanted]
        for name in dropped:
            del self._active[name]
            self._healthy_for.pop(name, None)
        return dropped

    def latched(self) -> list[str]:
        """The active faults only an explicit resume clears."""
        return [n for n in self._active if n in LATCHED]

    @property
    def active(self) -> dict[str, str]:
        return dict(self._active)


def _age_reason(what: str, age: float, limit: float) -> str:
    if age == float("inf"):
        return f"no {what} sample yet"
    return f"{what} sample {age * 1000:.0f} ms old, limit {limit * 1000:.0f} ms"
