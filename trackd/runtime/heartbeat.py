"""The daemon's own liveness: stalled loops, and what systemd hears (WATCHDOG=1, STATUS=).

WATCHDOG=1 says "this process works". Faults the daemon handles itself (a stale sensor, the link
down) keep it coming; a stalled control loop or a hung plugin call stops it, so that systemd
restarts a daemon that can no longer act.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from trackd.core.ratekeeper import RateKeeper
from trackd.runtime.notify import Notifier

#: A loop is stalled once this many of its periods have passed without a wake-up.
STALL_PERIODS = 3


def stalled_loops(keepers: Mapping[str, RateKeeper], now: float, names: tuple[str, ...] = ("tick",)) -> list[str]:
    return [
        name
        for name in names
        if now - max(keepers[name].last_wake, keepers[name].start) > STALL_PERIODS * keepers[name].period
    ]


def status_text(controller: Any) -> str:
    """The one-line STATUS= systemd shows (``systemctl status trackd``)."""
    if controller is None:
        return "starting"
    faults = ",".join([*controller.watchdog.active, *(["link-degraded"] if controller.link_health else [])])
    estop = " E-STOP" if controller.arbiter.estopped else ""
    return f"{controller.mode} link={controller.link_state.value} {faults or 'healthy'}{estop}"


class SystemdHeartbeat:
    def __init__(self, notifier: Notifier) -> None:
        self.notifier = notifier
        self._last_ping = -float("inf")
        self._status_line = ""

    def beat(self, now: float, *, working: bool, status: str) -> None:
        """WATCHDOG=1 at most once a second (or the unit's interval) while ``working``; STATUS=
        whenever the line changes."""
        interval = self.notifier.watchdog_interval_s()
        if interval is not None and working and now - self._last_ping >= min(interval, 1.0):
            self.notifier.watchdog()
            self._last_ping = now
        if status != self._status_line:
            self._status_line = status
            self.notifier.status(status)
