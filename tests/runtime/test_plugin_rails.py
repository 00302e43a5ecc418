"""Rails for plugin authors at run time, each one line or a counted, visible status: a frame sink
that cannot open refuses the start; one whose writes keep failing is a health warning while the
robot drives on; a factory returning an object without the methods its kind needs is refused."""

from __future__ import annotations

import asyncio

import pytest

from trackd import hookimpl
from trackd.ctl.render import render_status
from trackd.errors import TrackdError
from trackd.runtime.daemon import Daemon
from trackd.runtime.frame_sinks import WARN_AFTER

from .fakes import make_config

pytestmark = pytest.mark.timeout(60)


class Sink:
    def __init__(self, fail_open: bool = False) -> None:
        self.fail_open = fail_open
        self.fail_writes = False
        self.written = 0
        self.closed = False

    def open(self, header):
        if self.fail_open:
            raise PermissionError("[Errno 13] Permission denied: '/var/log/trackd'")

    def write(self, record):
        if self.fail_writes:
            raise OSError(28, "No space left on device")
        self.written += 1

    def stats(self):
        return {"path": None, "written": self.written}

    async def run(self):
        await asyncio.Event().wait()

    async def close(self):
        self.closed = True


def with_sinks(host, **sinks):
    class SinkPlugin:
        @hookimpl
        def trackd_register_sinks(self, register):
            for name, sink in sinks.items():
                register(name, lambda options, context, sink=sink: sink)

    host.register(SinkPlugin(), "sinks-under-test")


async def test_a_sink_that_cannot_open_refuses_the_start_and_the_ones_before_it_are_closed(tmp_path, host, fake):
    good, bad = Sink(), Sink(fail_open=True)
    with_sinks(host, good=good, bad=bad)
    config = make_config(tmp_path, log={"sinks": ["good", "bad"]})
    with pytest.raises(TrackdError) as caught:
        await Daemon(config, host, install_signals=False).run()
    assert str(caught.value) == ("log sink 'bad' could not open: PermissionError: [Errno 13] Permission denied: "
                                 "'/var/log/trackd'; check its [log.options.bad] (trackd config check), or leave 'bad' "
                                 "out of [log] sinks")
    assert good.closed and not bad.closed and fake.link.closed
    assert not fake.link.moving


async def test_failing_writes_are_a_health_warning_until_they_write_again(tmp_path, host, fake):
    sink = Sink()
    with_sinks(host, flaky=sink)
    daemon = Daemon(make_config(tmp_path, log={"sinks": ["flaky"]}), host, install_signals=False)
    task = asyncio.create_task(daemon.run())
    try:
        while not (daemon.ready.is_set() and fake.link.moving):
            await asyncio.sleep(0.02)
        sink.fail_writes = True
        while daemon.sink_errors < WARN_AFTER + 2:
            await asyncio.sleep(0.02)
        status = daemon.control.status()
        (warning,) = status["health"]["warnings"]
        assert warning.startswith("sink flaky: the last ") and "OSError: [Errno 28] No space left on device" in warning
        assert status["health"]["ok"] is True and fake.link.moving  # losing the log does not stop the robot
        assert status["plugin_errors"]["sink:flaky"] == daemon.sink_errors
        assert any(line.startswith("warning   sink flaky: the last") for line in render_status(status))
        sink.fail_writes = False
        written = sink.written
        while sink.written == written:
            await asyncio.sleep(0.02)
        assert daemon.control.status()["health"]["warnings"] == []
    finally:
        daemon.request_stop("test over")
        await asyncio.wait_for(task, 10)


@pytest.mark.parametrize(("kind", "hook", "section", "message"), [
    ("tracks", "trackd_register_actuators", {"channels": {"tracks": "nothing"}},
     "tracks actuator 'nothing': its factory returned object(), which has no send_motors, stop_now, release_stop; "
     "a tracks plugin's object needs send_motors, stop_now, release_stop (docs/plugins.md)"),
    ("sink", "trackd_register_sinks", {"log": {"sinks": ["nothing"]}},
     "frame sink 'nothing': its factory returned object(), which has no open, write; a frame sink plugin's object "
     "needs open, write (docs/plugins.md)"),
])
async def test_a_factory_returning_the_wrong_object_is_one_line_at_start(tmp_path, host, fake, kind, hook, section,
                                                                         message):
    class Plugin:
        pass

    def register_nothing(self, register):
        extra = {"provides": ("tracks",)} if kind == "tracks" else {}
        register("nothing", lambda options, context: object(), **extra)

    setattr(Plugin, hook, hookimpl(register_nothing))
    host.register(Plugin(), "returns-object")
    with pytest.raises(TrackdError) as caught:
        await Daemon(make_config(tmp_path, **section), host, install_signals=False).run()
    assert str(caught.value) == message
    assert fake.link.closed and not fake.link.moving


async def test_what_asyncio_reports_is_logged_once_per_kind_and_counted(tmp_path, host, fake, capsys):
    daemon = Daemon(make_config(tmp_path), host, install_signals=False)
    task = asyncio.create_task(daemon.run())
    try:
        while not daemon.ready.is_set():
            await asyncio.sleep(0.02)
        loop = asyncio.get_running_loop()
        for _ in range(500):  # as asyncio's own accept() failure would, out of descriptors
            loop.call_exception_handler({"message": "socket.accept() out of system resource",
                                         "exception": OSError(24, "Too many open files")})
        status = daemon.control.status()
        assert status["loop_errors"] == {"OSError: socket.accept() out of system resource": 500}
        assert any(ln.startswith("errors    event-loop=500") for ln in render_status(status))
    finally:
        daemon.request_stop("test over")
        await asyncio.wait_for(task, 10)
    assert asyncio.get_running_loop().get_exception_handler() is None  # given back
    logged = capsys.readouterr().err
    assert logged.count("event loop reported an error") == 1 and logged.count("Too many open files") >= 1
