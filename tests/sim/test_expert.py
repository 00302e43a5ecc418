"""The scripted expert: completes random courses, reacts like a human, and fails without a skill."""

from __future__ import annotations

from collections import Counter

import pytest

from trackd.model.actions import PAPER_ACTION_IDS, action_id
from trackd.sim import build_world
from trackd.sim.course import Feature
from trackd.sim.expert import ExpertOptions, ScriptedExpert, drive_with_expert
from trackd.sim.generator import random_course
from trackd.sim.world import DELIVERED, LEFT_CORRIDOR, STALLED, TIPPED_BACKWARDS, TOPPLED

from .worlds import course_with


def test_expert_completes_at_least_99_percent_of_200_random_courses():
    outcomes = Counter()
    for seed in range(200):
        world = build_world(random_course(seed), seed)
        outcomes[drive_with_expert(world, ScriptedExpert(world, ExpertOptions(seed=seed)))] += 1
    assert outcomes[DELIVERED] >= 198, outcomes


@pytest.mark.parametrize("course", ["paper-demo", "test-variants"])
def test_expert_completes_the_shipped_courses_with_the_papers_actions(course):
    world = build_world(course, 0)
    expert = ScriptedExpert(world)
    used = set()
    while world.outcome is None:
        ident = expert.act()
        used.add(ident)
        from trackd.model.actions import Action

        a = Action.from_id(ident)
        world.set_motors(*a.motors())
        world.set_arm(a.arm)
        world.advance(0.1)
    assert world.outcome == DELIVERED
    assert used <= set(PAPER_ACTION_IDS)  # what a PS4 operator pressed in the paper's demos


def _run(features, **options):
    world = build_world(course_with(*features, length_m=5.0), 0)
    return drive_with_expert(world, ScriptedExpert(world, ExpertOptions(**options)))


LARGE = Feature("large", 1.5, height_cm=9.0, length_cm=20.0)
STAIR = Feature("stair", 1.5, steps=3, rise_cm=6.0, run_cm=8.0)
TOPPLE = Feature("topple", 1.5, side="right", turn_deg=-30.0)
PUSH = Feature("push", 1.5, turn_deg=45.0)


@pytest.mark.parametrize(("features", "skill", "failure"), [
    ((LARGE,), "arm", STALLED),
    ((STAIR,), "arm", TIPPED_BACKWARDS),
    ((TOPPLE,), "recovery", TOPPLED),
    ((PUSH,), "steering", LEFT_CORRIDOR),
])
def test_each_skill_is_necessary(features, skill, failure):
    assert _run(features) == DELIVERED
    assert _run(features, **{skill: False}) == failure


def test_recovery_starts_after_a_human_reaction_time():
    delays = []
    for seed in range(12):
        world = build_world(course_with(TOPPLE, length_m=5.0), 0)
        expert = ScriptedExpert(world, ExpertOptions(seed=seed))
        toppled_at = None
        while world.outcome is None:
            ident = expert.act()
            if world.robot.toppled and toppled_at is None:
                toppled_at = world.time_s
            if ident == action_id(3, 0, 0):
                delays.append(world.time_s - toppled_at)
                break
            from trackd.model.actions import Action

            a = Action.from_id(ident)
            world.set_motors(*a.motors())
            world.set_arm(a.arm)
            world.advance(0.1)
    assert len(delays) == 12
    # 0.2–0.4 s of reaction, seen at 10 Hz ticks, after a topple that happens between ticks.
    assert all(0.15 <= d <= 0.55 for d in delays), delays
    assert len({round(d, 1) for d in delays}) > 1  # not one fixed delay


def test_mistakes_change_the_demonstration_but_it_still_gets_through():
    clean = build_world("paper-demo", 0)
    sloppy = build_world("paper-demo", 0)
    drive_with_expert(clean, ScriptedExpert(clean))
    assert drive_with_expert(sloppy, ScriptedExpert(sloppy, ExpertOptions(mistakes=0.3))) == DELIVERED
    assert sloppy.outcome_time_s > clean.outcome_time_s  # late reactions and over-steering cost time


def test_same_seed_same_expert():
    runs = []
    for _ in range(2):
        world = build_world("random:5", 5)
        drive_with_expert(world, ScriptedExpert(world, ExpertOptions(seed=5, mistakes=0.2)))
        runs.append((world.outcome_time_s, world.robot.x, world.robot.yaw_deg))
    assert runs[0] == runs[1]
