"""The decisions of docs/protocol.md, each on the firmware model, on virtual time."""

from __future__ import annotations

import re

import pytest

from trackd.mcu import wire as p
from trackd.sim.mcu.firmware import FirmwareModel, pwm_duty
from trackd.sim.mcu.world import StationaryWorld

from .test_firmware import decoded, drive, frames, linked, run
from .test_vectors import SPEC

HELLO = p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)


def beats(messages: list[p.Message]) -> list[p.Heartbeat]:
    return [m for m in messages if isinstance(m, p.Heartbeat)]


def test_1_the_end_of_a_session_is_one_heartbeat_of_state_0_and_then_silence():
    fw = linked()
    out = run(fw, 1.0)
    assert fw.state == p.MCU_AWAITING_HELLO
    assert beats(out)[-1].state == p.MCU_AWAITING_HELLO and out[-1] == beats(out)[-1]
    assert [b.state for b in beats(out)].count(p.MCU_AWAITING_HELLO) == 1
    assert run(fw, 2.0, start=1.0) == []
    assert run(FirmwareModel(StationaryWorld()), 1.5) == []  # fresh from reset: nothing at all


def test_2_any_valid_frame_keeps_the_session_and_a_discarded_one_does_not():
    fw = linked()
    for i in range(1, 8):  # out-of-range commands and HostHeartbeats: valid frames
        fw.receive(frames(p.MotorCommand(5000, 0) if i % 2 else p.HostHeartbeat(i)), i * 0.25)
        run(fw, i * 0.25, start=(i - 1) * 0.25)
    assert fw.state != p.MCU_AWAITING_HELLO
    start = 2.0
    for i in range(1, 6):  # an MCU→host id and a damaged frame: discarded, keep nothing open
        bad = bytearray(frames(p.MotorCommand(0, 0)))
        bad[5] ^= 0x40
        fw.receive(frames(p.Heartbeat(0, 1, 0, 0)) + bytes(bad), start + i * 0.25)
    run(fw, start + 1.0, start=1.75)
    assert fw.state == p.MCU_AWAITING_HELLO


def test_3_repeated_hellos_do_not_keep_the_dead_man_from_tripping():
    world = StationaryWorld()
    fw = linked(world)
    out = []
    for i in range(1, 6):
        out += decoded(fw.receive(frames(HELLO), i * 0.2))
        out += run(fw, i * 0.2 + 0.2, start=i * 0.2)
    faults = [m for m in out if isinstance(m, p.FaultReport)]
    assert [f.code for f in faults] == [p.FAULT_DEADMAN]  # once, 300 ms after the session began
    assert faults[0].t_ms == 300 and fw.state == p.MCU_DEADMAN_STOPPED and fw.sessions == 6
    fw.receive(frames(p.MotorCommand(100, 100)), 1.3)
    assert fw.state == p.MCU_RUNNING and world.motors == (0.1, 0.1)


@pytest.mark.parametrize(("header", "payload", "schema", "result"), [
    (2, 1, p.SCHEMA_HASH, p.HELLO_ACCEPTED),  # the header version of a Hello is not compared
    (1, 2, p.SCHEMA_HASH, p.HELLO_BAD_VERSION),
    (1, 2, 0xDEADBEEF, p.HELLO_BAD_VERSION),  # both wrong: the version wins
    (1, 1, 0xDEADBEEF, p.HELLO_BAD_SCHEMA),
])
def test_4_result_compares_the_payload_version_first(header, payload, schema, result):
    fw = FirmwareModel(StationaryWorld())
    wire = p.encode_frame(p.Hello.ID, 0, p.Hello(payload, schema).payload(), version=header)
    ack = decoded(fw.receive(wire, 0.0))[0]
    assert isinstance(ack, p.HelloAck) and ack.result == result


def test_5_a_refused_hello_during_a_session_ends_it_and_says_so():
    world = StationaryWorld()
    fw = linked(world)
    fw.receive(frames(p.MotorCommand(700, 700)), 0.05)
    out = decoded(fw.receive(frames(p.Hello(1, 0x12345678)), 0.1))
    assert [type(m) for m in out] == [p.HelloAck, p.Heartbeat]
    assert out[0].result == p.HELLO_BAD_SCHEMA and out[1].state == p.MCU_AWAITING_HELLO
    assert world.motors == (0.0, 0.0) and fw.state == p.MCU_AWAITING_HELLO


def test_6_seq_is_not_reset_by_a_new_session():
    fw = FirmwareModel(StationaryWorld())
    stream = p.MessageStream()
    first = stream.feed(b"".join(fw.receive(frames(HELLO), 0.0)))
    stream.feed(b"".join(run_raw(fw, 0.5)))
    again = stream.feed(b"".join(fw.receive(frames(HELLO), 0.5)))
    assert first[0][0].seq == 0 and again[0][0].seq > first[-1][0].seq


