"""The world's physics make the paper's skills necessary: each rule, with and without the skill."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trackd.model.actions import action_id
from trackd.sim import build_world
from trackd.sim.course import Feature
from trackd.sim.world import (
    DELIVERED,
    FAILURES,
    HIT_WALL,
    LEFT_CORRIDOR,
    STALLED,
    TIMEOUT,
    TIPPED_BACKWARDS,
    TOPPLED,
)

from .worlds import drive, world_with

FORWARD, BACK_UP, STOP = action_id(0, 0, 1), action_id(0, 0, -1), action_id(0, 0, 0)
TURN_LEFT, TURN_RIGHT = action_id(0, -1, 0), action_id(0, 1, 0)
ARM_BACK, ARM_BACK_FORWARD = action_id(1, 0, 0), action_id(1, 0, 1)
RECOVER_LEFT, RECOVER_RIGHT, DELIVER = action_id(2, 0, 0), action_id(3, 0, 0), action_id(4, 0, 0)


def test_zero_command_moves_nothing():
    world = build_world("paper-demo", seed=3)
    start = (world.robot.x, world.robot.y, world.robot.yaw_deg)
    drive(world, STOP, 60.0)
    assert (world.robot.x, world.robot.y, world.robot.yaw_deg) == start
    assert world.outcome is None
    assert world.time_s == pytest.approx(60.0)


def test_course_times_out_when_the_robot_never_arrives():
    world = world_with(limit_s=5.0)
    drive(world, STOP, 10.0)
    assert world.outcome == TIMEOUT


@pytest.mark.parametrize(("angle", "lo", "hi"), [(20.0, 0.4, 0.6), (90.0, 1.9, 2.2)])
def test_turning_in_place_takes_the_papers_steering_durations(angle, lo, hi):
    world = world_with()
    world.set_motors(-1, 1)
    while world.robot.yaw_deg < angle:
        world.advance(0.01)
    assert lo <= world.time_s <= hi  # virtual seconds: Table "Duration for some actions", 0.5–2.1 s


def test_steer_signs_follow_the_mixer():
    world = world_with()
    drive(world, TURN_LEFT, 0.5)
    assert world.robot.yaw_deg > 15  # left is counter-clockwise, positive yaw
    drive(world, TURN_RIGHT, 1.0)
    assert world.robot.yaw_deg < -15


def test_small_obstacle_is_driven_over_with_a_pitch_bump():
    world = world_with(Feature("small", 1.0, height_cm=3.0, length_cm=8.0))
    pitches = []
    for _ in range(80):
        drive(world, FORWARD, 0.1)
        pitches.append(world.robot.pitch_deg)
    assert world.robot.x > 1.5
    assert max(pitches) > 3 and min(pitches) < -3
    assert world.outcome is None


def test_large_obstacle_stalls_the_robot_with_the_arm_in_the_middle():
    world = world_with(Feature("large", 1.0, height_cm=9.0, length_cm=20.0))
    drive(world, FORWARD, 20.0)
    assert world.outcome == STALLED
    assert world.robot.x < 1.0


def test_large_obstacle_passes_with_the_arm_at_back():
    world = world_with(Feature("large", 1.0, height_cm=9.0, length_cm=20.0))
    drive(world, FORWARD, 3.4)  # front 5 cm short of the obstacle
    drive(world, ARM_BACK, 1.2)  # the arm takes 1 s to brace
    drive(world, ARM_BACK_FORWARD, 4.0)
    assert world.robot.x > 1.3
    assert world.outcome is None


def test_arm_still_moving_is_not_yet_braced():
    world = world_with(Feature("large", 1.0, height_cm=9.0, length_cm=20.0))
    drive(world, FORWARD, 3.4)
    drive(world, ARM_BACK_FORWARD, 0.5)  # back, but driving on before the 1 s move is done
    assert world.blocked


STAIR = Feature("stair", 1.0, steps=3, rise_cm=6.0, run_cm=8.0, landing_cm=40.0)


def test_stair_tips_the_robot_backwards_without_the_arm():
    world = world_with(STAIR)
    drive(world, FORWARD, 15.0)
    assert world.outcome == TIPPED_BACKWARDS


def test_stair_is_climbed_and_descended_with_the_arm_at_back():
    world = world_with(STAIR)
    drive(world, FORWARD, 3.4)
    drive(world, ARM_BACK, 1.2)
    drive(world, ARM_BACK_FORWARD, 2.5)
    assert world.robot.z > 0.15  # on the landing
    drive(world, FORWARD, 4.0)  # arm back to middle: the way down needs no arm
    assert world.outcome is None
    assert world.robot.z == 0.0 and world.robot.x > 2.0


@pytest.mark.parametrize(("side", "sign"), [("left", 1), ("right", -1)])
def test_obstacle_under_one_track_rolls_and_turns_the_robot(side, sign):
    world = world_with(Feature("small", 1.0, height_cm=3.0, length_cm=30.0, side=side))
    rolls = []
    for _ in range(60):
        drive(world, FORWARD, 0.1)
        rolls.append(world.robot.roll_deg)
    peak = max(rolls, key=abs)
    assert abs(peak) > 5 and math.copysign(1, peak) == sign  # roll > 0: left side up
    assert math.copysign(1, world.robot.yaw_deg) == sign  # the climbing track lags


def test_push_changes_the_heading():
    world = world_with(Feature("push", 1.0, turn_deg=-40.0))
    drive(world, FORWARD, 5.0)
    assert world.robot.yaw_deg == pytest.approx(-40.0, abs=0.5)


def test_push_without_steering_leaves_the_corridor():
    world = world_with(Feature("push", 1.0, turn_deg=40.0), length_m=6.0)
    drive(world, FORWARD, 20.0)
    assert world.outcome == LEFT_CORRIDOR


def test_slip_patch_loses_travel_and_drifts_the_heading():
    world = world_with(Feature("slip", 1.0, length_m=1.0, slip=0.5, bias=0.6), length_m=6.0)
    drive(world, FORWARD, 4.0)
    x_before, t_before = world.robot.x, world.time_s
    drive(world, FORWARD, 2.0)
    assert (world.robot.x - x_before) / (world.time_s - t_before) < 0.15  # full speed is 0.2 m/s
    assert world.robot.yaw_deg < -5  # bias > 0: the right track slips more, so it swings right


@pytest.mark.parametrize(("side", "good", "wrong"), [("left", RECOVER_LEFT, RECOVER_RIGHT),
                                                     ("right", RECOVER_RIGHT, RECOVER_LEFT)])
def test_topple_needs_the_matching_recovery_for_its_whole_duration(side, good, wrong):
    world = world_with(Feature("topple", 1.0, side=side, turn_deg=30.0))
    drive(world, FORWARD, 5.0)
    assert world.robot.toppled == side and abs(world.robot.roll_deg) > 80
    x = world.robot.x
    drive(world, FORWARD, 1.0)
    assert world.robot.x == x  # tracks in the air
    drive(world, wrong, 2.5)
    assert world.robot.toppled == side
    drive(world, good, 1.0)
    drive(world, STOP, 0.2)  # released early: the arm never finished pushing
    assert world.robot.toppled == side
    drive(world, good, 2.1)
    assert world.robot.toppled is None
    assert world.robot.yaw_deg == pytest.approx(30.0, abs=0.1)  # up again, facing elsewhere
    assert world.outcome is None


def test_topple_not_recovered_is_a_failure():
    world = world_with(Feature("topple", 1.0, side="left"))
    drive(world, FORWARD, 20.0)
    assert world.outcome == TOPPLED


def test_driving_into_the_wall_is_a_failure():
    world = world_with(length_m=2.0)
    drive(world, FORWARD, 20.0)
    assert world.outcome == HIT_WALL


def _approach(world, stop_cm: float) -> None:
    while world.front_distance_cm() > stop_cm:
        drive(world, FORWARD, 0.05, dt=0.05)
    drive(world, STOP, 0.3)


def test_delivery_then_backing_away_completes_the_course():
    world = world_with(length_m=2.0)
    _approach(world, 10.0)
    drive(world, DELIVER, 5.1)
    assert world.delivered
    drive(world, BACK_UP, 5.0)
    assert world.outcome == DELIVERED


def test_delivery_too_far_from_the_wall_does_not_count():
    world = world_with(length_m=2.0)
    _approach(world, 25.0)
    drive(world, DELIVER, 5.1)
    assert not world.delivered


def test_delivery_cut_short_or_moved_during_does_not_count():
    world = world_with(length_m=2.0)
    _approach(world, 10.0)
    drive(world, DELIVER, 3.0)
    drive(world, STOP, 0.5)
    assert not world.delivered
    drive(world, DELIVER, 2.0)
    drive(world, action_id(4, 1, 0), 3.2)  # turning while the arm reaches out
    assert not world.delivered


def test_advance_in_uneven_steps_matches_even_steps():
    a, b = build_world("paper-demo", 1), build_world("paper-demo", 1)
    for w in (a, b):
        w.set_motors(1, 1)
    for _ in range(100):
        a.advance(0.1)
    for _ in range(50):
        b.advance(0.05)
        b.advance(0.15)
    assert a.robot.x == pytest.approx(b.robot.x, abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), actions=st.lists(st.sampled_from(range(45)), min_size=1, max_size=60))
def test_any_action_sequence_keeps_the_world_sane(seed, actions):
    world = build_world(f"random:{seed}", seed)
    for ident in actions:
        drive(world, ident, 0.5)
    r = world.robot
    assert all(math.isfinite(v) for v in (r.x, r.y, r.yaw_deg, r.z, r.pitch_deg, r.roll_deg))
    assert -90 <= r.pitch_deg <= 90 and -90 <= r.roll_deg <= 90
    assert world.outcome in (None, "delivered", *FAILURES)
    assert world.front_distance_cm() > -30  # never through the door
