"""What one tick sends to the actuators: its own module so the tick step (trackd.core.tick) and
the controller that decides it (trackd.core.controller) both name it without importing each other."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Actuation:
    """What to send to the MCU for one tick. ``arm`` is None: hold (send nothing to the arm)."""

    v_left: int
    v_right: int
    arm: int | None
    stop: bool
