"""The MPU-6050's sensors in the emulation rig: what its accelerometer and gyro measure.

The rig (firmware/rig/parts.c) holds the chip's registers; this model gives it, at the chip's
100 Hz sample rate, the specific force and the body rates of the world's attitude, with a bias
and noise, so the firmware's complementary filter (firmware/src/fusion.c) and its bias
calibration meet what a real part gives them:

* **gyro**: a zero-rate offset drawn per axis (±3 °/s; the datasheet allows ±20), white noise of
  0.05 °/s RMS (the datasheet's total RMS noise at 100 Hz), and the offset's slow wander, a
  random walk of 0.0004 °/s per √s (about 0.01 °/s after 10 minutes, the order of the bias
  instability measured on these parts; the datasheet gives none);
* **accelerometer**: gravity only (the robot's own accelerations are left out, so pitch and roll
  under acceleration read better here than on the robot), an offset of ±0.01 g per axis and
  0.003 g RMS of noise (400 µg/√Hz at the 44 Hz filter);
* **temperature**: 25 °C.

The world's attitude is its ground truth (``world.robot`` for the simulator, the attributes of a
:class:`~trackd.sim.mcu.world.StationaryWorld`), not its BNO055-like noisy reading; the rates are its
change between samples, turned into body rates with the same yaw–pitch–roll convention the
firmware's filter inverts; a jump of the simulator's robot reaches the gyro spread at
:data:`JUMP_RATE_DPS` (see there).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

#: The chip samples at 1 kHz / (1 + SMPLRT_DIV 9) = 100 Hz (firmware/avr/imu_mpu6050.c).
SAMPLE_S = 0.01
#: The simulator moves the robot discontinuously at times (it rights itself, or drops off a
#: block, in one step); a chassis takes tenths of a second. Such a jump reaches the gyro as a
#: turn at this rate, just inside the firmware's ±2000 °/s, over as many samples as it takes.
JUMP_RATE_DPS = 1900.0


@dataclass
class MpuNoise:
    gyro_offset_dps: float = 3.0
    gyro_noise_dps: float = 0.05
    gyro_walk_dps_per_sqrt_s: float = 0.0004
    accel_offset_g: float = 0.01
    accel_noise_g: float = 0.003

    @classmethod
    def none(cls) -> MpuNoise:
        """An ideal part: no offset, no noise (for tests of the filter's signs)."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0)


def true_attitude(world: object) -> tuple[float, float, float] | None:
    """The world's attitude in degrees (yaw, pitch, roll), without its IMU's noise."""
    robot = getattr(world, "robot", None)
    src = robot if robot is not None and hasattr(robot, "yaw_deg") else world
    if hasattr(src, "yaw_deg"):
        return (float(src.yaw_deg), float(getattr(src, "pitch_deg", 0.0)), float(getattr(src, "roll_deg", 0.0)))
    reader = getattr(world, "read_imu", None)
    return reader() if reader is not None else None


def _matrix(yaw_deg: float, pitch_deg: float, roll_deg: float) -> list[list[float]]:
    """Body to world: Rz(yaw) Ry(-pitch) Rx(roll), the chip's x forward, y left, z up (nose up is
    a negative rotation about y, right side down a positive one about x)."""
    cy, sy = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    cb, sb = math.cos(math.radians(-pitch_deg)), math.sin(math.radians(-pitch_deg))
    cr, sr = math.cos(math.radians(roll_deg)), math.sin(math.radians(roll_deg))
    return [[cy * cb, cy * sb * sr - sy * cr, cy * sb * cr + sy * sr],
            [sy * cb, sy * sb * sr + cy * cr, sy * sb * cr - cy * sr],
            [-sb, cb * sr, cb * cr]]


def _rotation_vector(a: list[list[float]], b: list[list[float]]) -> tuple[float, float, float]:
    """The rotation (radians, about the body's axes) that takes attitude a to attitude b."""
    d = [[sum(a[k][i] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]  # a^T b
    cos = max(-1.0, min(1.0, (d[0][0] + d[1][1] + d[2][2] - 1.0) / 2.0))
    angle = math.acos(cos)
    skew = (d[2][1] - d[1][2], d[0][2] - d[2][0], d[1][0] - d[0][1])
    if angle < 1e-9:
        return (skew[0] / 2, skew[1] / 2, skew[2] / 2)
    if math.pi - angle < 1e-6:  # half a turn: the axis from the diagonal
        axis = [math.sqrt(max(0.0, (d[i][i] + 1.0) / 2.0)) for i in range(3)]
        return (axis[0] * angle, axis[1] * angle, axis[2] * angle)
    k = angle / (2.0 * math.sin(angle))
    return (skew[0] * k, skew[1] * k, skew[2] * k)


@dataclass
class Mpu6050Model:
    """The accelerometer (g), gyro (°/s) and temperature (°C) the rig's MPU-6050 registers hold."""

    seed: int = 0
    noise: MpuNoise = field(default_factory=MpuNoise)
    accel_g: tuple[float, float, float] = (0.0, 0.0, 1.0)
    gyro_dps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    temp_c: float = 25.0

    def __post_init__(self) -> None:
        self._rng = random.Random(f"mpu6050:{self.seed}")
        n = self.noise
        self.gyro_bias = [self._rng.uniform(-n.gyro_offset_dps, n.gyro_offset_dps) for _ in range(3)]
        self.accel_bias = [self._rng.uniform(-n.accel_offset_g, n.accel_offset_g) for _ in range(3)]
        self._last: tuple[float, float, float] | None = None
        self._carry = [0.0, 0.0, 0.0]  # body rotation (degrees) still to reach the gyro
        self.next_s = 0.0

    def update(self, now_s: float, attitude: tuple[float, float, float] | None) -> None:
        """At each sample time: a new sample from the attitude now and its change since the last."""
        if now_s + 1e-9 < self.next_s:
            return
        self.next_s = (self.next_s if self.next_s > now_s - SAMPLE_S else now_s) + SAMPLE_S
        if attitude is None:
            attitude = self._last or (0.0, 0.0, 0.0)
        last = self._last or attitude
        self._last = attitude
        n, g = self.noise, self._rng.gauss
        walk = n.gyro_walk_dps_per_sqrt_s * math.sqrt(SAMPLE_S)
        if walk:
            self.gyro_bias = [b + g(0.0, walk) for b in self.gyro_bias]
        # The body turned from the last attitude to this one: R_last^T R_now, as a rotation vector
        # in the chip's axes (exact for any size of step, also for the simulator's jumps).
        body = _rotation_vector(_matrix(*last), _matrix(*attitude))
        _, pitch, roll = (math.radians(a) for a in attitude)
        up = (math.sin(pitch), math.sin(roll) * math.cos(pitch), math.cos(roll) * math.cos(pitch))
        # What is still to turn, spread over as many samples as it takes at JUMP_RATE_DPS on its
        # fastest axis: the whole rotation scaled at once, so that it stays a turn about one axis
        # (clipping each axis on its own would turn the body along another path, to another
        # attitude: a roll righted and a yaw kicked in one jump came out some 4° off in yaw).
        want = [math.degrees(w) / SAMPLE_S + c / SAMPLE_S for w, c in zip(body, self._carry)]
        fastest = max(abs(x) for x in want)
        scale = min(1.0, JUMP_RATE_DPS / fastest) if fastest > 0 else 1.0
        rates = [x * scale for x in want]
        self._carry = [(x - r) * SAMPLE_S for x, r in zip(want, rates)]
        self.gyro_dps = tuple(r + b + (g(0.0, n.gyro_noise_dps) if n.gyro_noise_dps else 0.0)
                              for r, b in zip(rates, self.gyro_bias))  # type: ignore[assignment]
        self.accel_g = tuple(u + b + (g(0.0, n.accel_noise_g) if n.accel_noise_g else 0.0)
                             for u, b in zip(up, self.accel_bias))  # type: ignore[assignment]
