"""The fixed-rate tasks' timer: never early, and the same loop on either timer."""

import asyncio
import sys
import time

import pytest

from trackd.core.ratekeeper import RateKeeper
from trackd.runtime.timer import SleepTimer, TimerFd, make_timer, run_every


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="timerfd is Linux's")
def test_the_monotonic_clock_gets_a_timerfd_and_any_other_clock_the_sleep_fallback():
    timer = make_timer(time.monotonic)
    assert isinstance(timer, TimerFd)
    timer.close()
    assert isinstance(make_timer(lambda: 0.0), SleepTimer)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="timerfd is Linux's")
async def test_a_timerfd_never_wakes_before_its_deadline():
    timer = make_timer()
    try:
        for i in range(40):
            deadline = time.monotonic() + 0.001 + (i % 5) * 0.0007
            await timer.sleep_until(deadline)
            assert time.monotonic() >= deadline
        # a deadline already past returns at once (after yielding once)
        start = time.monotonic()
        await timer.sleep_until(start - 1.0)
    finally:
        timer.close()


async def test_other_tasks_run_while_a_timer_waits():
    timer = make_timer()
    ran = []

    async def other():
        ran.append(time.monotonic())

    try:
        task = asyncio.create_task(other())
        await timer.sleep_until(time.monotonic() + 0.02)
        await task
        assert ran
    finally:
        timer.close()


async def test_run_every_serves_each_deadline_and_stops_when_asked():
    keeper = RateKeeper("t", 200.0, time.monotonic())
    calls = []

    async def work(now):
        calls.append(now)

    await run_every(keeper, work, running=lambda: len(calls) < 20)
    assert len(calls) == 20 and keeper.ticks == 20
    assert all(b > a for a, b in zip(calls, calls[1:]))
    assert all(now >= keeper.start for now in calls)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="timerfd is Linux's")
async def test_a_timer_armed_early_spins_to_the_deadline_and_never_wakes_before_it():
    timer = make_timer()
    try:
        for _ in range(20):
            deadline = time.monotonic() + 0.003
            await timer.sleep_until(deadline, spin_s=0.001)
            assert time.monotonic() >= deadline
    finally:
        timer.close()
