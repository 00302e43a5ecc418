"""The records every part of trackd exchanges: raw samples, one record per policy tick, events.

These are the training data's schema: the daemon and the simulator produce them, the frame log
stores them, the learning pipeline reads them. Times are seconds on a monotonic clock (host
time for ``t``; the MCU's own millisecond counter for ``t_mcu_ms``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any, ClassVar

#: Bumped when a field changes meaning or disappears; additions keep it.
SCHEMA_VERSION = 1

MODE_MOBILITY = "mobility"
MODE_MANIPULATION = "manipulation"
MODES = (MODE_MOBILITY, MODE_MANIPULATION)

# Where the applied action of a tick came from, highest priority first.
SOURCE_ESTOP = "estop"
SOURCE_SAFE_STOP = "safe-stop"
SOURCE_TELEOP = "teleop"
SOURCE_OVERRIDE = "override"
SOURCE_POLICY = "policy"
SOURCES = (SOURCE_ESTOP, SOURCE_SAFE_STOP, SOURCE_TELEOP, SOURCE_OVERRIDE, SOURCE_POLICY)

#: Observation features, in order: o_t = [yaw − yaw_ref, pitch, roll, distance].
OBSERVATION_FEATURES = ("yaw_rel_deg", "pitch_deg", "roll_deg", "distance_cm")


class _Record:
    TYPE: ClassVar[str]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Any:
        names = {f.name for f in fields(cls)}  # type: ignore[arg-type]
        return cls(**{k: v for k, v in data.items() if k in names})


@dataclass(slots=True)
class ImuSample(_Record):
    TYPE: ClassVar[str] = "imu"
    t: float
    t_mcu_ms: int
    yaw_deg: float
    pitch_deg: float
    roll_deg: float


@dataclass(slots=True)
class SonarSample(_Record):
    """``distance_cm`` is NaN when the sonar heard no echo."""

    TYPE: ClassVar[str] = "sonar"
    t: float
    t_mcu_ms: int
    distance_cm: float


@dataclass(slots=True)
class Tick(_Record):
    """One policy tick: what the policy saw, what it proposed, and what was applied.

    ``proposed`` is the policy's action ID even when something else overrode it (an operator's
    correction is training data); it is None when no policy ran this tick.
    """

    TYPE: ClassVar[str] = "tick"
    t: float
    tick: int
    mode: str
    obs: list[float]
    obs_age_s: list[float]
    proposed: int | None
    applied: int
    source: str
    policy_latency_ms: float = 0.0
    health: list[str] = field(default_factory=list)


@dataclass(slots=True)
class Event(_Record):
    """Something that happened once: mode change, override, e-stop, fault, mark, ..."""

    TYPE: ClassVar[str] = "event"
    t: float
    kind: str
    message: str = ""
    data: dict[str, Any] = field(default_factory=dict)


RECORD_TYPES: dict[str, type[_Record]] = {c.TYPE: c for c in (ImuSample, SonarSample, Tick, Event)}

Record = ImuSample | SonarSample | Tick | Event
