"""The e-stop acts as it arrives and holds; one daemon per runtime dir; plugin errors are seen."""

import asyncio
import io
import json

import pytest

from trackd import hookimpl
from trackd.errors import TrackdError
from trackd.logsetup import configure_logging
from trackd.model.records import Event, Tick
from trackd.runtime.daemon import Daemon

from .fakes import make_config
from .test_daemon import Recorder, attach_recorder, run_daemon, ticks

pytestmark = pytest.mark.timeout(60)


async def wait_for(condition, timeout=10.0):
    for _ in range(int(timeout / 0.02)):
        if condition():
            return
        await asyncio.sleep(0.02)
    raise AssertionError("condition not reached")


async def start(daemon, fake):
    task = asyncio.create_task(daemon.run())
    await wait_for(lambda: task.done() or (daemon.ready.is_set() and fake.link.moving))
    return task


async def stop(daemon, task):
    daemon.request_stop("test done")
    return await asyncio.wait_for(task, 10)


async def test_estop_stops_the_motors_before_it_returns_not_at_the_next_tick(tmp_path, host, fake):
    # A 2 Hz tick: waiting for the next tick would leave the robot driving for up to 0.5 s.
    daemon = Daemon(make_config(tmp_path, tick={"rate_hz": 2.0}), host, install_signals=False)
    task = await start(daemon, fake)
    try:
        ticks_before = daemon.controller.tick_count
        daemon.control.estop("operator")  # the control socket's call
        assert fake.link.held and fake.link.motors[-1] == (0.0, 0.0)
        assert fake.link.stops[-1][0] == "stop"
        assert daemon.controller.tick_count == ticks_before  # no tick was needed
        assert daemon.controller.arbiter.estopped
    finally:
        await stop(daemon, task)


async def test_a_teleop_estop_through_the_context_acts_at_once(tmp_path, host, fake):
    daemon = Daemon(make_config(tmp_path, tick={"rate_hz": 2.0}), host, install_signals=False)
    task = await start(daemon, fake)
    try:
        daemon.context.estop("pad PS button")
        assert fake.link.held and daemon.controller.arbiter.estop_reason == "pad PS button"
    finally:
        await stop(daemon, task)


async def test_the_stop_is_held_for_as_long_as_the_estop_lasts(tmp_path, host, fake):
    daemon = Daemon(make_config(tmp_path), host, install_signals=False)
    attach_recorder(daemon)
    task = await start(daemon, fake)
    try:
        before = len(fake.link.stops)
        daemon.control.estop("operator")
        sent = len(fake.link.motors)
        first = daemon.controller.tick_count
        await wait_for(lambda: daemon.controller.tick_count >= first + 5)
        # No motor command at all while stopped (a MotorCommand(0,0) would resume RUNNING on
        # the MCU): the link holds SafeStop instead.
        assert len(fake.link.motors) == sent and fake.link.held
        assert [what for what, _ in fake.link.stops[before:]] == ["stop"]
        daemon.control.resume()
        await wait_for(lambda: fake.link.moving)
        assert fake.link.stops[-1][0] == "release" and not fake.link.held
    finally:
        await stop(daemon, task)


async def test_an_estop_released_within_one_tick_still_reached_the_motors(tmp_path, host, fake):
    daemon = Daemon(make_config(tmp_path, tick={"rate_hz": 2.0}), host, install_signals=False)
    task = await start(daemon, fake)
    try:
        first = daemon.controller.tick_count
        daemon.control.estop("blip")
        daemon.control.resume()
        assert daemon.controller.tick_count == first
        assert ("stop" in [what for what, _ in fake.link.stops]) and fake.link.motors[-1] == (0.0, 0.0)
        await wait_for(lambda: fake.link.moving)  # and the next tick drives again
    finally:
        await stop(daemon, task)


async def test_resume_cancels_an_override_given_before_the_estop(tmp_path, host, fake):
    daemon = Daemon(make_config(tmp_path), host, install_signals=False)
    attach_recorder(daemon)
    task = await start(daemon, fake)
    try:
        daemon.control.override(3, 60.0)  # back, for a minute
        await wait_for(lambda: fake.link.motors[-1] == (-1.0, -1.0))
        daemon.control.estop("operator")
        daemon.control.resume()
        await wait_for(lambda: fake.link.motors[-1] == (1.0, 1.0))  # the policy's forward
        assert daemon.control.status()["override"] is None
    finally:
        await stop(daemon, task)


async def test_resume_with_nothing_latched_is_refused(tmp_path, host, fake):
    from trackd.ctl.protocol import Refused

    daemon = Daemon(make_config(tmp_path), host, install_signals=False)
    task = await start(daemon, fake)
    try:
        with pytest.raises(Refused, match="no e-stop is latched"):
            daemon.control.resume()
    finally:
        await stop(daemon, task)


async def test_link_health_degrades_status_and_is_in_the_tick_record(tmp_path, host, fake):
    daemon = Daemon(make_config(tmp_path), host, install_signals=False)
    attach_recorder(daemon)
    task = await start(daemon, fake)
    try:
        fake.link.health_reasons = ["MCU reports DEADMAN_STOPPED"]
        first = daemon.controller.tick_count
        await wait_for(lambda: daemon.controller.tick_count > first + 1)
        status = daemon.control.status()
        assert status["health"]["ok"] is False
        assert "link: MCU reports DEADMAN_STOPPED" in status["health"]["reasons"]
        assert "link: MCU reports DEADMAN_STOPPED" in ticks(daemon)[-1].health
        fake.link.health_reasons = []
        await wait_for(lambda: daemon.control.status()["health"]["ok"])
    finally:
        await stop(daemon, task)


