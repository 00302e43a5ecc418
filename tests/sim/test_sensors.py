"""Sensor models: HC-SR04 range limits, cone, dropouts and outliers; IMU noise, drift, wrap."""

from __future__ import annotations

import math
import statistics

from trackd.sim import build_world
from trackd.sim.sensors import ImuModel, SonarModel


def test_sonar_reads_the_wall_within_its_range_and_cone():
    quiet = SonarModel(dropout=0.0, outlier=0.0, noise_cm=0.0, noise_fraction=0.0)
    assert quiet.read(quiet.true_range_cm(100.0, 0.0)) == 100.0
    assert quiet.read(quiet.true_range_cm(100.0, 10.0)) == 100.0  # inside the 15° cone: perpendicular echo
    assert quiet.true_range_cm(100.0, 25.0) > 100.0  # the cone's edge meets the wall further away
    assert math.isnan(quiet.true_range_cm(100.0, 60.0))  # grazing: the echo glances off
    assert math.isnan(quiet.read(450.0))  # beyond 400 cm: no echo
    assert quiet.read(0.5) == 2.0  # closer than 2 cm reads the minimum


def test_sonar_faults_at_their_rates():
    sonar = SonarModel(seed=1)
    reads = [sonar.read(100.0) for _ in range(20000)]
    lost = sum(math.isnan(r) for r in reads) / len(reads)
    stray = sum(not math.isnan(r) and abs(r - 100.0) > 10 for r in reads) / len(reads)
    assert 0.015 < lost < 0.025 and 0.005 < stray < 0.015
    good = [r for r in reads if not math.isnan(r) and abs(r - 100.0) <= 10]
    assert 0.9 < statistics.pstdev(good) < 1.7  # 0.3 cm + 1 % of the distance


def test_imu_noise_drift_dropouts_and_wrap():
    imu = ImuModel(seed=2)
    reads = [imu.read(179.9, 5.0, -3.0) for _ in range(3000)]
    lost = [r for r in reads if r is None]
    assert 5 <= len(lost) <= 30  # 0.5 %
    yaws = [r[0] for r in reads if r is not None]
    assert all(-180.0 <= y < 180.0 for y in yaws)  # the DMP's range
    assert any(y < 0 for y in yaws)  # wrapped around from +180
    pitches = [r[1] for r in reads if r is not None]
    assert abs(statistics.fmean(pitches) - 5.0) < 0.05 and 0.2 < statistics.pstdev(pitches) < 0.4
    drifting = ImuModel(seed=2, yaw_walk_deg=0.0)
    drifting.advance(600.0)
    assert abs(drifting.yaw_bias_deg - 6.0) < 1e-9  # 0.01 °/s for ten minutes


def test_world_sensors_see_the_robot_and_the_door():
    world = build_world("paper-demo", 0)
    world.sonar.dropout = world.sonar.outlier = 0.0
    assert math.isnan(world.read_sonar())  # 8.6 m: out of range
    world.robot.x = world.course.wall_x - 1.15  # front 1 m from the door
    assert abs(world.read_sonar() - 100.0) < 5
    yaw, pitch, roll = world.read_imu() or (None, None, None)
    assert abs(yaw) < 2 and abs(pitch) < 2 and abs(roll) < 2


def test_same_seed_same_noise_other_seed_other_noise():
    def stream(seed):
        world = build_world("paper-demo", seed)
        return [world.read_imu() for _ in range(50)], [world.read_sonar() for _ in range(50)]

    assert repr(stream(4)) == repr(stream(4))
    assert repr(stream(4)) != repr(stream(5))


def test_sonar_after_a_full_turn_sees_the_door_again():
    world = build_world("paper-demo", 0)
    world.sonar.dropout = world.sonar.outlier = 0.0
    world.robot.x = world.course.wall_x - 1.15
    world.robot.yaw_deg = 360.0
    assert abs(world.read_sonar() - 100.0) < 5
    world.robot.yaw_deg = 180.0  # facing back down the corridor: nothing in range
    assert math.isnan(world.read_sonar())
