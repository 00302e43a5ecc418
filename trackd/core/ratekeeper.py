"""A fixed-rate schedule with absolute deadlines, and its statistics. Sans-IO: the caller owns the clock.

Deadlines advance by whole periods from the start (``next += period``), so lateness never
accumulates the way relative sleeps (``sleep(period - elapsed)``) drift. A wake-up that comes a
whole period or more late skips the missed deadlines and counts them — it never runs a burst of
catch-up ticks, which would feed the MCU a flurry of stale commands.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

#: Period errors kept for the percentiles: a 10-minute run at 30 Hz fits.
HISTORY = 20_000


@dataclass(frozen=True, slots=True)
class Wake:
    deadline: float
    """The deadline this wake-up serves."""
    late_s: float
    """How long after its deadline the task woke (its period error)."""
    skipped: int
    """Deadlines missed entirely before this one."""
    index: int


class RateKeeper:
    def __init__(self, name: str, rate_hz: float, start: float) -> None:
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate of {name} must be a positive number, got {rate_hz!r}")
        self.name = name
        self.rate_hz = rate_hz
        self.period = 1.0 / rate_hz
        self.start = start
        self._next_index = 0
        self.ticks = 0
        self.skipped = 0
        self.overruns = 0
        self.work_s_total = 0.0
        self.work_s_max = 0.0
        self.late_s_max = 0.0
        self.last_wake = -math.inf
        self.first_wake = math.nan
        self._late: deque[float] = deque(maxlen=HISTORY)
        self._wake: Wake | None = None

    def deadline(self, index: int) -> float:
        # From the start each time, never by repeated addition: no floating-point drift either.
        # index / rate, not index * period: the very instants lockstep ticks at (3 * 0.1 is not 0.3).
        return self.start + index / self.rate_hz

    @property
    def next_deadline(self) -> float:
        return self.deadline(self._next_index)

    def delay(self, now: float) -> float:
        """Seconds to sleep before the next deadline (0 when it has passed)."""
        return max(0.0, self.next_deadline - now)

    def wake(self, now: float) -> Wake:
        """Called when the task wakes at ``now`` (at or after the next deadline)."""
        index = self._next_index
        if now >= self.deadline(index + 1):
            # Whole periods missed: serve the latest deadline that has passed, count the rest.
            latest = int(math.floor((now - self.start) / self.period))
            latest = max(latest, index + 1)
            while self.deadline(latest) > now:  # guard the floor against rounding
                latest -= 1
            skipped = latest - index
            index = latest
        else:
            skipped = 0
        deadline = self.deadline(index)
        late = max(0.0, now - deadline)
        self._next_index = index + 1
        if self.ticks == 0:
            self.first_wake = now
        self.ticks += 1
        self.skipped += skipped
        self.last_wake = now
        self._late.append(late)
        self.late_s_max = max(self.late_s_max, late)
        self._wake = Wake(deadline, late, skipped, index)
        return self._wake

    def done(self, now: float) -> bool:
        """Called when the task's work for this wake-up ends; True when it overran its period."""
        if self._wake is None:
            return False
        work = max(0.0, now - self.last_wake)
        self.work_s_total += work
        self.work_s_max = max(self.work_s_max, work)
        overran = now > self._wake.deadline + self.period
        if overran:
            self.overruns += 1
        return overran

    def stats(self, recent: int | None = None) -> dict[str, Any]:
        """Rate achieved, period error p50/p99/max (ms), skipped, overruns, work.

        ``recent``: percentiles over the last that many wake-ups only (live status asks often,
        and sorting a whole run's history each time would hold the event loop); max is all-time.
        """
        history = self._late if recent is None else itertools.islice(reversed(self._late), recent)
        late = sorted(history)
        served = self.ticks + self.skipped
        span = self.last_wake - self.first_wake
        rate = (self.ticks - 1) / span if self.ticks > 1 and span > 0 else 0.0
        return {
            "target_hz": self.rate_hz,
            "rate_hz": rate,
            "rate_error": (rate - self.rate_hz) / self.rate_hz if rate else None,
            "ticks": self.ticks,
            "skipped": self.skipped,
            "deadlines": served,
            "overruns": self.overruns,
            "period_error_ms": {
                "p50": _percentile(late, 50) * 1000,
                "p99": _percentile(late, 99) * 1000,
                "max": self.late_s_max * 1000,
            },
            "work_ms": {
                "mean": self.work_s_total / self.ticks * 1000 if self.ticks else 0.0,
                "max": self.work_s_max * 1000,
            },
        }


def _percentile(ordered: list[float], q: float) -> float:
    """Nearest-rank percentile of an ascending list (0 for none)."""
    if not ordered:
        return 0.0
    rank = max(1, math.ceil(q / 100.0 * len(ordered)))
    return ordered[rank - 1]
