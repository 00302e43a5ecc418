"""The simulated MCU's firmware on virtual time: handshake first, dead-man, safe stop, faults."""

from __future__ import annotations

import math

import pytest

from trackd.mcu import wire as p
from trackd.sim.mcu.firmware import DEADMAN_S, FirmwareModel
from trackd.sim.mcu.world import StationaryWorld


def frames(*messages: p.Message) -> bytes:
    return p.encode_messages(messages)


def decoded(chunks: list[bytes]) -> list[p.Message]:
    stream = p.MessageStream()
    return [m for chunk in chunks for _, m in stream.feed(chunk)]


def linked(world: StationaryWorld | None = None, **kwargs) -> FirmwareModel:
    fw = FirmwareModel(world or StationaryWorld(), **kwargs)
    ack, beat = decoded(fw.receive(frames(p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)), 0.0))
    assert isinstance(ack, p.HelloAck) and ack.result == p.HELLO_ACCEPTED
    assert beat == p.Heartbeat(0, p.MCU_RUNNING, 0, 0)  # the state changed: said at once
    return fw


def run(fw: FirmwareModel, until: float, dt: float = 0.001, start: float = 0.0) -> list[p.Message]:
    out = []
    steps = int(round((until - start) / dt))
    for i in range(1, steps + 1):
        out += fw.step(start + i * dt)
    return decoded(out)


def drive(fw: FirmwareModel, until: float, every: float = 0.05, dt: float = 0.001) -> list[p.Message]:
    """Step on virtual time, feeding a stop command every ``every`` seconds (dead-man fed)."""
    out, per = [], int(round(every / dt))
    for i in range(1, int(round(until / dt)) + 1):
        if i % per == 0:
            out += fw.receive(frames(p.MotorCommand(0, 0)), i * dt)
        out += fw.step(i * dt)
    return decoded(out)


def test_nothing_moves_and_nothing_is_reported_before_the_handshake():
    world = StationaryWorld()
    fw = FirmwareModel(world)
    assert fw.receive(frames(p.MotorCommand(1000, 1000), p.ArmPrimitiveCommand(4)), 0.0) == []
    assert run(fw, 0.5) == []
    assert world.motors == (0.0, 0.0) and world.arm == 0


@pytest.mark.parametrize(
    ("hello", "result"),
    [(p.Hello(2, p.SCHEMA_HASH), p.HELLO_BAD_VERSION), (p.Hello(1, 0xDEADBEEF), p.HELLO_BAD_SCHEMA)],
)
def test_a_mismatched_hello_is_refused_and_commands_stay_ignored(hello, result):
    world = StationaryWorld()
    fw = FirmwareModel(world)
    [ack] = decoded(fw.receive(frames(hello), 0.0))
    assert ack.result == result and ack.schema_hash == p.SCHEMA_HASH
    fw.receive(frames(p.MotorCommand(500, 500)), 0.01)
    assert world.motors == (0.0, 0.0) and fw.state == p.MCU_AWAITING_HELLO


def test_reports_come_at_their_rates_with_mcu_timestamps():
    world = StationaryWorld(yaw_deg=190.0, pitch_deg=-3.25, roll_deg=1.5, distance_cm=math.nan)
    fw = linked(world)
    out = drive(fw, 1.0)
    imu = [m for m in out if isinstance(m, p.ImuReport)]
    sonar = [m for m in out if isinstance(m, p.SonarReport)]
    beats = [m for m in out if isinstance(m, p.Heartbeat)]
    assert len(imu) in (29, 30, 31) and len(sonar) in (19, 20) and len(beats) in (4, 5)
    assert imu[0].yaw == -17000 and imu[0].pitch == -325 and imu[0].roll == 150  # yaw wrapped
    assert all(s.distance_mm == p.NO_ECHO for s in sonar)
    assert [m.t_ms for m in imu] == sorted(m.t_ms for m in imu)


