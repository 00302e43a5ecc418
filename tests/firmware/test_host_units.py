"""The drivers' unit conversions (firmware/src/units.h), as docs/firmware.md states them: these are
what a builder wiring the parts, and the emulation rig standing in for them, must agree on."""

from __future__ import annotations

import ctypes
import struct

import pytest


def euler(lib, heading_q16: int, roll_q16: int, pitch_q16: int) -> tuple[int, int, int]:
    out = (ctypes.c_int16 * 3)()
    lib.host_euler(struct.pack("<hhh", heading_q16, roll_q16, pitch_q16), out)
    return tuple(out)


@pytest.mark.parametrize(("registers", "protocol"), [
    ((0, 0, 0), (0, 0, 0)),
    ((90 * 16, 0, 0), (-9000, 0, 0)),  # heading grows clockwise: 90 degrees right is yaw -90
    ((270 * 16, 0, 0), (9000, 0, 0)),
    ((180 * 16, 0, 0), (-18000, 0, 0)),  # wrapped into -18000..17999
    ((5759, 0, 0), (7, 0, 0)),  # 359.9375 degrees: -35993.75 truncated, wrapped
    ((0, 45 * 16, 0), (0, 4500, 0)),  # register 0x1C, the +-90 one, is the protocol's pitch
    ((0, -90 * 16, 0), (0, -9000, 0)),
    ((0, 0, 179 * 16), (0, 0, 17900)),  # register 0x1E, the +-180 one, is the protocol's roll
    ((0, 0, -180 * 16), (0, 0, -18000)),
    ((0, 0, 180 * 16), (0, 0, -18000)),
    ((0, 0, -3), (0, 0, -18)),  # 1/16 degree steps, truncated toward zero: -18.75 -> -18
])
def test_bno055_euler_registers_become_the_protocols_angles(host_lib, registers, protocol):
    assert euler(host_lib, *registers) == protocol


def test_every_heading_lands_in_the_protocols_yaw_range(host_lib):
    for heading in range(0, 5760, 7):
        yaw = euler(host_lib, heading, 0, 0)[0]
        assert -18000 <= yaw <= 17999
        assert abs((yaw + heading * 100 / 16) % 36000) < 7 or abs((yaw + heading * 100 / 16) % 36000 - 36000) < 7


def test_sonar_echo_width_in_4_us_counts_is_millimetres_at_343_m_s(host_lib):
    host_lib.host_echo_mm.restype = ctypes.c_uint16
    assert host_lib.host_echo_mm(0) == 0
    # 1234 mm is 7195 us of echo = 1798.8 counts of 4 us
    assert host_lib.host_echo_mm(round(1234 / 0.1715 / 4)) in (1233, 1234)
    assert host_lib.host_echo_mm(5832) == 4000  # 4 m, the part's range
    assert host_lib.host_echo_mm(5833) == 0xFFFF  # beyond it: no echo
    assert host_lib.host_echo_mm(9500) == 0xFFFF  # the ~38 ms pulse of a part that heard nothing


def test_servo_angles_are_500_to_2500_us_pulses_in_pca9685_counts(host_lib):
    host_lib.host_servo_counts.restype = ctypes.c_uint16
    assert host_lib.host_servo_counts(0) == 102  # 500 us of 20000 in 4096 steps
    assert host_lib.host_servo_counts(900) == 307  # 1500 us
    assert host_lib.host_servo_counts(1800) == 512  # 2500 us
    counts = [host_lib.host_servo_counts(t) for t in range(0, 1801)]
    assert counts == sorted(counts)
