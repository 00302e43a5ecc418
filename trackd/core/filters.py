"""Sensor filters, sans-IO: a Butterworth IMU low-pass with streaming state, yaw unwrapping,
sonar outliers.

Each filter takes one sample at a time and keeps its own state, so the daemon (wall clock) and the
simulator's lockstep evaluator (virtual time) get the same numbers from the same samples.
"""

from __future__ import annotations

import cmath
import math
from collections import deque
from collections.abc import Sequence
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


def butterworth_sections(order: int, cutoff_hz: float, rate_hz: float) -> list[tuple[float, float, float, float, float]]:
    """A digital Butterworth low-pass as second-order sections ``(b0, b1, b2, a1, a2)``.

    The analog prototype's poles, pre-warped to the cut-off, through the bilinear transform;
    zeros at z = -1; each section scaled to unit gain at DC. This is the design
    ``scipy.signal.butter(order, cutoff_hz, fs=rate_hz, output="sos")`` makes (the tests compare
    the two); done here because importing scipy.signal costs the daemon ~1 s and ~50 MB.
    """
    check_cutoff(cutoff_hz, rate_hz)
    fs2 = 2.0 * rate_hz
    warped = fs2 * math.tan(math.pi * cutoff_hz / rate_hz)
    sections = []
    for k in range(order // 2):
        s = warped * cmath.exp(1j * math.pi * (2 * k + order + 1) / (2 * order))
        z = (fs2 + s) / (fs2 - s)
        a1, a2 = -2.0 * z.real, abs(z) ** 2
        g = (1.0 + a1 + a2) / 4.0
        sections.append((g, 2.0 * g, g, a1, a2))
    if order % 2:
        z = (fs2 - warped) / (fs2 + warped)  # the real pole s = -warped
        g = (1.0 - z) / 2.0
        sections.append((g, g, 0.0, -z, 0.0))
    return sections


class ButterworthLowPass:
    """A Butterworth low-pass over ``channels`` signals, one sample vector at a time.

    Second-order sections in transposed direct form II, in plain Python (a few multiplications
    per channel: cheaper than any array call at 30 Hz). The state starts at the steady state of
    the first sample, so a robot that starts tilted does not see a fake step from zero.
    """

    def __init__(self, cutoff_hz: float, rate_hz: float, order: int = 1, channels: int = 3) -> None:
        if not 1 <= order <= 8:
            raise InputError(f"low-pass order must be 1..8, got {order}")
        self.cutoff_hz = cutoff_hz
        self.rate_hz = rate_hz
        self.order = order
        self.channels = channels
        self.sections = butterworth_sections(order, cutoff_hz, rate_hz)
        # state[channel][section] = [s1, s2]
        self._state: list[list[list[float]]] | None = None

    def reset(self) -> None:
        self._state = None

    def __call__(self, values: Sequence[float]) -> list[float]:
        """Filter one sample (``channels`` numbers); returns the filtered values."""
        if len(values) != self.channels:
            raise ValueError(f"expected {self.channels} values, got {len(values)}")
        if self._state is None:
            self._state = [
                [[(b1 - a1 + b2 - a2) * x, (b2 - a2) * x] for b0, b1, b2, a1, a2 in self.sections]
                for x in map(float, values)
            ]
        out = []
        for x, states in zip(values, self._state):
            y = float(x)
            for (b0, b1, b2, a1, a2), state in zip(self.sections, states):
                x_in = y
                y = b0 * x_in + state[0]
                state[0] = b1 * x_in - a1 * y + state[1]
                state[1] = b2 * x_in - a2 * y
            out.append(y)
        return out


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
    return float(ordered[mid] if n % 2 else (ordered[mid - 1] + ordered[mid]) / 2.0)
