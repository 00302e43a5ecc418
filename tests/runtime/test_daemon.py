import asyncio
import os
import signal
import socket

import pytest

from trackd import hookimpl
from trackd.errors import TrackdError
from trackd.model.records import Event, Tick
from trackd.runtime.daemon import Daemon
from trackd.runtime.notify import Notifier

from .fakes import make_config

pytestmark = pytest.mark.timeout(60)


class Recorder:
    def __init__(self):
        self.records = []

    def open(self, header):
        self.header = header

    def write(self, record):
        self.records.append(record)

    def stats(self):
        return {"path": None, "written": len(self.records)}

    async def run(self):
        await asyncio.Event().wait()

    async def close(self):
        self.closed = True


async def run_daemon(daemon, until, timeout=10.0):
    """Run the daemon until ``until(daemon)`` holds (checked every 50 ms), then stop it."""
    task = asyncio.create_task(daemon.run())
    try:
        for _ in range(int(timeout / 0.05)):
            await asyncio.sleep(0.05)
            if task.done() or (daemon.ready.is_set() and until(daemon)):
                break
        else:
            raise AssertionError("condition not reached")
        daemon.request_stop("test done")
        return await asyncio.wait_for(task, timeout)
    finally:
        if not task.done():
            task.cancel()


def ticks(daemon):
    return [e for e in daemon._test_records if isinstance(e, Tick)]


def attach_recorder(daemon):
    recorder = Recorder()
    daemon._test_records = recorder.records
    original = daemon._emit

    def emit(record):
        recorder.records.append(record)
        original(record)

    daemon._emit = emit
    return recorder


async def test_daemon_drives_then_shuts_down_with_the_mcu_stopped(tmp_path, host, fake):
    daemon = Daemon(make_config(tmp_path), host, install_signals=False)
    attach_recorder(daemon)
    result = await run_daemon(daemon, lambda d: fake.link.moving and d.controller.tick_count > 8)
    assert result.ready_after_s is not None
    assert result.sources.get("policy", 0) > 0
    assert fake.link.motors[-1] == (0.0, 0.0) and not fake.link.moving
    assert fake.link.closed and result.safe_stop_acked is True
    names = [s.name for s in result.stages]
    assert names == ["halt loops", "safe stop", "cancel tasks", "close link"]
    assert all(s.ok for s in result.stages), result.stages
    assert set(result.tasks) == {"tick", "watchdog"}  # samples reach the controller on arrival
    assert result.tasks["tick"]["ticks"] >= 8
    driving = [t for t in ticks(daemon) if t.source == "policy"]
    assert driving and driving[-1].applied == 5 and len(driving[-1].obs) == 4


async def test_policies_are_closed_last_and_a_failing_close_does_not_stop_the_shutdown(tmp_path, host, fake):
    closed = []

    def close():
        closed.append(fake.link.closed)
        raise RuntimeError("helper thread already gone")

    fake.policy.close = close
    daemon = Daemon(make_config(tmp_path), host, install_signals=False)
    result = await run_daemon(daemon, lambda d: d.controller.tick_count > 3)
    assert closed == [True]  # once, after the link was closed (no more policy calls can come)
    stage = [s for s in result.stages if s.name == "close policy mobility"]
    assert len(stage) == 1 and not stage[0].ok and "helper thread already gone" in stage[0].detail
    assert fake.link.motors[-1] == (0.0, 0.0) and result.safe_stop_acked is True


async def test_policy_fault_stops_the_mcu_within_one_tick(tmp_path, host, fake):
    daemon = Daemon(make_config(tmp_path), host, install_signals=False)
    attach_recorder(daemon)
    task = asyncio.create_task(daemon.run())
    try:
        while not (daemon.ready.is_set() and fake.link.moving):
            await asyncio.sleep(0.02)
        fake.policy.action = float("nan")
        first = daemon.controller.tick_count
        while daemon.controller.tick_count < first + 2:
            await asyncio.sleep(0.02)
        assert not fake.link.moving
        stopped = [t for t in ticks(daemon) if t.tick > first and "policy-invalid" in t.health]
        assert stopped and stopped[0].tick <= first + 1
        assert fake.link.held  # the MCU is held in SAFE_STOPPED, not just sent motors 0
    finally:
        daemon.request_stop("test")
        await asyncio.wait_for(task, 10)


