"""The MPU-6050 build (the default) on the emulation rig: the rig's MPU-6050 measures the world's
attitude (gravity and body rates, with offset and noise: trackd/sim/mcu/rig_mpu.py), and the
firmware's fused ImuReports follow the world in the protocol's signs."""

from __future__ import annotations

import math

import pytest

from trackd.mcu import wire as p
from trackd.sim.mcu.rig_mpu import Mpu6050Model, MpuNoise
from trackd.sim.mcu.rig_world import still_yaw
from trackd.sim.mcu.world import StationaryWorld

from .rig_helpers import open_session, rig_binary  # noqa: F401  (fixture)

pytestmark = pytest.mark.timeout(180)


def test_the_emulated_part_measures_gravity_and_body_rates():
    m = Mpu6050Model(noise=MpuNoise.none())
    m.update(0.0, (0.0, 0.0, 0.0))
    assert m.accel_g == pytest.approx((0.0, 0.0, 1.0)) and m.gyro_dps == pytest.approx((0.0, 0.0, 0.0))
    m.update(0.01, (0.5, 0.0, 0.0))  # 0.5 degree left in 10 ms
    assert m.gyro_dps == pytest.approx((0.0, 0.0, 50.0))
    m.update(0.02, (0.5, 10.0, 0.0))  # nose up: gravity's reaction gains +x, the rate is about -y
    assert m.accel_g[0] == pytest.approx(math.sin(math.radians(10))) and m.gyro_dps[1] < -900
    m.update(0.03, (0.5, 10.0, 5.0))  # right side down: +y up, the rate is about +x
    assert m.accel_g[1] > 0 and m.gyro_dps[0] > 400
    noisy = Mpu6050Model(seed=3)
    assert any(abs(b) > 0.1 for b in noisy.gyro_bias) and noisy.gyro_bias != Mpu6050Model(seed=4).gyro_bias


def test_a_jump_of_the_simulated_robot_reaches_the_gyro_whole_at_its_full_scale_rate():
    # The simulator rights a robot, or drops it off a block, in one step: the gyro must still
    # see the whole turn (spread over a few samples) or the firmware's yaw keeps the difference.
    m = Mpu6050Model(noise=MpuNoise.none())
    m.update(0.0, (0.0, 0.0, 0.0))
    turned = 0.0
    for k in range(1, 10):
        m.update(k * 0.01, (37.0, 0.0, 0.0))
        assert abs(m.gyro_dps[2]) <= 1900.0
        turned += m.gyro_dps[2] * 0.01
    assert turned == pytest.approx(37.0)


