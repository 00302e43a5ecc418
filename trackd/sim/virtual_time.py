"""An asyncio event loop on virtual time, for the plugins of a lockstep run.

Lockstep builds a run's parts with the daemon's assembly — async factories are awaited here —
and runs the coroutines the daemon would run as tasks (a sensor plugin's ``run(sink)``, a teleop
source's ``run()``, whatever a plugin spawns) on this loop. Its clock is the run's virtual time:

- time stands still while callbacks run, and moves only when :meth:`VirtualTimeLoop.run_until`
  moves it, to each timer's own instant in turn, so ``asyncio.sleep(period)`` wakes exactly a
  period later and a sample stamped with ``loop.time()`` (or ``context.clock()``) carries the
  virtual instant it was taken at;
- callbacks due at one instant run in the order they were scheduled (asyncio's own heap leaves
  that order open), so a run never depends on how a heap breaks ties;
- what a plugin hands to ``run_in_executor`` (blocking device I/O, on the daemon's threads) runs
  inline: the virtual clock stands still while it runs, so a run stays a pure function of its
  course, seed and configuration.

There are no file descriptors to wait on: a coroutine that waits on anything but time (a socket,
a device) waits forever here, which is what a device that is not there does.
"""

from __future__ import annotations

import asyncio
import heapq
import math
from collections.abc import Callable
from typing import Any, TypeVar

from trackd.sim.loop_tasks import KeepsTasks

T = TypeVar("T")


class NothingToWaitFor(RuntimeError):
    """Every coroutine on the loop waits on something other than time: nothing can wake them."""


class _TimeSelector:
    """The selector of a loop with nothing to poll: waiting ``timeout`` is moving the clock."""

    def __init__(self, loop: VirtualTimeLoop) -> None:
        self.loop = loop

    def select(self, timeout: float | None) -> list[Any]:
        if timeout is None:
            raise NothingToWaitFor("virtual-time loop: nothing is scheduled and nothing can wake it")
        self.loop._now += timeout
        return []

    def close(self) -> None:
        pass


class _OrderedTimer(asyncio.TimerHandle):
    """A timer that sorts by (time, order scheduled)."""

    __slots__ = ("_order",)

    def __init__(self, order: int, when: float, callback: Callable[..., object], args: tuple[Any, ...],
                 loop: asyncio.AbstractEventLoop, context: Any = None) -> None:
        super().__init__(when, callback, args, loop, context)
        self._order = order

    def __lt__(self, other: object) -> bool:
        if isinstance(other, _OrderedTimer):
            return (self._when, self._order) < (other._when, other._order)
        return super().__lt__(other)


class VirtualTimeLoop(KeepsTasks, asyncio.BaseEventLoop):
    def __init__(self, start: float = 0.0) -> None:
        super().__init__()
        self._now = start
        self._selector = _TimeSelector(self)
        self._clock_resolution = 1e-9
        self._init_tasks()
        self._scheduled_count = 0

    def time(self) -> float:
        return self._now

    def call_at(self, when: float, callback: Callable[..., object], *args: Any,
                context: Any = None) -> asyncio.TimerHandle:
        self._check_closed()
        self._scheduled_count += 1
        timer = _OrderedTimer(self._scheduled_count, when, callback, args, self, context)
        heapq.heappush(self._scheduled, timer)
        timer._scheduled = True
        return timer

    def _process_events(self, event_list: list[Any]) -> None:
        pass

    def _write_to_self(self) -> None:
        pass  # call_soon_threadsafe: nothing to wake, the callback is in the ready queue

    def run_in_executor(self, executor: Any, func: Callable[..., T], *args: Any) -> asyncio.Future[T]:
        """``func(*args)`` now, inline: the clock stands still while it runs."""
        future: asyncio.Future[T] = self.create_future()
        try:
            future.set_result(func(*args))
        except Exception as exc:
            future.set_exception(exc)
        return future

    def next_due(self) -> float:
        """When the next callback is due: now if one is ready, inf if nothing is scheduled."""
        if self._ready:
            return self._now
        while self._scheduled and self._scheduled[0]._cancelled:
            self._timer_cancelled_count -= 1
            heapq.heappop(self._scheduled)._scheduled = False
        return self._scheduled[0]._when if self._scheduled else math.inf

    def run_until(self, t: float) -> None:
        """Run every callback due by ``t``, each timer at its own instant; the clock ends at ``t``
        (or where it was, if later)."""
        with self._running():
            while self.next_due() <= t:
                self._run_once()
        self._now = max(self._now, t)

    def cancel_all(self) -> None:
        """Cancel every task on the loop and let each run its cleanup (clock standing still)."""
        tasks = [t for t in asyncio.all_tasks(self) if not t.done()]
        for task in tasks:
            task.cancel()
        with self._running():
            for _ in range(100):  # a task that absorbs cancellation gets a few more
                if not self._ready:
                    break
                self._run_once()