async def test_sensor_silence_and_a_hung_policy_stop_the_mcu(tmp_path, host, fake):
    config = make_config(tmp_path, watchdog={"hang_timeout_s": 0.3})
    daemon = Daemon(config, host, install_signals=False)
    attach_recorder(daemon)
    task = asyncio.create_task(daemon.run())
    try:
        while not (daemon.ready.is_set() and fake.link.moving):
            await asyncio.sleep(0.02)
        fake.link.sending = False
        while fake.link.moving:
            await asyncio.sleep(0.02)
        assert {"imu-stale", "sonar-stale"} & set(daemon.controller.watchdog.active)
        fake.link.sending = True
        while not fake.link.moving:  # auto-resume after healthy ticks
            await asyncio.sleep(0.02)
        fake.policy.delay_s = 0.6
        while fake.link.moving:
            await asyncio.sleep(0.02)
        while "plugin-hung" not in daemon.controller.watchdog.active:
            await asyncio.sleep(0.02)
        kinds = {e.data.get("fault") for e in daemon._test_records if isinstance(e, Event) and e.kind == "fault"}
        assert {"tick-overrun", "plugin-hung"} <= kinds
    finally:
        fake.policy.delay_s = 0.0
        daemon.request_stop("test")
        await asyncio.wait_for(task, 10)
    assert fake.link.motors[-1] == (0.0, 0.0)


async def test_sigterm_stages_the_shutdown_and_a_second_signal_does_not_reenter(tmp_path, host, fake):
    daemon = Daemon(make_config(tmp_path), host)
    task = asyncio.create_task(daemon.run())
    while not daemon.ready.is_set():
        await asyncio.sleep(0.02)
    os.kill(os.getpid(), signal.SIGTERM)
    await asyncio.sleep(0)
    os.kill(os.getpid(), signal.SIGINT)
    result = await asyncio.wait_for(task, 10)
    assert result.reason == "SIGTERM received"
    assert [s.name for s in result.stages].count("safe stop") == 1
    assert fake.link.motors[-1] == (0.0, 0.0) and fake.link.closed


async def test_sd_notify_ready_watchdog_stopping_on_a_real_socket(tmp_path, host, fake):
    path = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(path)
    server.setblocking(False)
    notifier = Notifier(environ={"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"})
    daemon = Daemon(make_config(tmp_path), host, notifier=notifier, install_signals=False)
    await run_daemon(daemon, lambda d: d.controller.tick_count > 5)
    messages = []
    while True:
        try:
            messages.append(server.recv(4096).decode())
        except BlockingIOError:
            break
    server.close()
    joined = "\n".join(messages)
    assert messages[0].startswith("STATUS=starting")
    ready = [m for m in messages if "READY=1" in m]
    assert len(ready) == 1 and f"MAINPID={os.getpid()}" in ready[0]
    assert "WATCHDOG=1" in joined
    assert messages.index(ready[0]) < next(i for i, m in enumerate(messages) if "WATCHDOG=1" in m)
    assert "STOPPING=1" in messages[-1]


async def test_crashed_task_stops_the_daemon_and_the_motors(tmp_path, host, fake):
    daemon = Daemon(make_config(tmp_path), host, install_signals=False)

    async def boom():
        raise RuntimeError("reader died")

    task = asyncio.create_task(daemon.run())
    while not (daemon.ready.is_set() and fake.link.moving):
        await asyncio.sleep(0.02)
    daemon.tasks.spawn("plugin-task", boom())
    result = await asyncio.wait_for(task, 10)
    assert "plugin-task crashed" in result.reason
    assert fake.link.motors[-1] == (0.0, 0.0)


async def test_unknown_plugin_fails_start_with_one_line_and_nothing_left_running(tmp_path, host):
    config = make_config(tmp_path, link={"transport": "nope"})
    with pytest.raises(TrackdError, match="unknown transport 'nope'"):
        await Daemon(config, host, install_signals=False).run()


async def test_duration_ends_the_run(tmp_path, host, fake):
    result = await asyncio.wait_for(Daemon(make_config(tmp_path), host, duration_s=0.8, install_signals=False).run(), 10)
    assert result.reason.startswith("duration")
    assert not fake.link.moving


