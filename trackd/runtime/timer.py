"""Waking the fixed-rate tasks on time: a Linux timerfd armed at the absolute deadline.

asyncio's own timers are served by epoll_wait's timeout, which has millisecond resolution and is
rounded up, so every ``asyncio.sleep`` wakes up to 1 ms late (measured: p99 period error 1.5 ms at
20 Hz). A timerfd armed with ``TFD_TIMER_ABSTIME`` on CLOCK_MONOTONIC becomes readable at the
deadline itself (hrtimer precision), and the loop wakes at once because the fd is ready.

On a virtual machine the kernel's own wake-up is late by ~0.25 ms with a tail past 1 ms; a
timer armed ``spin_s`` early, followed by a short busy-wait to the deadline itself, takes that
tail out (measured here: p99 period jitter 2.6 ms with no margin, 0.21 ms with 0.6 ms) for about
0.3 ms of CPU per wake-up (2 % of one core for the daemon's 70 wake-ups a second).

Python 3.11 has no ``os.timerfd_create`` (3.13 does), so the two calls go through ctypes. Where
they are missing (not Linux) or the clock is not ``time.monotonic``, :func:`make_timer` gives a
:class:`SleepTimer` (plain ``asyncio.sleep``) with the same interface.
"""

from __future__ import annotations

import asyncio
import ctypes
import inspect
import math
import os
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from trackd.core.ratekeeper import RateKeeper

CLOCK_MONOTONIC = 1
TFD_TIMER_ABSTIME = 1
TFD_NONBLOCK = os.O_NONBLOCK
TFD_CLOEXEC = os.O_CLOEXEC


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


class SleepTimer:
    """``asyncio.sleep`` to a deadline of ``clock``: the portable fallback."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock

    async def sleep_until(self, deadline: float, spin_s: float = 0.0) -> None:
        await asyncio.sleep(max(0.0, deadline - self.clock()))

    def close(self) -> None:
        pass


class TimerFd:
    """One task's timerfd; :meth:`sleep_until` a deadline of ``time.monotonic``."""

    def __init__(self, libc: ctypes.CDLL) -> None:
        self._libc = libc
        fd = libc.timerfd_create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC)
        if fd < 0:
            raise OSError(ctypes.get_errno(), "timerfd_create failed")
        self.fd = fd
        self._loop: asyncio.AbstractEventLoop | None = None
        self._waiter: asyncio.Future[None] | None = None

    async def sleep_until(self, deadline: float, spin_s: float = 0.0) -> None:
        """Wake at ``deadline`` (time.monotonic); armed ``spin_s`` early and then spun to it."""
        await self._wait(deadline - spin_s)
        while time.monotonic() < deadline:
            pass

    async def _wait(self, deadline: float) -> None:
        if deadline <= time.monotonic():
            await asyncio.sleep(0)  # due already: still yield, as asyncio.sleep(0) would
            return
        loop = asyncio.get_running_loop()
        if self._loop is not loop:
            self._loop = loop
            loop.add_reader(self.fd, self._on_expired)
        frac, whole = math.modf(deadline)
        spec = _Itimerspec(_Timespec(0, 0), _Timespec(int(whole), int(frac * 1e9)))
        if self._libc.timerfd_settime(self.fd, TFD_TIMER_ABSTIME, ctypes.byref(spec), None) != 0:
            raise OSError(ctypes.get_errno(), "timerfd_settime failed")
        self._waiter = loop.create_future()
        try:
            await self._waiter
        finally:
            self._waiter = None

    def _on_expired(self) -> None:
        try:
            os.read(self.fd, 8)  # the expiry count; reading re-arms readiness
        except BlockingIOError:
            return
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    def close(self) -> None:
        if self._loop is not None and not self._loop.is_closed():
            self._loop.remove_reader(self.fd)
        os.close(self.fd)


def _libc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.timerfd_create.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.timerfd_settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
        return libc
    except (OSError, AttributeError):
        return None


def make_timer(clock: Callable[[], float] = time.monotonic) -> TimerFd | SleepTimer:
    """A timerfd when the clock is the kernel's CLOCK_MONOTONIC and Linux has timerfd."""
    if clock is time.monotonic:
        libc = _libc()
        if libc is not None:
            try:
                return TimerFd(libc)
            except OSError:
                pass
    return SleepTimer(clock)


async def run_every(
    keeper: RateKeeper,
    work: Callable[[float], object],
    *,
    clock: Callable[[], float] = time.monotonic,
    running: Callable[[], bool] = lambda: True,
    spin_s: float = 0.0,
) -> None:
    """Call ``work(now)`` (awaited when it returns an awaitable) at the keeper's deadlines, while
    ``running()``; the keeper records each wake-up's lateness and each overrun. ``spin_s``: how
    early the timer is armed, to busy-wait the rest (:class:`TimerFd`)."""
    timer = make_timer(clock)
    try:
        while running():
            await timer.sleep_until(clock() + keeper.delay(clock()), spin_s)
            now = clock()
            keeper.wake(now)
            result = work(now)
            if inspect.isawaitable(result):
                await result
            keeper.done(clock())
    finally:
        timer.close()
