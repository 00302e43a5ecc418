"""The world a simulated MCU drives (:class:`WorldPort`), and one that stands still.

:class:`WorldPort` is what the simulated MCU, its firmware model and the emulation rig need of a
world. The simulator's plugins offer the world they build under it, for the others of the same
process (``context.provide(WorldPort, world)``; the scripted expert, the web view's pose and
``trackd run --demo``'s line read it with ``context.capability(WorldPort)``).

:class:`StationaryWorld` implements it with constant readings, and it remembers what it was told
to do, so tests can check what the MCU applied and when.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    from trackd.model.actions import PrimitiveTable
    from trackd.sim.sensors import ImuSettings


@runtime_checkable
class WorldPort(Protocol):
    """The simulated world as a simulated MCU sees it: advance time, command, read sensors."""

    @property
    def time_s(self) -> float: ...
    def advance(self, dt: float) -> None: ...
    def set_motors(self, v_left: float, v_right: float) -> None: ...
    def set_arm(self, primitive_index: int) -> None: ...
    def read_imu(self) -> tuple[float, float, float] | None:
        """(yaw, pitch, roll) in degrees, or None for a dropped sample."""
        ...
    def read_sonar(self) -> float | None:
        """Distance in cm; NaN when no echo came back, None when the sensor does not answer."""
        ...


@dataclass
class StationaryWorld:
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    #: NaN: the sonar hears no echo.
    distance_cm: float = 120.0
    #: Every IMU read returns None (a dead IMU), for fault tests.
    imu_silent: bool = False
    #: Every sonar read returns None (the sensor does not answer at all: fault code 5).
    sonar_silent: bool = False
    #: The arm's servo driver does not answer (fault code 6).
    arm_fault: bool = False
    time_s: float = 0.0
    motors: tuple[float, float] = (0.0, 0.0)
    arm: int = 0
    #: (time_s, v_left, v_right) each time the motors changed.
    motor_log: list[tuple[float, float, float]] = field(default_factory=list)

    def advance(self, dt: float) -> None:
        if dt > 0:
            self.time_s += dt

    def set_motors(self, v_left: float, v_right: float) -> None:
        if (v_left, v_right) != self.motors:
            self.motor_log.append((self.time_s, v_left, v_right))
        self.motors = (v_left, v_right)

    def set_arm(self, primitive_index: int) -> None:
        self.arm = primitive_index

    def read_imu(self) -> tuple[float, float, float] | None:
        if self.imu_silent:
            return None
        return (self.yaw_deg, self.pitch_deg, self.roll_deg)

    def read_sonar(self) -> float | None:
        if self.sonar_silent:
            return None
        return self.distance_cm if not math.isnan(self.distance_cm) else math.nan


#: The course name that asks for :class:`StationaryWorld` instead of the simulator.
STATIONARY = "stationary"


def make_world(course: str = "paper-demo", seed: int = 0, primitives: PrimitiveTable | None = None,
               imu: ImuSettings | None = None) -> WorldPort:
    """The simulator's world on ``course`` (``trackd.sim.build_world``, its IMU ``imu``, a
    :class:`~trackd.sim.sensors.ImuSettings`); ``"stationary"`` — or a tree without the simulator —
    gives a :class:`StationaryWorld`."""
    if course == STATIONARY:
        return StationaryWorld()
    try:
        from trackd.sim import build_world
    except ImportError:
        return StationaryWorld()
    if primitives is not None:
        return build_world(course, seed, primitives=primitives, imu=imu)
    return build_world(course, seed, imu=imu)
