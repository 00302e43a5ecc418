"""Sensor filters, sans-IO: an IMU low-pass with streaming state, yaw unwrapping, sonar outliers.

Each filter takes one sample at a time and keeps its own state, so the daemon (wall clock) and the
simulator's lockstep evaluator (virtual time) get the same numbers from the same samples.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from trackd.errors import InputError


def wrap_deg(angle: float) -> float:
    """``angle`` folded into [-180, 180)."""
    return (angle + 180.0) % 360.0 - 180.0


class YawUnwrapper:
    """Turns the IMU's yaw in (-180, 180] into a continuous angle.

    The low-pass must see a continuous signal: filtering 179° → -179° directly would sweep the
    estimate through 0° for several samples.
    """

    def __init__(self) -> None:
        self._last: float | None = None
        self._turns = 0.0

    def __call__(self, yaw_deg: float) -> float:
        if self._last is not None:
            self._turns += 360.0 * round((self._last - yaw_deg) / 360.0)
        self._last = yaw_deg
        return yaw_deg + self._turns

    def reset(self) -> None:
        self._last = None
        self._turns = 0.0


def check_cutoff(cutoff_hz: float, rate_hz: float) -> None:
    if not 0.0 < cutoff_hz < rate_hz / 2.0:
        raise InputError(
            f"low-pass cut-off {cutoff_hz:g} Hz must lie between 0 and half the sampling rate "
            f"({rate_hz / 2.0:g} Hz at {rate_hz:g} Hz); lower imu.cutoff_hz"
        )


class ButterworthLowPass:
    """A Butterworth low-pass over ``channels`` signals, one sample vector at a time.

    Designed with scipy (imported here, not at module level: plugin and CLI imports stay cheap)
    as second-order sections. The state starts at the steady state of the first sample, so a robot
    that starts tilted does not see a fake step from zero.
    """

    def __init__(self, cutoff_hz: float, rate_hz: float, order: int = 1, channels: int = 3) -> None:
        check_cutoff(cutoff_hz, rate_hz)
        if not 1 <= order <= 8:
            raise InputError(f"low-pass order must be 1..8, got {order}")
        import numpy as np
        from scipy import signal

        self.cutoff_hz = cutoff_hz
        self.rate_hz = rate_hz
        self.order = order
        self.channels = channels
        self._np = np
        self._sosfilt = signal.sosfilt
        self._sos = signal.butter(order, cutoff_hz, btype="low", fs=rate_hz, output="sos")
        # One steady-state template per unit input; scaled by the first sample.
        self._zi_unit = signal.sosfilt_zi(self._sos)
        self._zi: Any = None

    def reset(self) -> None:
        self._zi = None

    def __call__(self, values: Any) -> Any:
        """Filter one sample (a sequence of ``channels`` numbers); returns the filtered vector."""
        np = self._np
        x = np.asarray(values, dtype=float).reshape(self.channels, 1)
        if self._zi is None:
            # zi shape: (sections, channels, 2) once broadcast over the channel axis.
            self._zi = self._zi_unit[:, None, :] * x[None, :, :]
        y, self._zi = self._sosfilt(self._sos, x, axis=1, zi=self._zi)
        return y[:, 0]


@dataclass
class SonarFilter:
    """Rejects the HC-SR04's stray readings.

    A reading below ``min_cm`` is not measurable and is dropped. No echo (NaN) or a reading
    beyond ``max_cm`` means "nothing in range" and reads as ``max_cm``. A reading further than
    ``outlier_cm`` from the median of the recent accepted readings is an outlier and dropped —
    unless ``confirm`` such readings in a row agree with each other, which means the scene really
    changed (an obstacle came into view) and they become the new history.
    """

    min_cm: float = 2.0
    max_cm: float = 400.0
    outlier_cm: float = 40.0
    history: int = 5
    confirm: int = 3
    accepted: int = 0
    rejected: int = 0
    _recent: deque[float] = field(default_factory=deque)
    _pending: list[float] = field(default_factory=list)

    def __call__(self, distance_cm: float) -> float | None:
        """The accepted distance, or None when this reading was rejected."""
        if math.isnan(distance_cm) or distance_cm > self.max_cm:
            distance_cm = self.max_cm
        elif distance_cm < self.min_cm:
            self.rejected += 1
            return None
        if self._recent and abs(distance_cm - _median(self._recent)) > self.outlier_cm:
            if self._pending and abs(distance_cm - _median(self._pending)) > self.outlier_cm:
                self._pending.clear()
            self._pending.append(distance_cm)
            if len(self._pending) < self.confirm:
                self.rejected += 1
                return None
            self._recent.clear()
            self._recent.extend(self._pending)
        self._pending.clear()
        self._recent.append(distance_cm)
        while len(self._recent) > self.history:
            self._recent.popleft()
        self.accepted += 1
        return distance_cm

    def reset(self) -> None:
        self._recent.clear()
        self._pending.clear()


def _median(values: Any) -> float:
    ordered = sorted(values)
    n = len(ordered)
    mid = n // 2
    return ordered[mid] if n % 2 else (ordered[mid - 1] + ordered[mid]) / 2.0