def _rotate(r: list[list[float]], w_deg: tuple[float, ...]) -> list[list[float]]:
    """r times the rotation of the body by the rotation vector w (degrees, body axes)."""
    angle = math.radians(math.sqrt(sum(x * x for x in w_deg)))
    if angle == 0:
        return r
    kx, ky, kz = (math.radians(x) / angle for x in w_deg)
    c, s, v = math.cos(angle), math.sin(angle), 1 - math.cos(angle)
    step = [[c + kx * kx * v, kx * ky * v - kz * s, kx * kz * v + ky * s],
            [ky * kx * v + kz * s, c + ky * ky * v, ky * kz * v - kx * s],
            [kz * kx * v - ky * s, kz * ky * v + kx * s, c + kz * kz * v]]
    return [[sum(r[i][k] * step[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def test_a_jump_on_two_axes_at_once_turns_the_body_to_where_the_world_went():
    # The simulator's recovery rights a toppled robot and kicks its yaw in one step: spread at
    # the gyro's full-scale rate, the turn must stay one turn about one axis, so that the rates
    # the firmware integrates end where the world did (clipping each axis on its own took the
    # body along another path, and the MPU-6050 build's yaw kept some 4 degrees of it).
    from trackd.sim.mcu.rig_mpu import _matrix

    m = Mpu6050Model(noise=MpuNoise.none())
    m.update(0.0, (0.0, 0.0, -85.0))
    body = _matrix(0.0, 0.0, -85.0)
    for k in range(1, 20):
        m.update(k * 0.01, (-32.0, 0.0, 0.0))
        assert max(abs(g) for g in m.gyro_dps) <= 1900.0 + 1e-6
        body = _rotate(body, tuple(g * 0.01 for g in m.gyro_dps))
    want = _matrix(-32.0, 0.0, 0.0)
    trace = sum(body[k][i] * want[k][i] for i in range(3) for k in range(3))  # trace of body^T want
    off_deg = math.degrees(math.acos(max(-1.0, min(1.0, (trace - 1) / 2))))
    assert off_deg < 0.5, off_deg


def test_the_mpu6050_builds_reports_follow_the_world(firmware_elf, rig_binary):  # noqa: F811
    # Power-up facing -135.5 degrees: with no magnetometer, yaw counts from where it started.
    world = StationaryWorld(yaw_deg=-135.5, pitch_deg=0.0, roll_deg=0.0)
    fw = open_session(firmware_elf, world, rig=rig_binary)
    try:
        assert fw.handshake().result == p.HELLO_ACCEPTED

        def move(seconds: float, yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> p.ImuReport:
            for i in range(round(seconds / 0.01)):
                if i % 25 == 0:
                    fw.send(p.HostHeartbeat(0))  # keep the session open
                world.yaw_deg += yaw * 0.01
                world.pitch_deg += pitch * 0.01
                world.roll_deg += roll * 0.01
                fw.run(0.01)
            return fw.of(p.ImuReport)[-1].message

        first = move(1.2)  # past the 1 s calibration
        assert abs(first.yaw) <= 5 and abs(first.pitch) <= 100 and abs(first.roll) <= 100
        left = move(1.0, yaw=90.0)
        left = move(0.2)
        assert abs(left.yaw - 9000) <= 50, left  # turn left: yaw grows
        right = move(1.0, yaw=-120.0)
        right = move(0.2)
        assert abs(right.yaw - -3000) <= 50, right
        tilted = move(1.0, pitch=20.0, roll=-30.0)
        tilted = move(1.5)  # the accelerometer's pull settles in a few 0.5 s time constants
        # Nose up: pitch grows; left side down: roll falls; the offsets are within 0.01 g (0.6 deg).
        assert abs(tilted.pitch - 2000) <= 100 and abs(tilted.roll - -3000) <= 100, tilted
        assert abs(tilted.yaw - -3000) <= 50, tilted  # tilting is no turn
        # One dropped read in a turn (the chip does not answer for one IMU period): the next
        # sample integrates the gap, and at most one period goes without a report.
        since = fw.now
        move(0.5, yaw=60.0)
        world.imu_silent = True
        move(0.03, yaw=60.0)
        world.imu_silent = False
        turned = move(0.47, yaw=60.0)
        turned = move(0.2)
        assert abs(turned.yaw - 3000) <= 100, turned
        stamps = [r.message.t_ms for r in fw.of(p.ImuReport, since)]
        assert max(b - a for a, b in zip(stamps, stamps[1:])) <= 70, stamps
        world.imu_silent = True
        since = fw.now
        move(0.6)
        assert not fw.of(p.ImuReport, since + 0.1)
        assert p.FAULT_IMU in [r.message.code for r in fw.of(p.FaultReport, since)]
        world.imu_silent = False
        back = move(0.5)
        assert fw.of(p.ImuReport, fw.now - 0.1) and abs(back.yaw - 3000) <= 100, back  # re-initialised
    finally:
        fw.bridge.close()


def test_a_still_robots_yaw_barely_drifts(firmware_elf, rig_binary):  # noqa: F811
    # docs/firmware.md states the 10-minute figure (bench/bench_firmware_rig.py --drift-only);
    # 20 s here keeps the suite short.
    yaw = still_yaw(str(firmware_elf), 20.0, seed=0, rig=str(rig_binary))
    assert len(yaw) >= 550
    after = [y for t, y in yaw if t >= 1.1]
    assert all(y == 0 for t, y in yaw if t < 1.0)  # still calibrating: held at 0
    assert max(abs(y) for y in after) <= 50  # under half a degree
