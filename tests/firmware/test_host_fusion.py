"""The MPU-6050 build's complementary filter (firmware/src/fusion.c), run on the host: the
protocol's signs from the chip's axes (x forward, y left, z up), the bias calibration, the
accelerometer's pull on pitch and roll, and the ranges of docs/protocol.md."""

from __future__ import annotations

import ctypes
import math

import pytest

LSB_PER_DPS = 16.4
ONE_G = 16384
SAMPLES = 100  # FUSION_CALIB_SAMPLES: 1 s at 100 Hz


class Fusion:
    def __init__(self, lib: ctypes.CDLL) -> None:
        self.lib = lib
        lib.host_fusion_update.argtypes = [ctypes.POINTER(ctypes.c_int16), ctypes.POINTER(ctypes.c_int16),
                                           ctypes.c_uint16]
        lib.host_fusion_calibrated.restype = ctypes.c_uint8
        lib.host_fusion_reset()

    def feed(self, acc=(0, 0, ONE_G), gyro=(0, 0, 0), n: int = 1, dt_ms: int = 10) -> None:
        a = (ctypes.c_int16 * 3)(*(int(round(v)) for v in acc))
        g = (ctypes.c_int16 * 3)(*(int(round(v)) for v in gyro))
        for _ in range(n):
            self.lib.host_fusion_update(a, g, dt_ms)

    def calibrate(self, bias=(0, 0, 0), acc=(0, 0, ONE_G)) -> None:
        self.feed(acc, bias, SAMPLES)
        assert self.lib.host_fusion_calibrated() == 1

    @property
    def angles(self) -> tuple[int, int, int]:
        out = (ctypes.c_int16 * 3)()
        self.lib.host_fusion_angles(out)
        return tuple(out)


@pytest.fixture
def fusion(host_lib) -> Fusion:
    return Fusion(host_lib)


def tilt(pitch_deg: float = 0.0, roll_deg: float = 0.0) -> tuple[float, float, float]:
    """The accelerometer at rest: gravity's reaction (up) in the chip's axes."""
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    return (ONE_G * math.sin(p), ONE_G * math.sin(r) * math.cos(p), ONE_G * math.cos(r) * math.cos(p))


def test_the_calibration_removes_the_gyros_offset(fusion):
    bias = (-150, 87, 203)  # -2.3, 1.3, 3.1 deg/s: a typical part's zero-rate output
    fusion.calibrate(bias)
    fusion.feed(gyro=bias, n=6000)  # a minute still
    assert fusion.angles == (0, 0, 0)


def test_yaw_holds_still_during_the_calibration_whatever_the_gyro_says(fusion):
    fusion.feed(gyro=(0, 0, 90 * LSB_PER_DPS), n=SAMPLES - 1)
    assert fusion.angles[0] == 0


def test_turning_left_makes_yaw_grow_and_right_makes_it_fall(fusion):
    fusion.calibrate()
    fusion.feed(gyro=(0, 0, 90 * LSB_PER_DPS), n=100)  # 90 deg/s counter-clockwise for 1 s
    assert abs(fusion.angles[0] - 9000) <= 5
    fusion.feed(gyro=(0, 0, -45 * LSB_PER_DPS), n=400)  # 180 deg clockwise
    assert abs(fusion.angles[0] - -9000) <= 5


def test_yaw_wraps_into_the_protocols_range(fusion):
    fusion.calibrate()
    fusion.feed(gyro=(0, 0, 100 * LSB_PER_DPS), n=200)  # 200 deg left is 160 deg right
    yaw = fusion.angles[0]
    assert -18000 <= yaw <= 17999 and abs(yaw - -16000) <= 10


@pytest.mark.parametrize(("pitch", "roll"), [(20.0, 0.0), (-35.0, 0.0), (0.0, 30.0), (0.0, -60.0), (15.0, -25.0)])
def test_nose_up_is_pitch_and_right_side_down_is_roll(fusion, pitch, roll):
    fusion.feed(tilt(pitch, roll))  # the first sample sets them from gravity
    _, p, r = fusion.angles
    assert abs(p - pitch * 100) <= 2 and abs(r - roll * 100) <= 2


def test_the_gyro_moves_pitch_and_roll_and_the_accelerometer_pulls_them_back(fusion):
    fusion.calibrate()
    # The gyro alone says nose up at 10 deg/s (a negative rate about y), gravity says level.
    fusion.feed(gyro=(0, -10 * LSB_PER_DPS, 0), n=10)
    assert 50 < fusion.angles[1] < 100  # under the 1 deg the gyro alone would give: pulled back
    fusion.feed(n=300)  # 3 s still, 6 time constants
    assert abs(fusion.angles[1]) <= 1
    fusion.feed(gyro=(10 * LSB_PER_DPS, 0, 0), n=10)  # about +x: right side down
    assert fusion.angles[2] > 50


def test_a_tilted_robot_turning_keeps_its_yaw_out_of_pitch(fusion):
    # Rolled 30 degrees, a turn shows on both the y and the z gyro; the kinematics sort it out.
    fusion.calibrate(acc=tilt(0, 30))
    r = math.radians(30)
    rate = 60 * LSB_PER_DPS
    fusion.feed(tilt(0, 30), (0, rate * math.sin(r), rate * math.cos(r)), n=100)
    yaw, pitch, roll = fusion.angles
    assert abs(yaw - 6000) <= 20 and abs(pitch) <= 20 and abs(roll - 3000) <= 20


def test_a_gap_in_the_samples_is_not_integrated_with_an_unknown_rate(fusion):
    fusion.calibrate()
    fusion.feed(gyro=(0, 0, 90 * LSB_PER_DPS), dt_ms=50)  # a missed read: the gap is bridged
    assert abs(fusion.angles[0] - 450) <= 1
    fusion.feed(gyro=(0, 0, 90 * LSB_PER_DPS), dt_ms=500)  # too long: the rate before it is unknown
    assert abs(fusion.angles[0] - 450) <= 1


def test_upside_down_roll_stays_in_range(fusion):
    fusion.feed((0, 0, -ONE_G))
    roll = fusion.angles[2]
    assert roll == -18000


def test_a_saturated_gyro_hands_pitch_and_roll_to_the_accelerometer_at_once(fusion):
    # Tipped onto its side faster than +-2000 deg/s: the gyro clips, gravity says where it is.
    fusion.calibrate()
    fusion.feed(tilt(0, -85), (-32768, 0, 0))
    _, pitch, roll = fusion.angles
    assert abs(roll - -8500) <= 2 and abs(pitch) <= 2
    fusion.feed(tilt(0, -85), n=10)
    assert abs(fusion.angles[2] - -8500) <= 5  # and it stays there
