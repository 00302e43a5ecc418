"""The policy's observation o_t = [yaw − yaw_ref, pitch, roll, distance] from filtered samples.

The builder keeps the latest filtered IMU vector and accepted sonar distance with their times.
``yaw_ref`` is the first filtered yaw after start or after :meth:`ObservationBuilder.rebase`
(a resume), unless the config pins it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from trackd.core.filters import ButterworthLowPass, SonarFilter, YawUnwrapper, wrap_deg
from trackd.model.records import ImuSample, SonarSample

NAN = float("nan")


@dataclass(frozen=True, slots=True)
class Observation:
    values: list[float]
    """o_t in the order of :data:`trackd.model.records.OBSERVATION_FEATURES`; NaN where never measured."""
    ages_s: list[float]
    """How old each feature is at ``now`` (inf when never measured)."""

    @property
    def complete(self) -> bool:
        return all(math.isfinite(v) for v in self.values)

    def array(self) -> Any:
        import numpy as np

        return np.asarray(self.values, dtype=np.float32)


class ObservationBuilder:
    def __init__(
        self,
        imu_rate_hz: float,
        cutoff_hz: float,
        order: int = 1,
        sonar: SonarFilter | None = None,
        yaw_ref_deg: float | None = None,
    ) -> None:
        self.lowpass = ButterworthLowPass(cutoff_hz, imu_rate_hz, order, channels=3)
        self.unwrap = YawUnwrapper()
        self.sonar = sonar or SonarFilter()
        self.fixed_yaw_ref = yaw_ref_deg
        self.yaw_ref: float | None = yaw_ref_deg
        self._imu: tuple[float, float, float] | None = None
        self.imu_t = -math.inf
        """Host time of the latest IMU sample (any sample: the sensor is alive)."""
        self.sonar_t = -math.inf
        """Host time of the latest sonar sample, accepted or not."""
        self.distance_t = -math.inf
        self.distance_cm = NAN

    def on_imu(self, sample: ImuSample) -> None:
        values = (sample.yaw_deg, sample.pitch_deg, sample.roll_deg)
        if not all(math.isfinite(v) for v in values):
            return  # a corrupt sample must not poison the filter state forever
        yaw, pitch, roll = self.lowpass((self.unwrap(sample.yaw_deg), sample.pitch_deg, sample.roll_deg))
        self._imu = (float(yaw), float(pitch), float(roll))
        self.imu_t = sample.t
        if self.yaw_ref is None:
            self.yaw_ref = self._imu[0]

    def on_sonar(self, sample: SonarSample) -> None:
        self.sonar_t = sample.t
        accepted = self.sonar(sample.distance_cm)
        if accepted is not None:
            self.distance_cm = accepted
            self.distance_t = sample.t

    def rebase(self) -> None:
        """Take the next yaw as the reference again (after a resume), unless it is pinned."""
        if self.fixed_yaw_ref is None:
            self.yaw_ref = self._imu[0] if self._imu is not None else None

    def observe(self, now: float) -> Observation:
        if self._imu is None or self.yaw_ref is None:
            imu = [NAN, NAN, NAN]
        else:
            yaw, pitch, roll = self._imu
            imu = [wrap_deg(yaw - self.yaw_ref), pitch, roll]
        imu_age = now - self.imu_t
        return Observation(imu + [self.distance_cm], [imu_age, imu_age, imu_age, now - self.distance_t])
