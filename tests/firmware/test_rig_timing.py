"""The real firmware's safety timings and motor output, on the emulated chip, in emulated time.

Measured at the pins: the TB6612FNG's PWM (OCR0A/OCR0B with Timer0's output compare) and
direction lines, as the rig reads them back after each step.
"""

from __future__ import annotations

import pytest

from trackd.mcu import wire as p
from trackd.sim.mcu.firmware import pwm_duty

from .rig_helpers import BYTE_S, open_session, rig_binary  # noqa: F401  (fixture)

pytestmark = pytest.mark.timeout(240)


@pytest.fixture(params=["mpu6050", "bno055"])
def fw(request, rig_binary):  # noqa: F811
    """Both builds: the IMU driver is the only difference, and it must cost no timing."""
    elf = request.getfixturevalue("firmware_elf" if request.param == "mpu6050" else "firmware_elf_bno055")
    session = open_session(elf, rig=rig_binary, step_us=100)
    yield session
    session.bridge.close()


def test_deadman_stops_the_tracks_300_ms_after_the_last_motor_command(fw):
    assert fw.handshake().result == p.HELLO_ACCEPTED
    for _ in range(4):
        fw.send(p.MotorCommand(600, -600))
        fw.run(0.1)
        assert fw.bridge.pins.motor_duty() == (pwm_duty(600), pwm_duty(-600))
    fw.send(p.MotorCommand(600, -600))
    last = fw.sent_at
    tripped = fw.run_until(lambda: fw.bridge.pins.motor_duty() == (0, 0), 1.0)
    # The rig reads the pins every 0.1 ms; the firmware's clock ticks every 1 ms.
    assert abs((tripped - last) - 0.300) <= 0.002, f"dead-man tripped {1000 * (tripped - last):.2f} ms after the command"
    print(f"dead-man: tracks stopped {1000 * (tripped - last):.2f} ms after the last MotorCommand (emulated)")
    fw.run(0.01)
    faults = [r.message for r in fw.of(p.FaultReport, last)]
    assert [f.code for f in faults] == [p.FAULT_DEADMAN]
    assert abs(faults[0].detail - 300) <= 1
    assert fw.bridge.pins.directions() == ((False, False), (False, False))


def test_session_times_out_1_s_after_the_last_frame(fw):
    assert fw.handshake().result == p.HELLO_ACCEPTED
    fw.send(p.MotorCommand(300, 300))
    fw.run(0.2)
    fw.send(p.HostHeartbeat(200))  # keeps the session, not the motors
    last = fw.sent_at

    def ended() -> bool:
        return any(r.message.state == p.MCU_AWAITING_HELLO for r in fw.of(p.Heartbeat, last))

    fw.run_until(ended, 1.5)
    beat = next(r for r in fw.of(p.Heartbeat, last) if r.message.state == p.MCU_AWAITING_HELLO)
    # The Heartbeat left the UART (16 bytes) before this step ended; a report queued ahead of
    # it may have delayed it by one more frame.
    frame_s = len(p.encode_messages([beat.message])) * BYTE_S
    expired = beat.t - frame_s - last
    print(f"session timeout: expired {1000 * expired:.2f} ms after the last frame (emulated)")
    assert 0.998 <= expired <= 1.002 + 2 * frame_s, f"session expired {1000 * expired:.2f} ms after the last frame"
    # No session: commands are ignored until a new Hello, which is accepted.
    fw.send(p.MotorCommand(500, 500))
    fw.run(0.05)
    assert fw.bridge.pins.motor_duty() == (0, 0)
    assert fw.handshake().result == p.HELLO_ACCEPTED
    fw.send(p.MotorCommand(500, 500))
    fw.run(0.01)
    assert fw.bridge.pins.motor_duty() == (pwm_duty(500), pwm_duty(500))


@pytest.mark.parametrize("garbage", [
    bytes(range(1, 40)),                              # no delimiter: swallows the next frame
    b"\x00\x07\x99\x00\x01\x02\x03\x00\x00\x11\x22",  # delimiters inside, a stub at the end
    bytes([0xA5] * 300),                               # oversize, no delimiter
    bytes([0x55, 0x00] * 40),                          # one-byte frames
])
def test_link_resyncs_after_garbage_within_one_frame(fw, garbage):
    assert fw.handshake().result == p.HELLO_ACCEPTED
    before = fw.stats()
    # The frame right after garbage may be lost (it ends the garbage's frame); the next is not.
    fw.send(p.MotorCommand(100, 100), p.MotorCommand(200, 200), raw=garbage)
    fw.run(fw.sent_at - fw.now + 0.003)
    assert fw.bridge.pins.motor_duty() == (pwm_duty(200), pwm_duty(200))
    after = fw.stats()
    applied = after["frames_ok"] - before["frames_ok"]
    assert applied >= 1
    if garbage.endswith(b"\x00"):
        assert applied == 2
    discarded = sum(after[k] - before[k] for k in after if k.startswith("frames_") and k not in ("frames_ok", "frames_ignored"))
    assert discarded >= 1, "the garbage was not counted"


def test_motor_pwm_duty_follows_the_command_across_the_whole_range(fw):
    assert fw.handshake().result == p.HELLO_ACCEPTED
    fw.bridge.step_us = 1000
    worst = 0
    for v in range(-1000, 1001):
        fw.send(p.MotorCommand(v, -v))
        fw.run(0.0005)
        left, right = fw.bridge.pins.motor_duty()
        want_l, want_r = pwm_duty(v), pwm_duty(-v)
        assert abs(left - want_l) <= 1 and abs(right - want_r) <= 1, (v, left, right)
        worst = max(worst, abs(left - want_l), abs(right - want_r))
        (in1, in2), (bin1, bin2) = fw.bridge.pins.directions()
        assert (in1, in2) == (v > 0, v < 0), (v, in1, in2)
        assert (bin1, bin2) == (v < 0, v > 0), (v, bin1, bin2)
    assert fw.bridge.pins.portb & (1 << 2), "STBY low while driving"
    print(f"PWM duty: worst deviation {worst} count(s) over -1000..1000")
