"""The C firmware and trackd's Python model of it (trackd/sim/mcu/firmware.py, the simulator's MCU)
behave the same: fed the same frames at the same times, they send the same messages and drive the
same motors and arm.

The model runs on float seconds; to compare exactly, it is run here with whole milliseconds as
its time unit (its constants scaled to match), so no rounding of 0.1 + 0.2 can move an event.
Known and intended differences, normalised away: HelloAck's periods (scaled) and firmware id;
SonarReport.t_ms (the firmware stamps the ping's time, one period before the report; the model
the report's); the dead-man FaultReport's detail (scaled; checked in test_host_session.py).
"""

from __future__ import annotations

from dataclasses import replace

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from trackd.mcu import wire as p
from trackd.sim.mcu import firmware as model
from trackd.sim.mcu.world import StationaryWorld

HELLO = p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)


@pytest.fixture
def ms_model(monkeypatch):
    monkeypatch.setattr(model, "DEADMAN_S", 300)
    monkeypatch.setattr(model, "SESSION_TIMEOUT_S", 1000)
    monkeypatch.setattr(model, "HEARTBEAT_S", 200)
    monkeypatch.setattr(model, "_ms", lambda now: int(now) & 0xFFFFFFFF)

    def make():
        world = StationaryWorld(yaw_deg=-45.12, pitch_deg=2.5, roll_deg=179.0, distance_cm=123.4)
        return world, model.FirmwareModel(world, imu_period_ms=33000, sonar_period_ms=50000,
                                          firmware_id=b"trackd-fw 1.0")
    return make


def normalised(message):
    if isinstance(message, p.HelloAck):
        return replace(message, imu_period_ms=0, sonar_period_ms=0, firmware_id=b"")
    if isinstance(message, p.SonarReport):
        return replace(message, t_ms=0)
    if isinstance(message, p.FaultReport) and message.code == p.FAULT_DEADMAN:
        return replace(message, detail=0)
    return message


class Pair:
    def __init__(self, mcu, make_model):
        self.c = mcu
        self.c.reset(0)
        self.c.lib.host_set_imu(1, -4512, 250, 17900)
        self.c.lib.host_set_sonar(1, 1234)
        self.world, self.py = make_model()
        self.py_stream = p.MessageStream(to_mcu=False)
        self.encoder = p.FrameEncoder()
        self.t = 0
        self.c_out: list = []
        self.py_out: list = []

    def _py(self, frames):
        self.py_out += [(self.t, normalised(m)) for _, m in self.py_stream.feed(b"".join(frames))]

    def _c(self, messages):
        self.c_out += [(self.t, normalised(m)) for m in messages]

    def feed(self, data: bytes):
        self._c(self.c.feed(data, self.t))
        self._py(self.py.receive(data, float(self.t)))

    def send(self, message):
        self.feed(self.encoder.encode(message))

    def advance(self, ms: int):
        for _ in range(ms):
            self.t += 1
            self._c(self.c.poll(self.t))
            self._py(self.py.step(float(self.t)))
            self.check_actuators()

    def sensors(self, imu: bool, sonar: int):
        """imu: a reading or none; sonar: 1 an answer, 0xFFFF no echo, 2 the sensor is silent."""
        self.world.imu_silent = not imu
        self.c.lib.host_set_imu(int(imu), -4512, 250, 17900)
        self.world.sonar_silent = sonar == 2
        self.world.distance_cm = float("nan") if sonar == 0xFFFF else 123.4
        self.c.lib.host_set_sonar(2 if sonar == 2 else 1, 0xFFFF if sonar == 0xFFFF else 1234)

    def check_actuators(self):
        assert self.c.motors == self.py.motors, f"motors at {self.t} ms"
        assert self.c.lib.fw_arm_primitive() == self.py.arm, f"arm primitive at {self.t} ms"
        assert self.c.state == self.py.state, f"state at {self.t} ms"

    def assert_same(self):
        assert self.c_out == self.py_out


