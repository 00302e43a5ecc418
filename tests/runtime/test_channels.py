"""[channels]: the IMU from the i2c-imu sensor plugin, the rest from the link; tracks from an
actuator plugin; the watchdog and the e-stop work through whichever provides a channel."""

import asyncio
import math
import sys
import types

import pytest

import trackd_plugins.i2c_imu as i2c_imu
from trackd import hookimpl
from trackd.errors import TrackdError
from trackd.model.records import Event
from trackd.runtime.daemon import Daemon

from .fakes import FakeI2cBus, make_config
from .test_daemon import attach_recorder, run_daemon

pytestmark = pytest.mark.timeout(60)

TILT_DEG = 5.0
NOSE_UP = (math.sin(math.radians(TILT_DEG)), 0.0, math.cos(math.radians(TILT_DEG)))


@pytest.fixture
def bus(monkeypatch):
    bus = FakeI2cBus(accel=NOSE_UP)
    monkeypatch.setattr(i2c_imu, "open_bus", lambda number: bus)
    return bus


@pytest.fixture
def imu_host(host, bus):
    if not host.pm.has_plugin("i2c-imu"):  # registered here too when this checkout is installed
        host.register(i2c_imu, "i2c-imu")
    return host


def imu_config(tmp_path, **extra):
    return make_config(tmp_path, channels={"imu": "i2c-imu", "options": {"imu": {"calibrate_samples": 0}}}, **extra)


async def wait_for(condition, timeout=5.0):
    for _ in range(int(timeout / 0.02)):
        if condition():
            return
        await asyncio.sleep(0.02)
    raise AssertionError("condition not reached")


async def test_the_daemon_drives_on_the_i2c_imu_with_the_sonar_from_the_link(tmp_path, imu_host, fake, bus):
    daemon = Daemon(imu_config(tmp_path), imu_host, install_signals=False)
    records = attach_recorder(daemon).records
    seen = {}

    def driving_on_the_plugins_imu(d):
        seen["pitch"] = d.controller.observations.observe(0.0).values[1]
        return fake.link.moving and d.controller.tick_count > 8

    await run_daemon(daemon, driving_on_the_plugins_imu)
    # The fake link reports pitch 0; the chip is tilted 5° nose up: o_t follows the chip alone.
    assert seen["pitch"] == pytest.approx(TILT_DEG, abs=0.3)
    assert daemon.driver.dropped["link.imu"] > 0 and "link.sonar" not in daemon.driver.dropped
    assert daemon.parts.sensors["imu"].counters()["samples"] > 10
    assert bus.closed and fake.link.closed
    (event,) = [r for r in records if isinstance(r, Event) and r.kind == "channels"]
    assert event.data["providers"] == {"imu": "i2c-imu"} and event.data["dropped"]["link.imu"] > 0


async def test_a_silent_i2c_imu_trips_imu_stale_and_stops_the_motors(tmp_path, imu_host, fake, bus):
    daemon = Daemon(imu_config(tmp_path), imu_host, install_signals=False)
    task = asyncio.create_task(daemon.run())
    try:
        await wait_for(lambda: daemon.ready.is_set() and fake.link.moving)
        bus.hang()  # the link's own IMU samples keep coming, and must not hide the silence
        await wait_for(lambda: not fake.link.moving)
        assert "imu-stale" in daemon.controller.watchdog.active
        assert "sonar-stale" not in daemon.controller.watchdog.active
        bus.resume()
        await wait_for(lambda: fake.link.moving)
    finally:
        bus.resume()
        daemon.request_stop("test")
        await asyncio.wait_for(task, 10)
    assert not daemon.tasks.crashes


async def test_a_bad_register_read_is_counted_and_reported_not_a_crash(tmp_path, imu_host, fake, bus):
    daemon = Daemon(imu_config(tmp_path), imu_host, install_signals=False)
    records = attach_recorder(daemon).records
    task = asyncio.create_task(daemon.run())
    try:
        await wait_for(lambda: daemon.ready.is_set() and fake.link.moving)
        sensor = daemon.parts.sensors["imu"]
        bus.fail = True
        await wait_for(lambda: sensor.counters()["read_errors"] >= 3)
        # trackctl status shows the sensor's counters, in JSON and in its text view
        status = daemon.control.status()
        assert status["sensors"]["imu"]["plugin"] == "i2c-imu"
        assert status["sensors"]["imu"]["counters"]["read_errors"] >= 3
        from trackd.ctl.render import render_status

        (line,) = [ln for ln in render_status(status) if ln.startswith("sensor    imu")]
        assert line.startswith("sensor    imu (i2c-imu): ") and "read_errors=" in line
        (reason,) = daemon.link_health()
        assert reason.startswith("imu i2c-imu: reads failing (") and "OSError: [Errno 121] Remote I/O error" in reason
        bus.fail = False
        await wait_for(lambda: not daemon.link_health() and fake.link.moving)
    finally:
        daemon.request_stop("test")
        await asyncio.wait_for(task, 10)
    assert not daemon.tasks.crashes and daemon.result.reason == "test"
    errors = [r for r in records if isinstance(r, Event) and r.kind == "sensor-error"]
    assert len(errors) == 1 and "Remote I/O error" in errors[0].message  # reported once, then counted


