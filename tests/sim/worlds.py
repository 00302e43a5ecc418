"""Small worlds and a tick loop for the simulator's tests."""

from __future__ import annotations

from trackd.model.actions import Action
from trackd.sim.course import Course, Feature, build_blocks
from trackd.sim.world import SimWorld


def course_with(*features: Feature, length_m: float = 4.0, width_m: float = 0.9, limit_s: float = 120.0) -> Course:
    return Course("t", length_m, width_m, limit_s, features, "", build_blocks(features, width_m))


def world_with(*features: Feature, **kwargs) -> SimWorld:
    return SimWorld(course_with(*features, **kwargs), seed=0)


def drive(world: SimWorld, action_id: int, seconds: float, dt: float = 0.1) -> None:
    """Hold one action for ``seconds`` (or until the run ends), as the tick loop would."""
    action = Action.from_id(action_id)
    steps = round(seconds / dt)
    for _ in range(steps):
        if world.outcome is not None:
            return
        world.set_motors(*action.motors())
        world.set_arm(action.arm)
        world.advance(dt)