def test_a_session_with_every_command_is_the_same_in_c_and_in_the_model(mcu, ms_model):
    pair = Pair(mcu, ms_model)
    pair.send(HELLO)
    pair.advance(50)
    pair.send(p.MotorCommand(1000, -500))
    pair.advance(100)
    pair.send(p.ArmPrimitiveCommand(2))
    pair.send(p.MotorCommand(1001, 0))
    pair.advance(350)  # the dead-man trips
    pair.send(p.ArmJointsCommand(900, 900, 900, 900, 900, 900, moving_time_ms=500))
    pair.send(p.SafeStop(4))
    pair.advance(200)
    pair.send(p.SafeStop(5))
    pair.send(p.HostHeartbeat(0))
    pair.advance(999)
    pair.advance(10)  # the session times out
    pair.send(HELLO)
    pair.send(p.Hello(1, 1))
    pair.advance(300)
    pair.assert_same()
    assert len(pair.c_out) > 40


step = st.one_of(
    st.tuples(st.just("wait"), st.integers(0, 1200)),
    st.tuples(st.just("send"), st.sampled_from([
        HELLO, p.Hello(2, p.SCHEMA_HASH), p.Hello(1, 0x1234), p.HostHeartbeat(7), p.SafeStop(1), p.SafeStop(2)])),
    st.tuples(st.just("send"), st.builds(p.MotorCommand, st.integers(-1100, 1100), st.integers(-1100, 1100))),
    st.tuples(st.just("send"), st.builds(p.ArmPrimitiveCommand, st.integers(0, 6))),
    st.tuples(st.just("send"), st.builds(p.ArmJointsCommand, *[st.integers(0, 1900)] * 6,
                                         moving_time_ms=st.sampled_from([0, 1, 500, 60000, 60001]))),
    st.tuples(st.just("feed"), st.sampled_from([b"\x00", b"\x07\x07\x07\x00", b"\x01" * 70 + b"\x00"])),
    st.tuples(st.just("sensors"), st.tuples(st.booleans(), st.sampled_from([1, 0xFFFF, 2]))),
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(steps=st.lists(step, min_size=5, max_size=25))
def test_random_sessions_are_the_same_in_c_and_in_the_model(mcu, ms_model, steps):
    pair = Pair(mcu, ms_model)
    pair.send(HELLO)  # most of the rules live in a session
    for kind, arg in steps:
        if kind == "wait":
            pair.advance(arg)
        elif kind == "send":
            pair.send(arg)
        elif kind == "feed":
            pair.feed(arg)
        else:
            pair.sensors(*arg)
    pair.advance(50)
    pair.assert_same()
    for _, m in pair.c_out:
        if isinstance(m, p.FaultReport):
            event(f"fault {m.code}")
        if isinstance(m, p.Heartbeat):
            event(f"state {m.state}")


OVERSIZE = b"\x01" * 60 + b"\x00"


@pytest.mark.parametrize("order", ["valid-then-oversize", "oversize-then-valid", "both-twice"])
def test_a_valid_frame_and_an_oversize_one_in_one_read_are_the_same_in_c_and_in_the_model(
        mcu, ms_model, order):
    # The simulated MCU gets whole reads from its pty; the firmware a byte at a time. Fault 3 is
    # raised at the oversize frame and cleared at the next valid one, in the order they came.
    pair = Pair(mcu, ms_model)
    pair.send(HELLO)
    pair.advance(20)
    beat = pair.encoder.encode(p.HostHeartbeat(1))
    data = {"valid-then-oversize": beat + OVERSIZE, "oversize-then-valid": OVERSIZE + beat,
            "both-twice": beat + OVERSIZE + beat + OVERSIZE}[order]
    pair.feed(data)
    pair.advance(20)
    pair.feed(data)  # again, with the bit as the first read left it
    pair.advance(20)
    pair.assert_same()
    assert p.FAULT_RX_OVERFLOW in [m.code for _, m in pair.c_out if isinstance(m, p.FaultReport)]


@pytest.mark.parametrize("in_session", [False, True])
def test_a_hello_is_followed_by_a_heartbeat_at_once_in_c_and_in_the_model(mcu, ms_model, in_session):
    pair = Pair(mcu, ms_model)
    if in_session:
        pair.send(HELLO)
        pair.advance(120)
    start = len(pair.c_out)
    pair.send(HELLO)
    # The main loop's pass that received it (the AVR's, trackd.sim.mcu.sim's) polls in the same ms.
    pair._c(pair.c.poll(pair.t))
    pair._py(pair.py.step(float(pair.t)))
    pair.assert_same()
    sent = pair.c_out[start:]
    assert [type(m) for _, m in sent[:2]] == [p.HelloAck, p.Heartbeat] and sent[1][0] == sent[0][0], sent
