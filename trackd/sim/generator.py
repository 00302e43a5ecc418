"""Random courses from a seed and a difficulty in [0, 1].

Difficulty scales how many features a course has, how close they follow each other, how high the
obstacles are, how far pushes turn the robot and how slippery patches are. The same seed and
difficulty always give the same course (``random.Random`` seeded with a string is stable across
platforms and Python versions).
"""

from __future__ import annotations

import random

from trackd.errors import InputError, UsageError
from trackd.sim.course import Course, Feature, build_blocks, stair_end_m

DEFAULT_DIFFICULTY = 0.5
#: A difficulty, or a range (LO, HI) spread evenly over a set of courses, LO first and HI last.
Difficulty = float | tuple[float, float]


def parse_difficulty(option: str, text: str) -> Difficulty:
    """``D`` or ``LO..HI`` (each in 0..1, LO no more than HI) of a command's ``option``; anything
    else is one line naming the option."""
    lo_text, sep, hi_text = text.partition("..")
    try:
        lo = float(lo_text)
        hi = float(hi_text) if sep else lo
    except ValueError:
        raise UsageError(f"{option} {text}: expected a number in 0..1 or a range LO..HI, e.g. 0.5 or 0.3..1") from None
    if not sep:
        if not 0.0 <= lo <= 1.0:
            raise UsageError(f"{option} must lie in 0..1, got {lo:g}")
        return lo
    if not (0.0 <= lo <= 1.0 and 0.0 <= hi <= 1.0 and lo <= hi):
        raise UsageError(f"{option} {text}: difficulties lie in 0..1, LO no more than HI")
    return (lo, hi)


def spread_difficulty(difficulty: Difficulty, i: int, n: int) -> float:
    """The difficulty of course ``i`` of ``n``: ``difficulty`` itself, or its place in the range."""
    if not isinstance(difficulty, tuple):
        return difficulty
    lo, hi = difficulty
    return lo if n <= 1 else round(lo + (hi - lo) * i / (n - 1), 3)


_KINDS = ("small", "large", "stair", "push", "topple", "slip")
_WEIGHTS = (0.28, 0.16, 0.10, 0.18, 0.16, 0.12)
#: What a teaching course holds whatever its draw: each skill a controller must learn once, a
#: topple to each side (recover-left and recover-right are two actions), a push each way.
TEACH_SKILLS = (("topple", "left"), ("topple", "right"), ("stair", ""), ("large", ""), ("push", "left"),
                ("push", "right"), ("slip", ""))


def random_course(seed: int, difficulty: float = DEFAULT_DIFFICULTY) -> Course:
    """A course drawn from ``seed``: its features' kinds at random, in proportion to ``_WEIGHTS``."""
    return _course(seed, difficulty, teach=False)


def teach_course(seed: int, difficulty: float = DEFAULT_DIFFICULTY) -> Course:
    """A course to demonstrate on: drawn like :func:`random_course`, except that it holds every
    skill of :data:`TEACH_SKILLS` (in an order drawn from ``seed``), so that a few demos show
    each one. On random courses a skill is a draw: five of them hold on average fewer than
    four topples, to one side or the other, and a controller never shown a side cannot learn it."""
    return _course(seed, difficulty, teach=True)


def _course(seed: int, difficulty: float, *, teach: bool) -> Course:
    if not 0.0 <= difficulty <= 1.0:
        raise InputError(f"difficulty must lie in 0..1, got {difficulty:g}")
    rng = random.Random(f"{'teach' if teach else 'course'}-{seed}-{difficulty:.6f}")
    d = difficulty
    count = 3 + round(7 * d) + rng.randint(0, 2)
    # A teaching course's skills, in a drawn order, then random draws up to its count; a random
    # course draws each kind as it goes (the order of draws fixes every course ever generated).
    planned: list[tuple[str, str]] = []
    if teach:
        planned = list(TEACH_SKILLS) + [(rng.choices(_KINDS, _WEIGHTS)[0], "")
                                        for _ in range(count - len(TEACH_SKILLS))]
        rng.shuffle(planned)
    x = 0.8
    features: list[Feature] = []
    stairs = 0
    for i in range(len(planned) if teach else count):
        kind, side = planned[i] if teach else (rng.choices(_KINDS, _WEIGHTS)[0], "")
        if kind == "stair" and stairs:
            kind = "large"
        feature = _feature(rng, kind, round(x, 3), d, side)
        features.append(feature)
        stairs += kind == "stair"
        end = stair_end_m(feature) if kind == "stair" else feature.end_m()
        # Room to settle: a topple and its heading fix take ~4 s, a push ~2 s.
        gap = {"topple": 0.9, "push": 0.8, "slip": 0.4}.get(kind, 0.5)
        x = end + gap * (1.3 - 0.5 * d) + rng.uniform(0.2, 0.8)
    length = round(x + rng.uniform(0.8, 1.5), 3)
    limit = round(length / 0.2 * 2.0 + 10.0 * len(features) + 20.0, 1)
    width = round(1.0 - 0.2 * d + rng.uniform(-0.05, 0.05), 3)
    features_t = tuple(features)
    what = "teach" if teach else "random"
    return Course(f"{what}-{seed}-d{d:g}", length, width, limit, features_t,
                  f"{what} course, seed {seed}, difficulty {d:g}", build_blocks(features_t, width))


def _feature(rng: random.Random, kind: str, x: float, d: float, side: str = "") -> Feature:
    sign = rng.choice((-1.0, 1.0))
    if side and kind == "push":
        sign = 1.0 if side == "left" else -1.0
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
        return Feature("topple", x, side=side or rng.choice(("left", "right")),
                       turn_deg=round(sign * rng.uniform(10.0, 20.0 + 40.0 * d), 1))
    return Feature("slip", x, length_m=round(rng.uniform(0.3, 0.8), 2),
                   slip=round(rng.uniform(0.1, 0.2 + 0.4 * d), 2), bias=round(rng.uniform(-0.6, 0.6), 2))


def parse_random_spec(text: str) -> Course:
    """``random:SEED[:DIFFICULTY]``, or ``teach:SEED[:DIFFICULTY]`` (:func:`teach_course`)."""
    parts = text.split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        seed = int(parts[1])
        difficulty = float(parts[2]) if len(parts) == 3 else DEFAULT_DIFFICULTY
    except ValueError:
        raise InputError(f"course {text!r}: expected {parts[0]}:SEED or {parts[0]}:SEED:DIFFICULTY "
                         f"(e.g. {parts[0]}:7:0.5)") from None
    return (teach_course if parts[0] == "teach" else random_course)(seed, difficulty)
