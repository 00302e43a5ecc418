"""A lockstep run on the wall clock, for a person at the sticks (``trackd sim record --driver keyboard``).

Lockstep is the daemon on another clock (docs/plugins.md, "One program"); this is the same
lockstep on the daemon's clock. :class:`RealTimeLoop` has the surface of
:class:`~trackd.sim.virtual_time.VirtualTimeLoop` that the runner and the assembly use (``spawn``,
``crashes``, ``next_due``, ``run_until``, ``cancel_all``), but it is an ordinary selector loop: a
teleop plugin's reader on its terminal or its pad (``add_reader``, ``run_in_executor``) works as
in the daemon, and :meth:`RealTimeLoop.run_until` returns only once the wall clock has reached
the instant it was asked for. :func:`pace` puts a timer on every tick instant, so the runner
waits there for the wall clock: each tick reads the sticks at its own moment, as the daemon's
10 Hz tick does.

The run's clock (``loop.time()``, which is also the plugins' ``context.clock``) stands at 0 until
:meth:`RealTimeLoop.start_clock`: the person reads the key map and takes the sticks, then the
course starts.
"""

from __future__ import annotations

import asyncio
import heapq
import math
import selectors
import time
from collections.abc import Callable
from typing import Any

from trackd.sim.loop_tasks import KeepsTasks

#: Longest wait on the terminal or the pad at once, so that a loop waiting on nothing but a key
#: still looks at its clock (and at a Ctrl-C) this often.
WAIT_CAP_S = 0.05


class _CappedSelector(selectors.DefaultSelector):  # type: ignore[misc,valid-type]
    def select(self, timeout: float | None = None) -> list[Any]:
        return super().select(WAIT_CAP_S if timeout is None else min(timeout, WAIT_CAP_S))


class RealTimeLoop(KeepsTasks, asyncio.SelectorEventLoop):
    def __init__(self) -> None:
        super().__init__(_CappedSelector())
        self._started: float | None = None
        self._init_tasks()

    def time(self) -> float:
        """Seconds since :meth:`start_clock` (0 until then)."""
        return 0.0 if self._started is None else time.monotonic() - self._started

    def start_clock(self) -> None:
        if self._started is None:
            self._started = time.monotonic()

    @property
    def started(self) -> bool:
        return self._started is not None

    def next_due(self) -> float:
        """When the next callback is due: now if one is ready, inf if nothing is scheduled."""
        return self.time() if self._ready else self._next_timer()

    def _next_timer(self) -> float:
        while self._scheduled and self._scheduled[0]._cancelled:
            self._timer_cancelled_count -= 1
            heapq.heappop(self._scheduled)._scheduled = False
        return self._scheduled[0]._when if self._scheduled else math.inf

    def run_until(self, t: float) -> None:
        """Serve the terminal, the pad and the timers until the wall clock reaches ``t``, then
        run whatever is due by then."""
        with self._running():
            while self._ready or self.time() < t or self._next_timer() <= t:
                self._run_once()

    def serve_until(self, done: Callable[[], bool]) -> None:
        """Serve the loop (the clock standing at 0 before the start) until ``done()``."""
        with self._running():
            while not done():
                self._run_once()

    def cancel_all(self) -> None:
        """Cancel every task and let each run its cleanup (a teleop restores its terminal)."""
        tasks = [t for t in asyncio.all_tasks(self) if not t.done()]
        for task in tasks:
            task.cancel()
        with self._running():
            for _ in range(100):
                if all(t.done() for t in tasks) and not self._ready:
                    break
                self._run_once()


async def pace(loop: RealTimeLoop, tick_hz: float) -> None:
    """A timer at each tick instant k / tick_hz, the very instants the runner ticks at: there the
    runner runs the loop up to the instant (waiting for the wall clock) before it ticks."""
    k = 1
    while True:
        woke = loop.create_future()
        loop.call_at(k / tick_hz, woke.set_result, None)
        await woke
        k += 1


# -- what the person at the sticks sees ------------------------------------------------------------

#: Seconds between redraws of the driving line.
VIEW_PERIOD_S = 0.2
STRIP = 11


def drive_line(world: Any, controller: Any, primitives: Any, started: bool = True) -> str:
    """One line of what a driver needs and cannot see: the time against the limit, how far along
    the corridor the robot is and where across it (``|...o...|``, left on the left), its heading,
    the wall ahead, the next feature, the mode and what drove the last tick."""
    r, course = world.robot, world.course
    half = course.corridor_width_m / 2
    across = max(0, min(STRIP - 1, round((half - r.y) / (2 * half) * (STRIP - 1))))
    strip = "|" + "".join("o" if i == across else "." for i in range(STRIP)) + "|"
    yaw = r.yaw_deg
    heading = "straight" if abs(yaw) < 2.5 else f"{'left' if yaw > 0 else 'right'} {abs(yaw):.0f}°"
    parts = [f"{world.time_s:5.1f}/{course.time_limit_s:g} s", f"x {r.x:4.1f}/{course.length_m:g} m", strip,
             heading, f"wall {max(0.0, world.front_distance_cm()):4.0f} cm"]
    ahead = [f for f in course.features if f.x_m > r.x]
    if ahead:
        f = min(ahead, key=lambda f: f.x_m)
        side = "" if f.side == "both" else f" {f.side}"
        parts.append(f"next {f.kind}{side} in {f.x_m - r.x:.1f} m")
    if r.toppled is not None:
        parts.append(f"TOPPLED {r.toppled}")
    tick = getattr(controller, "last_tick", None)
    if tick is not None:
        who = "you" if tick.source == "teleop" else tick.source
        parts.append(f"{tick.mode}: {who} {primitives.describe(tick.applied)}")
    if not started:
        parts.insert(0, "waiting:")
    return "  ".join(parts)


async def show(stream: Any, line: Callable[[], str], period_s: float = VIEW_PERIOD_S) -> None:
    """Redraw ``line()`` in place on the terminal ``stream`` every ``period_s``."""
    import os

    while True:
        try:
            text = line()
        except Exception as exc:  # noqa: BLE001 - the view must never end a recording
            text = f"(view unavailable: {type(exc).__name__}: {exc})"
        try:
            width = os.get_terminal_size(stream.fileno()).columns
        except (OSError, ValueError, AttributeError):
            width = 120
        stream.write("\r\x1b[2K" + text[: width - 1])
        stream.flush()
        await asyncio.sleep(period_s)
