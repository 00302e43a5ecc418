"""The demonstration courses of the reproduction, one per demo of the paper, varied by a seed.

- ``mobility``: the long demo, the shipped ``paper-demo`` course (the paper's combined list (1)–(9)).
- ``topples``: pushed over twice, to the left and to the right; recover, steer back.
- ``pushes``: the heading perturbed many times while driving; steer back after each.
- ``one-track``: obstacles of different sizes and shapes under one track only.
- ``manipulation``: a short run to the door; stop, deliver, back away.
- ``door``: the same, pushed off heading just before the door; several per training seed, for the
  mobility controller's stop and back-away (the long demo ends at one door only).
- ``slip``: the new skill learned by transfer: slippery patches that pull the heading aside.

None of them comes from the random-course generator, whose courses (``random:SEED``) are the
evaluation's; each is a plain :class:`~trackd.sim.course.Course` built from TOML-shaped data.
"""

from __future__ import annotations

import random
from collections.abc import Callable
from typing import Any

from trackd.sim.course import Course, parse_course
from trackd.sim.course_files import load_course

SKILLS = ("topples", "pushes", "one-track")
KINDS = ("mobility", *SKILLS, "manipulation", "door", "slip")


def _course(name: str, length: float, features: list[dict[str, Any]], description: str) -> Course:
    return parse_course({"name": name, "length_m": round(length, 2), "corridor_width_m": 0.9,
                         "time_limit_s": 240.0, "description": description, "feature": features}, f"<{name}>")


def _topples(rng: random.Random, name: str) -> Course:
    x, features = 0.8, []
    for side in ("left", "right"):
        turn = rng.uniform(15.0, 45.0) * (-1 if side == "right" else 1) * rng.choice((1, 1, -1))
        features.append({"kind": "topple", "x_m": round(x, 2), "side": side, "turn_deg": round(turn, 1)})
        x += rng.uniform(1.4, 1.8)
    return _course(name, x + 0.6, features, "pushed over to the left and to the right")


def _pushes(rng: random.Random, name: str) -> Course:
    x, features = 0.8, []
    for i in range(6):
        sign = 1 if i % 2 == 0 else -1
        if rng.random() < 0.3:
            sign = -sign
        features.append({"kind": "push", "x_m": round(x, 2), "turn_deg": round(sign * rng.uniform(20.0, 60.0), 1)})
        x += rng.uniform(1.0, 1.3)
    return _course(name, x + 0.5, features, "heading perturbed many times")


def _one_track(rng: random.Random, name: str) -> Course:
    x, features = 0.8, []
    for i in range(5):
        side = ("left", "right")[(i + rng.randint(0, 1)) % 2]
        features.append({"kind": "small", "x_m": round(x, 2), "side": side,
                         "height_cm": round(rng.uniform(1.5, 3.5), 2), "length_cm": round(rng.uniform(5.0, 15.0), 1)})
        x += rng.uniform(0.9, 1.2)
    features.append({"kind": "large", "x_m": round(x, 2), "height_cm": round(rng.uniform(7.0, 10.0), 2),
                     "length_cm": round(rng.uniform(10.0, 30.0), 1), "yaw_deg": round(rng.uniform(-10.0, 10.0), 1)})
    x += 1.0
    features.append({"kind": "small", "x_m": round(x, 2), "height_cm": round(rng.uniform(1.0, 3.0), 2),
                     "length_cm": round(rng.uniform(5.0, 15.0), 1), "yaw_deg": round(rng.uniform(-20.0, 20.0), 1)})
    return _course(name, x + 1.0, features, "obstacles under one track, of different sizes and shapes")


def _manipulation(rng: random.Random, name: str) -> Course:
    return _course(name, rng.uniform(1.5, 2.5), [], "approach the door, deliver, back away")


def _door(rng: random.Random, name: str) -> Course:
    """A door demo: like ``manipulation``, but a push just before the door turns the robot a few
    degrees, so it stops, delivers and backs away askew, as a robot that met the door off its
    heading must (the demonstrator does not steer that close to the wall)."""
    length = rng.uniform(1.5, 2.5)
    turn = rng.uniform(4.0, 14.0) * rng.choice((-1, 1))
    push = {"kind": "push", "x_m": round(length - rng.uniform(0.30, 0.40), 2), "turn_deg": round(turn, 1)}
    return _course(name, length, [push], "approach the door, pushed off heading just before it; deliver, back away")


def _slip(rng: random.Random, name: str) -> Course:
    x, features = 0.8, []
    for i in range(4):
        bias = rng.uniform(0.3, 0.7) * (1 if i % 2 == 0 else -1)
        length = rng.uniform(0.4, 0.8)
        features.append({"kind": "slip", "x_m": round(x, 2), "length_m": round(length, 2),
                         "slip": round(rng.uniform(0.2, 0.45), 2), "bias": round(bias, 2)})
        x += length + rng.uniform(0.8, 1.1)
    return _course(name, x + 0.5, features, "slippery patches that pull the heading aside")


_BUILDERS: dict[str, Callable[[random.Random, str], Course]] = {
    "topples": _topples, "pushes": _pushes, "one-track": _one_track, "manipulation": _manipulation, "door": _door,
    "slip": _slip,
}


def demo_course(kind: str, seed: int) -> Course:
    """The course of demo ``kind``; ``seed`` varies sizes, angles and places (not for ``mobility``)."""
    if kind == "mobility":
        return load_course("paper-demo")
    if kind not in _BUILDERS:
        raise ValueError(f"unknown demo kind {kind!r}; expected one of: {', '.join(KINDS)}")
    return _BUILDERS[kind](random.Random(f"demo-{kind}-{seed}"), f"demo-{kind}-{seed}")
