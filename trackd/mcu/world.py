"""A world that stands still: the simulated MCU's sensors until (or instead of) the simulator.

It implements :class:`trackd.interfaces.WorldPort`: constant readings, and it remembers what it
was told to do, so tests can check what the MCU applied and when.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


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


def make_world(course: str = "paper-demo", seed: int = 0, primitives: object | None = None) -> object:
    """The simulator's world on ``course`` (``trackd.sim.build_world``); ``"stationary"`` — or a
    tree without the simulator — gives a :class:`StationaryWorld`."""
    if course == STATIONARY:
        return StationaryWorld()
    try:
        from trackd.sim import build_world
    except ImportError:
        return StationaryWorld()
    if primitives is not None:
        return build_world(course, seed, primitives=primitives)  # type: ignore[arg-type]
    return build_world(course, seed)
