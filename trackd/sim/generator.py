"""Random courses from a seed and a difficulty in [0, 1].

Difficulty scales how many features a course has, how close they follow each other, how high the
obstacles are, how far pushes turn the robot and how slippery patches are. The same seed and
difficulty always give the same course (``random.Random`` seeded with a string is stable across
platforms and Python versions).
"""

from __future__ import annotations

import random

from trackd.errors import InputError
from trackd.sim.course import Course, Feature, build_blocks, stair_end_m

DEFAULT_DIFFICULTY = 0.5
_KINDS = ("small", "large", "stair", "push", "topple", "slip")
_WEIGHTS = (0.28, 0.16, 0.10, 0.18, 0.16, 0.12)


def random_course(seed: int, difficulty: float = DEFAULT_DIFFICULTY) -> Course:
    if not 0.0 <= difficulty <= 1.0:
        raise InputError(f"difficulty must lie in 0..1, got {difficulty:g}")
    rng = random.Random(f"course-{seed}-{difficulty:.6f}")
    d = difficulty
    count = 3 + round(7 * d) + rng.randint(0, 2)
    x = 0.8
    features: list[Feature] = []
    stairs = 0
    for _ in range(count):
        kind = rng.choices(_KINDS, _WEIGHTS)[0]
        if kind == "stair" and stairs:
            kind = "large"
        feature = _feature(rng, kind, round(x, 3), d)
        features.append(feature)
        stairs += kind == "stair"
        end = stair_end_m(feature) if kind == "stair" else feature.end_m()
        # Room to settle: a topple and its heading fix take ~4 s, a push ~2 s.
        gap = {"topple": 0.9, "push": 0.8, "slip": 0.4}.get(kind, 0.5)
        x = end + gap * (1.3 - 0.5 * d) + rng.uniform(0.2, 0.8)
    length = round(x + rng.uniform(0.8, 1.5), 3)
    limit = round(length / 0.2 * 2.0 + 10.0 * count + 20.0, 1)
    width = round(1.0 - 0.2 * d + rng.uniform(-0.05, 0.05), 3)
    features_t = tuple(features)
    return Course(f"random-{seed}-d{d:g}", length, width, limit, features_t,
                  f"random course, seed {seed}, difficulty {d:g}", build_blocks(features_t, width))


def _feature(rng: random.Random, kind: str, x: float, d: float) -> Feature:
    sign = rng.choice((-1.0, 1.0))
    if kind == "small":
        side = rng.choices(("both", "left", "right"), (0.5, 0.25, 0.25))[0]
        return Feature("small", x, height_cm=round(rng.uniform(1.0, 2.0 + 1.5 * d), 2),
                       length_cm=round(rng.uniform(5.0, 15.0), 1), side=side,
                       yaw_deg=round(rng.uniform(-30.0, 30.0) * d, 1) if side == "both" else 0.0)
    if kind == "large":
        return Feature("large", x, height_cm=round(rng.uniform(7.0, 8.5 + 2.5 * d), 2),
                       length_cm=round(rng.uniform(10.0, 30.0), 1), yaw_deg=round(rng.uniform(-15.0, 15.0) * d, 1))
    if kind == "stair":
        return Feature("stair", x, steps=3, rise_cm=round(rng.uniform(5.5, 6.2), 2),
                       run_cm=round(rng.uniform(7.0, 9.0), 1), landing_cm=round(rng.uniform(30.0, 50.0), 1))
    if kind == "push":
        return Feature("push", x, turn_deg=round(sign * rng.uniform(20.0, 20.0 + 70.0 * d), 1))
    if kind == "topple":
        return Feature("topple", x, side=rng.choice(("left", "right")),
                       turn_deg=round(sign * rng.uniform(10.0, 20.0 + 40.0 * d), 1))
    return Feature("slip", x, length_m=round(rng.uniform(0.3, 0.8), 2),
                   slip=round(rng.uniform(0.1, 0.2 + 0.4 * d), 2), bias=round(rng.uniform(-0.6, 0.6), 2))


def parse_random_spec(text: str) -> Course:
    """``random:SEED`` or ``random:SEED:DIFFICULTY``."""
    parts = text.split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        seed = int(parts[1])
        difficulty = float(parts[2]) if len(parts) == 3 else DEFAULT_DIFFICULTY
    except ValueError:
        raise InputError(f"course {text!r}: expected random:SEED or random:SEED:DIFFICULTY (e.g. random:7:0.5)") from None
    return random_course(seed, difficulty)
