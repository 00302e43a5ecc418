"""Mission controllers ``delivery`` (the paper's state machine) and ``mobility-only``.

``delivery``: the robot starts in mobility. When it faces the wall — distance below ``wall_cm``
for ``hold_ticks`` consecutive ticks — it switches to manipulation and starts a timer; when the
timer runs out it switches back to mobility. It does not arm again until the distance has risen
above ``wall_cm + rearm_margin_cm`` (the mobility policy backs away), so one approach gives one
delivery. The controller calls ``reset`` on the policy of the new mode at every switch, so its
observation window starts afresh.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from trackd import hookimpl
from trackd.config.settings import setting
from trackd.interfaces import MissionStep, PluginContext
from trackd.model.records import MODE_MANIPULATION, MODE_MOBILITY

DISTANCE = 3  # index of distance_cm in o_t


@dataclass
class DeliveryOptions:
    #: The paper's wall: closer than 15 cm.
    wall_cm: float = setting(15.0, gt=0, le=400)
    #: Ticks the wall must be seen in a row, so one short sonar dip does not start a delivery.
    hold_ticks: int = setting(3, ge=1, le=100)
    #: The manipulation timer: the paper's 5 s deliver primitive plus 1 s for the manipulation
    #: controller to start it. Policies restart their window at every switch and answer idle
    #: until it is full, so with a windowed policy of m ticks this must be at least
    #: (m - 1) / tick rate + 5 s: 10.5 s for the paper's m = 55 at 10 Hz.
    manipulation_s: float = setting(6.0, gt=0, le=120)
    #: Hysteresis before the next delivery may start.
    rearm_margin_cm: float = setting(10.0, ge=0, le=400)


class DeliveryMission:
    def __init__(self, options: DeliveryOptions | None = None) -> None:
        self.options = options or DeliveryOptions()
        self.mode = MODE_MOBILITY
        self.deliveries = 0
        self._near_ticks = 0
        self._armed = True
        self._manipulation_until = 0.0

    def reset(self, now: float) -> None:
        self.mode = MODE_MOBILITY
        self._near_ticks = 0
        self._armed = True
        self._manipulation_until = 0.0

    def update(self, now: float, observation: Any, applied_action: int) -> MissionStep:
        opts = self.options
        distance = float(observation[DISTANCE])
        if self.mode == MODE_MANIPULATION:
            if now >= self._manipulation_until:
                self.mode = MODE_MOBILITY
                self.deliveries += 1
                return MissionStep(self.mode, True, f"manipulation timer ({opts.manipulation_s:g} s) done")
            return MissionStep(self.mode)
        if not math.isfinite(distance):
            self._near_ticks = 0
            return MissionStep(self.mode)
        if not self._armed:
            if distance > opts.wall_cm + opts.rearm_margin_cm:
                self._armed = True
            return MissionStep(self.mode)
        self._near_ticks = self._near_ticks + 1 if distance < opts.wall_cm else 0
        if self._near_ticks >= opts.hold_ticks:
            self.mode = MODE_MANIPULATION
            self._near_ticks = 0
            self._armed = False
            self._manipulation_until = now + opts.manipulation_s
            return MissionStep(
                self.mode, True, f"facing the wall: {distance:.1f} cm < {opts.wall_cm:g} cm for {opts.hold_ticks} ticks"
            )
        return MissionStep(self.mode)


class MobilityOnlyMission:
    """Always mobility: for courses without a delivery, and to prove the controller is pluggable."""

    mode = MODE_MOBILITY

    def reset(self, now: float) -> None:
        pass

    def update(self, now: float, observation: Any, applied_action: int) -> MissionStep:
        return MissionStep(MODE_MOBILITY)


def make_delivery(options: DeliveryOptions | None, context: PluginContext) -> DeliveryMission:
    return DeliveryMission(options)


def make_mobility_only(options: None, context: PluginContext) -> MobilityOnlyMission:
    return MobilityOnlyMission()


@hookimpl
def trackd_register_missions(register: Callable[..., None]) -> None:
    register(
        "delivery",
        make_delivery,
        options=DeliveryOptions,
        description="the paper's FSM: mobility until facing the wall, then manipulation on a timer",
    )
    register("mobility-only", make_mobility_only, description="always the mobility policy")