def run_raw(fw: FirmwareModel, until: float) -> list[bytes]:
    return [f for i in range(1, int(until * 1000) + 1) for f in fw.step(i / 1000)]


def test_7_a_repeated_safe_stop_is_acknowledged_with_the_time_of_the_first():
    fw = linked()
    first = decoded(fw.receive(frames(p.SafeStop(7)), 0.25))
    again = decoded(fw.receive(frames(p.SafeStop(8)), 0.5))
    assert p.SafeStopAck(7, 250) in first and p.SafeStopAck(8, 250) in again


def test_8_the_dead_man_detail_before_any_command_counts_from_the_hello():
    fw = FirmwareModel(StationaryWorld())
    fw.receive(frames(HELLO), 0.1)
    [fault] = [m for m in run(fw, 0.5, start=0.1) if isinstance(m, p.FaultReport)]
    assert fault.code == p.FAULT_DEADMAN and fault.detail == 300 and fault.t_ms == 400


def test_9_rx_overflow_is_raised_once_and_cleared_by_the_next_valid_frame():
    fw = linked()
    out = decoded(fw.receive(b"\x01" * 200 + b"\x00" + b"\x02" * 100 + b"\x00", 0.1))
    assert [m.code for m in out if isinstance(m, p.FaultReport)] == [p.FAULT_RX_OVERFLOW]
    assert beats(out)[-1].faults == 1 << (p.FAULT_RX_OVERFLOW - 1)
    out = decoded(fw.receive(frames(p.MotorCommand(0, 0)), 0.12))
    assert beats(out) and beats(out)[-1].faults == 0  # cleared, and said at once


@pytest.mark.parametrize(("flag", "code"), [("sonar_silent", p.FAULT_SONAR), ("arm_fault", p.FAULT_ARM)])
def test_9_sonar_and_arm_faults_are_raised_once_and_cleared_at_once(flag, code):
    world = StationaryWorld()
    fw = linked(world)
    setattr(world, flag, True)
    out = drive(fw, 1.0)
    assert [m.code for m in out if isinstance(m, p.FaultReport)] == [code]
    if flag == "sonar_silent":
        assert not [m for m in out[-20:] if isinstance(m, p.SonarReport)]
    setattr(world, flag, False)
    out = decoded(fw.receive(frames(p.MotorCommand(0, 0)), 1.001) + fw.step(1.06))
    assert fw.faults == 0 and beats(out) and beats(out)[-1].faults == 0  # no 200 ms wait


def test_9_a_clearing_imu_fault_is_reported_at_once():
    world = StationaryWorld(imu_silent=True)
    fw = linked(world)
    drive(fw, 0.5)
    world.imu_silent = False
    out = decoded(fw.step(0.534))
    assert [type(m) for m in out] == [p.ImuReport, p.Heartbeat] and out[1].faults == 0


def test_10_pwm_uses_a_32_bit_intermediate_and_truncates_toward_zero():
    text = SPEC.read_text(encoding="utf-8")
    table = re.search(r"truncates toward\s+zero: (.*?)\.\n", text, re.S).group(1)
    pairs = [(int(a.replace("−", "-")), int(b.replace("−", "-"))) for a, b in re.findall(r"(−?\d+) → (−?\d+)", table)]
    assert len(pairs) >= 6
    assert all(pwm_duty(value) == duty for value, duty in pairs)
    assert 1000 * 255 > 32767  # why the spec asks for 32 bits


def test_13_joints_make_the_last_primitive_start_again():
    world = StationaryWorld()
    fw = linked(world, primitive_count=5)
    fw.receive(frames(p.ArmPrimitiveCommand(2)), 0.1)
    world.arm = -7
    fw.receive(frames(p.ArmJointsCommand(900, 900, 900, 900, 900, 900, 500)), 0.15)
    fw.receive(frames(p.ArmPrimitiveCommand(2)), 0.2)
    assert world.arm == 2


def test_14_wrong_direction_reserved_and_other_version_frames_are_counted_and_ignored():
    world = StationaryWorld()
    fw = linked(world)
    wrong = [
        frames(p.ImuReport(1, 2, 3, 4)),  # an MCU→host id arriving at the MCU
        p.encode_frame(0x00, 1, b""), p.encode_frame(0x80, 2, b""),  # reserved ids
        p.encode_frame(p.MotorCommand.ID, 3, p.MotorCommand(900, 900).payload(), version=2),
    ]
    out = decoded(fw.receive(b"".join(wrong), 0.1)) + run(fw, 0.2, start=0.1)
    assert world.motors == (0.0, 0.0)
    assert beats(out)[-1].rx_errors == 4