async def test_a_second_daemon_on_the_same_runtime_dir_is_refused_before_it_opens_the_link(tmp_path, host, fake):
    from trackd.plugins import PluginHost

    from .fakes import FakePlugin

    first = Daemon(make_config(tmp_path), host, install_signals=False)
    task = await start(first, fake)
    try:
        other = FakePlugin()
        made = []

        class Counting:
            @hookimpl
            def trackd_register_transports(self, register):
                register("fake", lambda options, context: made.append(1) or other.link, description="test")

            @hookimpl
            def trackd_register_policies(self, register):
                register("forward", lambda options, context: other.policy, description="test")

        second_host = PluginHost()
        second_host.register(Counting(), "counting")
        second = Daemon(make_config(tmp_path), second_host, install_signals=False)
        with pytest.raises(TrackdError, match=r"another trackd \(pid \d+\) is running"):
            await second.run()
        assert made == []  # its link was never built, so the running daemon's port was never touched
        assert fake.link.moving and first.control.status()["health"]["ok"]
    finally:
        await stop(first, task)
    # and once the first has stopped, the lock is free again
    again = Daemon(make_config(tmp_path), host, install_signals=False)
    result = await run_daemon(again, lambda d: d.controller.tick_count > 2)
    assert result.ticks > 2


@pytest.fixture
def log_lines():
    stream = io.StringIO()
    configure_logging("warning", stream, json=True)
    yield lambda: [json.loads(line) for line in stream.getvalue().splitlines() if line.strip()]
    configure_logging("warning")


async def test_a_raising_policy_is_logged_once_with_its_traceback_then_counted(tmp_path, host, fake, log_lines):
    fake.policy.action = RuntimeError("weights on fire")
    daemon = Daemon(make_config(tmp_path), host, install_signals=False)
    task = asyncio.create_task(daemon.run())
    try:
        await wait_for(lambda: daemon.controller is not None and daemon.control.status().get("plugin_errors", {}).get("policy:forward", 0) >= 3)
    finally:
        await stop(daemon, task)
    raised = [line for line in log_lines() if line["event"] == "plugin raised"]
    assert len(raised) == 1
    assert raised[0]["level"] == "error" and raised[0]["plugin"] == "forward" and raised[0]["kind"] == "policy"
    assert "Traceback" in raised[0]["exception"] and "weights on fire" in raised[0]["exception"]


class BrokenSink(Recorder):
    def __init__(self):
        super().__init__()
        self.after_close = 0
        self.closed = False

    def write(self, record):
        if self.closed:
            self.after_close += 1
        super().write(record)
        if isinstance(record, Tick):
            raise OSError("disk on fire")


async def test_a_raising_sink_is_logged_once_and_shutdown_is_written_once_before_close(tmp_path, fake, log_lines):
    from trackd.plugins import PluginHost

    sinks = [BrokenSink(), Recorder()]

    class Sinks:
        @hookimpl
        def trackd_register_sinks(self, register):
            register("broken", lambda options, context: sinks[0], description="test")
            register("good", lambda options, context: sinks[1], description="test")

    host = PluginHost()
    host.register(fake, "fake-test")
    host.register(Sinks(), "sinks")
    daemon = Daemon(make_config(tmp_path, log={"sinks": ["broken", "good"]}), host, install_signals=False)
    await run_daemon(daemon, lambda d: d.controller.tick_count > 4)
    raised = [line for line in log_lines() if line["event"] == "plugin raised"]
    assert [(r["kind"], r["plugin"]) for r in raised] == [("sink", "broken")]
    for sink in sinks:
        shutdowns = [r for r in sink.records if isinstance(r, Event) and r.kind == "shutdown"]
        assert len(shutdowns) == 1
    assert sinks[0].after_close == 0


async def test_the_tick_stalled_holds_the_stop_from_the_watchdog(tmp_path, host, fake):
    daemon = Daemon(make_config(tmp_path), host, install_signals=False)
    task = await start(daemon, fake)
    try:
        # The tick task gone (as a stalled one looks to the watchdog): the watchdog stops
        # and holds the motors itself.
        await daemon.tasks.cancel({"tick"}, 1.0)
        assert not fake.link.held
        await wait_for(lambda: fake.link.held)
        assert fake.link.motors[-1] == (0.0, 0.0)
    finally:
        await stop(daemon, task)


async def test_a_safe_stop_and_an_estop_reach_the_daemons_own_log_once_each(tmp_path, host, fake, log_lines):
    daemon = Daemon(make_config(tmp_path), host, install_signals=False)
    task = await start(daemon, fake)
    try:
        daemon.control.estop("operator")
        fake.link.sending = False  # the samples stop: one safe stop, however many ticks it lasts
        first = daemon.controller.tick_count
        await wait_for(lambda: daemon.controller.tick_count > first + 5)
    finally:
        await stop(daemon, task)
    warned = [line["event"] for line in log_lines() if line.get("level") == "warning"]
    after = warned[warned.index("estop"):]  # the start-up wait for samples is a safe stop too
    assert after.count("estop") == 1 and after.count("safe-stop") == 1


async def test_the_start_up_wait_for_samples_is_not_journaled_as_a_safe_stop(tmp_path, host, fake, log_lines):
    daemon = Daemon(make_config(tmp_path), host, install_signals=False)
    task = await start(daemon, fake)
    await stop(daemon, task)
    assert not [line for line in log_lines() if line["event"] == "safe-stop"]
