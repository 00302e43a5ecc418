"""The "sim" and "serial" transports as config picks them: registration, options, a live run."""

from __future__ import annotations

import asyncio

import pytest

from trackd.config import Config
from trackd.config.settings import parse_options
from trackd.errors import ConfigErrors
from trackd.interfaces import CourseOutcome, Link, LinkState, PluginContext
from trackd.model.actions import PrimitiveTable
from trackd.plugins import get_host
from trackd.sim.mcu.world import WorldPort

from .test_pty_link import RecordingSink, until

pytestmark = pytest.mark.timeout(60)


def test_both_transports_are_registered_with_their_options():
    transports = get_host().transports()
    serial, sim = transports.get("serial"), transports.get("sim")
    options = parse_options(serial.options, {}, "link.options")
    assert (options.device, options.baud, options.silence_periods) == ("/dev/rfcomm0", 115200, 3.0)
    sim_options = parse_options(sim.options, {"course": "stationary", "faults": {"drop_rate": 0.1}}, "link.options")
    assert sim_options.faults.drop_rate == 0.1


@pytest.mark.parametrize(
    ("table", "key"),
    [({"baud": 12345}, "link.options.baud"), ({"reconnect_initial_s": 5.0, "reconnect_max_s": 1.0}, "link.options.reconnect_initial_s"),
     ({"silence_periods": 0}, "link.options.silence_periods"), ({"device": ""}, "link.options.device")],
)
def test_bad_serial_options_name_the_key(table, key):
    with pytest.raises(ConfigErrors) as info:
        parse_options(get_host().transports().get("serial").options, table, "link.options")
    assert key in str(info.value)


def test_bad_fault_rate_is_refused():
    with pytest.raises(ConfigErrors) as info:
        parse_options(get_host().transports().get("sim").options, {"faults": {"flip_rate": 2.0}}, "link.options")
    assert "link.options.faults.flip_rate" in str(info.value)


@pytest.mark.parametrize("course", ["stationary", "paper-demo"])
def test_sim_transport_shares_the_world_and_streams_over_its_pty(course):
    async def main():
        entry = get_host().transports().get("sim")
        options = parse_options(entry.options, {"course": course, "seed": 1}, "link.options")
        spawned: list[asyncio.Task] = []
        context = PluginContext(config=Config(), primitives=PrimitiveTable.default(),
                                spawn=lambda name, coro: spawned.append(asyncio.create_task(coro, name=name)) or spawned[-1])
        link = entry.factory(options, context)
        assert isinstance(link, Link)
        world = context.capability(WorldPort)
        assert link.mcu.world is world and spawned
        # The link is the run's course outcome: none yet, and never on a stationary world.
        assert context.capability(CourseOutcome) is link and link.outcome is None
        sink = RecordingSink()
        task = asyncio.create_task(link.run(sink))
        try:
            await until(lambda: link.state is LinkState.UP and len(sink.imu) >= 3, 20)
            link.send_motors(1.0, 1.0)
            link.send_arm(0)
            assert await link.safe_stop(5.0)
            assert link.status()["sim"]["connects"] == 1
        finally:
            await link.close()
            task.cancel()
            for t in (task, *spawned):
                t.cancel()
            await asyncio.gather(task, *spawned, return_exceptions=True)

    asyncio.run(main())


def test_sim_transport_serves_its_own_mcu_without_a_runtime():
    async def main():
        entry = get_host().transports().get("sim")
        options = parse_options(entry.options, {"course": "stationary"}, "link.options")
        link = entry.factory(options, PluginContext(config=Config(), primitives=PrimitiveTable.default()))
        sink = RecordingSink()
        task = asyncio.create_task(link.run(sink))
        try:
            await until(lambda: link.state is LinkState.UP and len(sink.sonar) >= 2, 20)
        finally:
            await link.close()
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)

    asyncio.run(main())


def test_stopping_the_simulated_mcu_at_shutdown_is_a_close_not_a_device_loss():
    async def main():
        entry = get_host().transports().get("sim")
        options = parse_options(entry.options, {"course": "stationary"}, "link.options")
        spawned: list[asyncio.Task] = []
        events = []
        context = PluginContext(config=Config(), primitives=PrimitiveTable.default(), emit=events.append,
                                spawn=lambda name, coro: spawned.append(asyncio.create_task(coro, name=name)) or spawned[-1])
        link = entry.factory(options, context)
        sink = RecordingSink()
        task = asyncio.create_task(link.run(sink))
        try:
            await until(lambda: link.state is LinkState.UP, 20)
            for t in spawned:  # the runtime cancels the MCU's task first, as shutdown does
                t.cancel()
            await asyncio.gather(*spawned, return_exceptions=True)
            await until(lambda: link.state is LinkState.DOWN)
            await asyncio.sleep(0.2)
        finally:
            await link.close()
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
        downs = [reason for state, reason in sink.states if state is LinkState.DOWN]
        assert downs and all("lost" not in r and "cannot open" not in r for r in downs), downs
        assert link.counters()["device_losses"] == 0 and link.counters()["open_failures"] == 0

    asyncio.run(main())
