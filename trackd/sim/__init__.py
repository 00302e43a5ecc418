"""The simulator: a tracked robot on a course, its sensors, a scripted expert and lockstep runs.

``build_world(course, seed)`` is what the simulated MCU and the lockstep runner drive.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from trackd.model.actions import PrimitiveTable
    from trackd.sim.course import Course
    from trackd.sim.sensors import ImuSettings
    from trackd.sim.world import SimWorld


def build_world(course: str | Course = "paper-demo", seed: int = 0, *,
                primitives: PrimitiveTable | None = None, imu: ImuSettings | None = None) -> SimWorld:
    """A fresh world on ``course`` (a shipped name, a TOML path, ``random:SEED[:DIFFICULTY]`` or a
    :class:`~trackd.sim.course.Course`); ``seed`` fixes the sensors' noise, ``imu`` picks the
    robot's IMU (default: the paper's MPU-6050)."""
    from trackd.sim.course import Course
    from trackd.sim.course_files import load_course
    from trackd.sim.world import SimWorld

    if not isinstance(course, Course):
        course = load_course(course)
    return SimWorld(course, seed, primitives=primitives, imu=imu.model(seed) if imu is not None else None)


__all__ = ["build_world"]