class FakeTracks:
    def __init__(self):
        self.motors = []
        self.calls = []
        self.held = False

    def send_motors(self, v_left, v_right):
        if not self.held:
            self.motors.append((v_left, v_right))

    def stop_now(self):
        self.calls.append("stop")
        self.motors.append((0.0, 0.0))
        self.held = True

    def release_stop(self):
        self.calls.append("release")
        self.held = False

    def health(self):
        return []

    async def close(self):
        self.calls.append("close")


class TracksPlugin:
    def __init__(self):
        self.tracks = FakeTracks()

    @hookimpl
    def trackd_register_actuators(self, register):
        register("esc", lambda options, ctx: self.tracks, provides=("tracks",), description="test tracks")


async def test_tracks_from_a_plugin_drive_and_the_estop_stops_them_and_holds_the_mcu(tmp_path, host, fake):
    plugin = TracksPlugin()
    host.register(plugin, "tracks-test")
    tracks = plugin.tracks
    daemon = Daemon(make_config(tmp_path, channels={"tracks": "esc"}), host, install_signals=False)
    task = asyncio.create_task(daemon.run())
    try:
        await wait_for(lambda: daemon.ready.is_set() and tracks.motors and tracks.motors[-1] != (0.0, 0.0))
        assert not any(m != (0.0, 0.0) for m in fake.link.motors)  # the link never drove the tracks
        daemon.estop_now("test e-stop")
        # Before the next tick: the tracks stopped through their provider, the MCU (still the
        # arm's provider) held in its safe stop.
        assert tracks.calls[-1] == "stop" and tracks.motors[-1] == (0.0, 0.0) and tracks.held
        assert fake.link.held
    finally:
        daemon.request_stop("test")
        await asyncio.wait_for(task, 10)
    assert tracks.calls[-1] == "close"


def test_missing_smbus2_is_one_line_naming_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "smbus2", None)
    with pytest.raises(TrackdError) as exc:
        i2c_imu.open_bus(1)
    assert str(exc.value) == "sensor 'i2c-imu' needs smbus2: pip install 'trackd[i2c]'"


def test_a_missing_bus_device_is_one_line_saying_what_to_do(monkeypatch):
    def no_bus(number):
        raise FileNotFoundError(2, "No such file or directory")

    monkeypatch.setitem(sys.modules, "smbus2", types.SimpleNamespace(SMBus=no_bus))
    with pytest.raises(TrackdError, match=r"^/dev/i2c-7: no such I2C bus; enable I2C .* \[channels.options.imu\] bus$"):
        i2c_imu.open_bus(7)


def test_a_chip_that_is_not_an_mpu6050_is_refused_at_start(monkeypatch, tmp_path):
    bus = FakeI2cBus(who_am_i=0x12)
    monkeypatch.setattr(i2c_imu, "open_bus", lambda number: bus)
    context = types.SimpleNamespace(config=make_config(tmp_path), emit=None)
    with pytest.raises(TrackdError, match="WHO_AM_I is 0x12, not an MPU-6050"):
        i2c_imu.make_i2c_imu(None, context)
    assert bus.closed


def test_the_complementary_filter_follows_the_protocols_signs():
    f = i2c_imu.ComplementaryFilter(tau_s=0.5)
    # Right side down by 10°: gravity's reaction has a +Y (left) component.
    yaw, pitch, roll = f.update((0.0, math.sin(math.radians(10)), math.cos(math.radians(10))), (0, 0, 0), 0.0)
    assert roll == pytest.approx(10.0) and pitch == pytest.approx(0.0) and yaw == 0.0
    f = i2c_imu.ComplementaryFilter(tau_s=0.5)
    f.update((0.0, 0.0, 1.0), (0, 0, 0), 0.0)
    for _ in range(30):  # one second turning counter-clockwise at 45 °/s, nose rising at 10 °/s
        yaw, pitch, roll = f.update((0.0, 0.0, 1.0), (0.0, -10.0, 45.0), 1 / 30)
    assert yaw == pytest.approx(45.0, abs=0.01)
    assert 0.0 < pitch < 10.0  # the gyro says nose up; the level accelerometer pulls it back


def test_a_stop_reaches_every_provider_even_when_the_tracks_raise():
    from trackd.core.tick import Channels, CommandGate

    from .fakes import FakeLink

    class BrokenTracks(FakeTracks):
        def stop_now(self):
            raise RuntimeError("ESC gone")

    class Arm:
        held = 0

        def send_arm(self, index):
            pass

        def hold(self):
            self.held += 1

    link, tracks, arm, errors = FakeLink(), BrokenTracks(), Arm(), []
    gate = CommandGate(Channels(link, tracks, arm, on_error=lambda channel, exc: errors.append((channel, str(exc)))))
    gate.hold()
    assert errors == [("tracks", "ESC gone")]
    assert tracks.motors == [(0.0, 0.0)]  # motors 0 tried after the failed stop_now
    assert arm.held == 1 and not link.held  # tracks and arm both from plugins: the MCU is left alone
    with pytest.raises(RuntimeError, match="ESC gone"):  # without on_error the failure is raised, after the others
        Channels(link, tracks, arm).stop_now()
    assert arm.held == 2
