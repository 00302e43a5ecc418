"""The daemon against the simulated MCU on a pty (transport "sim", a stationary world): what the
MCU applied is what counts."""

import asyncio

import pytest

from trackd.runtime.daemon import Daemon
from trackd.sim.mcu.world import WorldPort

from .fakes import make_config

pytestmark = pytest.mark.timeout(60)


def sim_config(tmp_path):
    return make_config(tmp_path, link={"transport": "sim", "options": {"course": "stationary"}})


async def wait_for(condition, timeout=10.0):
    for _ in range(int(timeout / 0.02)):
        if condition():
            return
        await asyncio.sleep(0.02)
    raise AssertionError("condition not reached")


async def test_faults_stop_the_simulated_mcu_and_shutdown_leaves_it_stopped(tmp_path, host, fake):
    daemon = Daemon(sim_config(tmp_path), host, install_signals=False)
    task = asyncio.create_task(daemon.run())
    try:
        await wait_for(lambda: daemon.ready.is_set())
        world = daemon.context.capability(WorldPort)
        await wait_for(lambda: world.motors == (1.0, 1.0))  # the policy drives forward

        # A policy returning garbage: the MCU's motors are 0 within one tick (plus the wire).
        fake.policy.action = 999
        ticks_before = daemon.controller.tick_count
        await wait_for(lambda: world.motors == (0.0, 0.0))
        assert daemon.controller.tick_count <= ticks_before + 2
        fake.policy.action = 5
        daemon.control.resume()
        await wait_for(lambda: world.motors == (1.0, 1.0))

        # The IMU goes silent: stale after 3 periods, stopped at the next tick.
        world.imu_silent = True
        await wait_for(lambda: world.motors == (0.0, 0.0))
        assert "imu-stale" in daemon.controller.watchdog.active
        world.imu_silent = False
        await wait_for(lambda: world.motors == (1.0, 1.0))  # auto-resume once healthy
    finally:
        daemon.request_stop("test")
        result = await asyncio.wait_for(task, 15)
    assert world.motors == (0.0, 0.0)
    assert result.safe_stop_acked is True
    assert all(stage.ok for stage in result.stages), result.stages
