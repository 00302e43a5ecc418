"""Sensor models: an MPU6050-like IMU and an HC-SR04-like sonar, with their faults.

Each model owns its random stream so that the number of reads of one sensor never shifts the
noise of another: a run is reproducible from its seed whatever the read rates.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from trackd.config.settings import setting


@dataclass
class ImuModel:
    """Euler angles with white noise, a drifting yaw bias and rare dropped reads."""

    noise_deg: float = 0.3
    yaw_noise_deg: float = 0.2
    #: Gyro-integrated yaw drifts: a constant rate plus a random walk.
    yaw_drift_deg_per_s: float = 0.01
    yaw_walk_deg: float = 0.01
    dropout: float = 0.005
    seed: int = 0

    def __post_init__(self) -> None:
        self._rng = random.Random(f"imu-{self.seed}")
        self.yaw_bias_deg = 0.0

    def advance(self, dt: float) -> None:
        self.yaw_bias_deg += self.yaw_drift_deg_per_s * dt

    def read(self, yaw: float, pitch: float, roll: float) -> tuple[float, float, float] | None:
        rng = self._rng
        if rng.random() < self.dropout:
            return None
        self.yaw_bias_deg += rng.gauss(0.0, self.yaw_walk_deg)
        y = yaw + self.yaw_bias_deg + rng.gauss(0.0, self.yaw_noise_deg)
        # The MPU6050's DMP reports yaw in (−180, 180].
        y = (y + 180.0) % 360.0 - 180.0
        return (y, pitch + rng.gauss(0.0, self.noise_deg), roll + rng.gauss(0.0, self.noise_deg))


#: The IMUs a simulated robot can carry (``[link.options.imu] kind``).
IMU_KINDS = ("mpu6050", "bno055")
#: Each kind's yaw drift (°/s) and random walk (° per read): an MPU-6050's yaw is its gyro
#: integrated, so it drifts; a BNO055 fuses its magnetometer in (NDOF), so its heading holds.
IMU_YAW_ERRORS = {"mpu6050": (ImuModel.yaw_drift_deg_per_s, ImuModel.yaw_walk_deg), "bno055": (0.0, 0.0)}


@dataclass
class ImuSettings:
    """The simulated robot's IMU: ``[link.options.imu]`` of the ``sim`` transport.

    ``kind`` picks the part; ``yaw_drift_deg_per_s`` and ``yaw_walk_deg``, when set, replace its
    yaw errors (to model a particular part)."""

    #: "mpu6050" (the paper's: gyro-integrated yaw, drifting) or "bno055" (a compass heading).
    kind: str = setting("mpu6050", choices=IMU_KINDS)
    #: The yaw's constant drift; unset: the kind's (0.01 °/s for the MPU-6050, 0 for the BNO055).
    yaw_drift_deg_per_s: float | None = setting(None, ge=-1.0, le=1.0)
    #: The yaw's random walk per read; unset: the kind's (0.01° for the MPU-6050, 0 for the BNO055).
    yaw_walk_deg: float | None = setting(None, ge=0.0, le=1.0)

    def model(self, seed: int) -> ImuModel:
        drift, walk = IMU_YAW_ERRORS[self.kind]
        return ImuModel(seed=seed,
                        yaw_drift_deg_per_s=drift if self.yaw_drift_deg_per_s is None else self.yaw_drift_deg_per_s,
                        yaw_walk_deg=walk if self.yaw_walk_deg is None else self.yaw_walk_deg)


@dataclass
class SonarModel:
    """One echo from the nearest surface in a cone, as an HC-SR04 reports it.

    Below ``min_cm`` it reads the minimum; beyond ``max_cm``, or off a surface met at a grazing
    angle, no echo (NaN). A few reads are lost, and a few are stray echoes anywhere in range.
    """

    min_cm: float = 2.0
    max_cm: float = 400.0
    half_cone_deg: float = 15.0
    #: Beyond this incidence the echo glances off the surface and never returns.
    max_incidence_deg: float = 40.0
    noise_cm: float = 0.3
    noise_fraction: float = 0.01
    dropout: float = 0.02
    outlier: float = 0.01
    seed: int = 0

    def __post_init__(self) -> None:
        self._rng = random.Random(f"sonar-{self.seed}")

    def true_range_cm(self, distance_cm: float, incidence_deg: float) -> float:
        """Range to a plane ``distance_cm`` away along its normal, the beam ``incidence_deg`` off it."""
        off = max(0.0, abs(incidence_deg) - self.half_cone_deg)
        if abs(incidence_deg) > self.max_incidence_deg + self.half_cone_deg or distance_cm < 0:
            return math.nan
        return distance_cm / math.cos(math.radians(off))

    def read(self, range_cm: float) -> float:
        rng = self._rng
        u = rng.random()
        if u < self.dropout:
            return math.nan
        if u < self.dropout + self.outlier:
            return rng.uniform(self.min_cm, self.max_cm)
        if math.isnan(range_cm) or range_cm > self.max_cm:
            return math.nan
        value = range_cm + rng.gauss(0.0, self.noise_cm + self.noise_fraction * range_cm)
        return max(self.min_cm, value)