async def test_control_target_surface(tmp_path, host, fake):
    daemon = Daemon(make_config(tmp_path), host, install_signals=False)
    task = asyncio.create_task(daemon.run())
    try:
        while not (daemon.ready.is_set() and fake.link.moving):
            await asyncio.sleep(0.02)
        status = daemon.control.status()
        assert status["health"]["ok"] is True and status["link"]["state"] == "up"
        assert status["tasks"]["tick"]["target_hz"] == 10.0
        daemon.control.estop("test e-stop")
        while fake.link.moving:
            await asyncio.sleep(0.02)
        assert daemon.control.status()["estop"] == {"latched": True, "reason": "test e-stop"}
        daemon.control.resume()
        daemon.control.override(14, 5.0)
        while daemon.control.status()["action"]["source"] != "override":
            await asyncio.sleep(0.02)
        with pytest.raises(TrackdError):
            daemon.control.override(450, 1.0)
        with pytest.raises(TrackdError):
            daemon.control.set_mode("fly")
        daemon.control.set_mode("hold")
        daemon.control.mark("checkpoint")
    finally:
        daemon.request_stop("test")
        await asyncio.wait_for(task, 10)


async def test_trackctl_reaches_the_daemon_over_its_socket(tmp_path, host, fake):
    from trackd.ctl.client import ControlClient

    sock = tmp_path / "run" / "ctl.sock"
    config = make_config(tmp_path, control={"socket": str(sock), "group": ""})
    daemon = Daemon(config, host, install_signals=False)
    task = asyncio.create_task(daemon.run())
    try:
        while not (daemon.ready.is_set() and fake.link.moving):
            await asyncio.sleep(0.02)

        def operator():
            with ControlClient(str(sock)) as client:
                status = client.request("status")
                client.request("estop", {"reason": "from trackctl"})
                return status

        status = await asyncio.to_thread(operator)
        assert status["link"]["state"] == "up" and status["mission_mode"] == "mobility"
        while fake.link.moving:
            await asyncio.sleep(0.02)
        assert daemon.controller.arbiter.estop_reason == "from trackctl"
    finally:
        daemon.request_stop("test")
        await asyncio.wait_for(task, 10)
    assert not sock.exists()


async def test_every_shutdown_stage_is_bounded_even_when_the_link_hangs(tmp_path, host, fake):
    async def never(*args):
        await asyncio.Event().wait()

    fake.link.safe_stop = never
    fake.link.close = never
    config = make_config(tmp_path, daemon={"shutdown_stage_s": 0.3, "safe_stop_timeout_s": 0.2})
    daemon = Daemon(config, host, install_signals=False)
    task = asyncio.create_task(daemon.run())
    while not (daemon.ready.is_set() and fake.link.moving):
        await asyncio.sleep(0.02)
    daemon.request_stop("test")
    result = await asyncio.wait_for(task, 10)
    stages = {s.name: s for s in result.stages}
    assert not stages["safe stop"].ok and "timed out" in stages["safe stop"].detail
    assert not stages["close link"].ok
    assert result.safe_stop_acked is False
    assert fake.link.motors[-1] == (0.0, 0.0)  # zeroed before the acknowledged stop was tried


async def test_a_plugin_failing_at_start_closes_the_link_already_built(tmp_path, host, fake):
    config = make_config(tmp_path, policies={"mobility": {"plugin": "forward"}, "manipulation": {"plugin": "broken"}})

    class BrokenPolicyPlugin:
        @hookimpl
        def trackd_register_policies(self, register):
            def factory(options, context):
                raise RuntimeError("model file truncated")

            register("broken", factory)

    host.register(BrokenPolicyPlugin(), "broken-test")
    with pytest.raises(TrackdError, match="policy 'broken' failed to start: RuntimeError: model file truncated"):
        await Daemon(config, host, install_signals=False).run()
    assert fake.link.closed


async def test_status_names_the_log_file_of_the_sink_that_writes_one_and_plugins_get_the_control(tmp_path, host, fake):
    # The web view listed first writes no file: status still names the msgpack log's.
    import socket as _socket

    with _socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    config = make_config(tmp_path, control={"socket": "", "group": ""}, log={"sinks": ["web", "msgpack"],
                                        "options": {"web": {"port": port}, "msgpack": {"directory": str(tmp_path / "logs")}}})
    daemon = Daemon(config, host, install_signals=False)
    task = asyncio.create_task(daemon.run())
    try:
        while not (daemon.ready.is_set() and fake.link.moving):
            await asyncio.sleep(0.02)
        assert daemon.context.control is daemon.control
        log = daemon.control.status()["log"]
        assert log["file"] and str(log["file"]).endswith(".tdlog") and str(tmp_path / "logs") in str(log["file"])
    finally:
        daemon.request_stop("test over")
        await asyncio.wait_for(task, 10)