def test_dead_man_stops_the_motors_300_ms_after_the_last_valid_command():
    world = StationaryWorld()
    fw = linked(world)
    fw.receive(frames(p.MotorCommand(800, -800)), 1.0)
    assert world.motors == (0.8, -0.8)
    run(fw, 1.0 + DEADMAN_S - 0.001, start=1.0)
    assert world.motors == (0.8, -0.8)  # 299 ms: still driving
    out = run(fw, 1.0 + DEADMAN_S, start=1.0 + DEADMAN_S - 0.001)
    assert world.motors == (0.0, 0.0)
    assert world.motor_log[-1][0] == pytest.approx(1.0 + DEADMAN_S)
    assert fw.state == p.MCU_DEADMAN_STOPPED
    [fault] = [m for m in out if isinstance(m, p.FaultReport)]
    assert fault.code == p.FAULT_DEADMAN and fault.detail == 300
    # The next valid command drives again and clears the fault.
    fw.receive(frames(p.MotorCommand(100, 100)), 2.0)
    assert world.motors == (0.1, 0.1) and fw.state == p.MCU_RUNNING and fw.faults == 0


def test_heartbeats_and_invalid_commands_do_not_feed_the_dead_man():
    world = StationaryWorld()
    fw = linked(world)
    fw.receive(frames(p.MotorCommand(500, 500)), 0.0)
    for i in range(1, 6):
        fw.receive(frames(p.HostHeartbeat(i)), i * 0.05)
    refused = decoded(fw.receive(frames(p.MotorCommand(2000, 0)), 0.28))  # out of range
    out = refused + run(fw, 0.31)
    assert world.motors == (0.0, 0.0)
    codes = [m.code for m in out if isinstance(m, p.FaultReport)]
    assert p.FAULT_BAD_COMMAND in codes and p.FAULT_DEADMAN in codes


def test_corrupted_commands_are_not_applied_and_are_counted():
    world = StationaryWorld()
    fw = linked(world)
    bad = bytearray(frames(p.MotorCommand(1000, 1000)))
    bad[6] ^= 0x01
    fw.receive(bytes(bad), 0.01)
    assert world.motors == (0.0, 0.0)
    beat = [m for m in run(fw, 0.25) if isinstance(m, p.Heartbeat)][-1]
    assert beat.rx_errors == 1


def test_safe_stop_stops_at_once_and_is_acknowledged_with_its_token():
    world = StationaryWorld()
    fw = linked(world)
    fw.receive(frames(p.MotorCommand(1000, 1000)), 0.1)
    out = decoded(fw.receive(frames(p.SafeStop(42)), 0.15))
    assert world.motors == (0.0, 0.0)
    assert p.SafeStopAck(42, 150) in out
    assert fw.state == p.MCU_SAFE_STOPPED


def test_arm_primitive_is_applied_once_and_unknown_indices_are_refused():
    world = StationaryWorld()
    fw = linked(world, primitive_count=5)
    fw.receive(frames(p.ArmPrimitiveCommand(4)), 0.1)
    assert world.arm == 4
    world.arm = -7  # watch for a restart
    fw.receive(frames(p.ArmPrimitiveCommand(4)), 0.15)
    assert world.arm == -7  # repeating the running primitive does not restart it
    fw.receive(frames(p.ArmPrimitiveCommand(9)), 0.2)
    assert world.arm == -7 and fw.faults & (1 << (p.FAULT_BAD_COMMAND - 1))
    fw.receive(frames(p.SafeStop(1)), 0.25)
    fw.receive(frames(p.ArmPrimitiveCommand(4)), 0.3)
    assert world.arm == 4  # interrupted by the safe stop: the next command starts it again


def test_session_times_out_after_a_second_of_host_silence():
    world = StationaryWorld()
    fw = linked(world)
    fw.receive(frames(p.MotorCommand(300, 300)), 0.0)
    run(fw, 1.0)
    assert fw.state == p.MCU_AWAITING_HELLO and world.motors == (0.0, 0.0)
    assert run(fw, 1.5, start=1.0) == []  # no reports without a session


def test_a_new_hello_restarts_the_session_from_standstill():
    world = StationaryWorld()
    fw = linked(world)
    fw.receive(frames(p.MotorCommand(600, 600)), 0.05)
    fw.receive(frames(p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)), 0.1)
    assert world.motors == (0.0, 0.0) and fw.state == p.MCU_RUNNING and fw.sessions == 2


def test_a_silent_imu_sends_nothing_and_raises_a_fault_after_ten_periods():
    world = StationaryWorld(imu_silent=True)
    fw = linked(world)
    out = drive(fw, 0.5)
    assert not [m for m in out if isinstance(m, p.ImuReport)]
    assert [m.code for m in out if isinstance(m, p.FaultReport)] == [p.FAULT_IMU]
