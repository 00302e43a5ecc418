"""Courses: a straight corridor with obstacles, a stair, perturbations and a wall (door) at the end.

A course is TOML (see ``trackd/sim/courses/*.toml``)::

    name = "paper-demo"
    length_m = 9.0            # the wall stands at x = length_m
    corridor_width_m = 0.9
    time_limit_s = 120.0

    [[feature]]
    kind = "small"            # small | large | stair | push | topple | slip
    x_m = 0.8
    height_cm = 3.0

Coordinates: x along the corridor from the start, y to the left, yaw counter-clockwise (to the
left) from the corridor's axis. Obstacles and stairs become :class:`Block` s of the terrain; pushes
and topples fire once when the robot's centre passes ``x_m``; slip acts over ``[x_m, x_m+length_m]``.

The model is data: :func:`parse_course` checks TOML-shaped data; finding and reading a course
by name or file is :mod:`trackd.sim.course_files`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trackd.errors import InputError

KINDS = ("small", "large", "stair", "push", "topple", "slip")
SIDES = ("both", "left", "right")
#: Lateral offset of a track's centre line from the robot's, where a one-track obstacle is laid.
TRACK_OFFSET_M = 0.10
#: The robot starts with its centre at x = START_X_M; features keep clear of it.
START_X_M = 0.2
START_CLEAR_M = 0.5


@dataclass(frozen=True, slots=True)
class Feature:
    kind: str
    x_m: float
    height_cm: float = 0.0
    length_cm: float = 10.0
    width_cm: float = 0.0  # 0: across the corridor (14 cm under that track for a one-side obstacle)
    y_m: float | None = None
    yaw_deg: float = 0.0
    side: str = "both"
    steps: int = 3
    rise_cm: float = 6.0
    run_cm: float = 8.0
    landing_cm: float = 40.0
    #: Heading change of a push, or of the robot once a topple has been recovered.
    turn_deg: float = 0.0
    #: Slip zone: fraction of track motion lost, and how unevenly (−1 all left … 1 all right).
    slip: float = 0.0
    bias: float = 0.0
    length_m: float = 0.0

    @property
    def needs_arm(self) -> bool:
        return self.kind in ("large", "stair")

    def end_m(self) -> float:
        """Where the feature ends along the corridor (for a stair: the end of its ascent)."""
        if self.kind == "stair":
            return self.x_m + self.steps * self.run_cm / 100
        if self.kind == "slip":
            return self.x_m + self.length_m
        if self.kind in ("small", "large"):
            return self.x_m + self.length_cm / 100
        return self.x_m


@dataclass(frozen=True, slots=True)
class Block:
    """A rectangular box of terrain: centre (cx, cy), size (length along its yaw, width), height."""

    cx: float
    cy: float
    length: float
    width: float
    height: float
    yaw: float  # radians
    xmin: float
    xmax: float
    cos: float
    sin: float

    @classmethod
    def make(cls, cx: float, cy: float, length: float, width: float, height: float, yaw_deg: float) -> Block:
        yaw = math.radians(yaw_deg)
        c, s = math.cos(yaw), math.sin(yaw)
        reach = abs(c) * length / 2 + abs(s) * width / 2
        return cls(cx, cy, length, width, height, yaw, cx - reach, cx + reach, c, s)

    def contains(self, px: float, py: float) -> bool:
        dx, dy = px - self.cx, py - self.cy
        u = dx * self.cos + dy * self.sin
        v = -dx * self.sin + dy * self.cos
        return abs(u) <= self.length / 2 and abs(v) <= self.width / 2


@dataclass(frozen=True, slots=True)
class Course:
    name: str
    length_m: float
    corridor_width_m: float = 0.9
    time_limit_s: float = 120.0
    features: tuple[Feature, ...] = ()
    description: str = ""
    blocks: tuple[Block, ...] = field(default=(), compare=False)

    @property
    def wall_x(self) -> float:
        return self.length_m

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "length_m": self.length_m,
            "corridor_width_m": self.corridor_width_m,
            "time_limit_s": self.time_limit_s,
            "description": self.description,
            "feature": [_feature_dict(f) for f in self.features],
        }


def _feature_dict(f: Feature) -> dict[str, Any]:
    defaults = Feature(f.kind, f.x_m)
    out: dict[str, Any] = {"kind": f.kind, "x_m": f.x_m}
    for name in Feature.__slots__:  # type: ignore[attr-defined]
        value = getattr(f, name)
        if name not in out and value != getattr(defaults, name):
            out[name] = value
    return out


def build_blocks(features: tuple[Feature, ...], corridor_width_m: float) -> tuple[Block, ...]:
    blocks: list[Block] = []
    for f in features:
        if f.kind in ("small", "large"):
            if f.side == "both":
                y = 0.0 if f.y_m is None else f.y_m
                width = f.width_cm / 100 if f.width_cm else corridor_width_m * 1.2
            else:
                offset = TRACK_OFFSET_M if f.side == "left" else -TRACK_OFFSET_M
                y = offset if f.y_m is None else f.y_m
                # Broad enough to meet that track a few cm either side of the centre line, and
                # narrow enough to stay clear of the other.
                width = f.width_cm / 100 if f.width_cm else 0.14
            length = f.length_cm / 100
            blocks.append(Block.make(f.x_m + length / 2, y, length, width, f.height_cm / 100, f.yaw_deg))
        elif f.kind == "stair":
            run, rise = f.run_cm / 100, f.rise_cm / 100
            landing = f.landing_cm / 100
            top_end = f.x_m + f.steps * run + landing
            for i in range(f.steps):
                # Step i is a box from its own nose to the matching step of the way down.
                x0 = f.x_m + i * run
                x1 = top_end + (f.steps - 1 - i) * run
                blocks.append(Block.make((x0 + x1) / 2, 0.0, x1 - x0, corridor_width_m * 1.2, (i + 1) * rise, 0.0))
    return tuple(sorted(blocks, key=lambda b: b.xmin))


def stair_end_m(f: Feature) -> float:
    """Where a stair's descent reaches the floor again."""
    return f.x_m + 2 * f.steps * f.run_cm / 100 + f.landing_cm / 100


# -- parsing -------------------------------------------------------------------------------------

_FLOAT_FIELDS = {
    "x_m", "height_cm", "length_cm", "width_cm", "y_m", "yaw_deg", "rise_cm", "run_cm",
    "landing_cm", "turn_deg", "slip", "bias", "length_m",
}


def parse_course(data: dict[str, Any], where: str = "<course>") -> Course:
    """A :class:`Course` from TOML data; every problem names the file and the key."""
    known = {"name", "length_m", "corridor_width_m", "time_limit_s", "description", "feature"}
    for key in data:
        if key not in known:
            raise InputError(f"{where}: unknown key {key!r}; expected one of: {', '.join(sorted(known))}")
    try:
        name = str(data.get("name", Path(where).stem))
        length = _number(data, "length_m", where, None)
        width = _number(data, "corridor_width_m", where, 0.9)
        limit = _number(data, "time_limit_s", where, 120.0)
    except KeyError:
        raise InputError(f"{where}: length_m is required (where the wall stands, in metres)") from None
    if not 1.0 <= length <= 200.0:
        raise InputError(f"{where}: length_m must lie in 1..200, got {length:g}")
    if not 0.4 <= width <= 5.0:
        raise InputError(f"{where}: corridor_width_m must lie in 0.4..5, got {width:g}")
    if not 1.0 <= limit <= 3600.0:
        raise InputError(f"{where}: time_limit_s must lie in 1..3600, got {limit:g}")
    raw_features = data.get("feature", [])
    if not isinstance(raw_features, list):
        raise InputError(f"{where}: feature must be an array of tables ([[feature]])")
    features = tuple(_parse_feature(raw, f"{where}: feature[{i}]", length) for i, raw in enumerate(raw_features))
    features = tuple(sorted(features, key=lambda f: f.x_m))
    return Course(name, length, width, limit, features, str(data.get("description", "")),
                  build_blocks(features, width))


def _number(data: dict[str, Any], key: str, where: str, default: float | None) -> float:
    if key not in data:
        if default is None:
            raise KeyError(key)
        return default
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: {key} must be a number, got {value!r}")
    return float(value)


def _parse_feature(raw: Any, where: str, length: float) -> Feature:
    if not isinstance(raw, dict):
        raise InputError(f"{where}: must be a table")
    kind = raw.get("kind")
    if kind not in KINDS:
        raise InputError(f"{where}.kind: expected one of {', '.join(KINDS)}, got {kind!r}")
    values: dict[str, Any] = {"kind": kind}
    for key, value in raw.items():
        if key == "kind":
            continue
        if key == "side":
            if value not in SIDES:
                raise InputError(f"{where}.side: expected one of {', '.join(SIDES)}, got {value!r}")
            values[key] = value
        elif key == "steps":
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 10:
                raise InputError(f"{where}.steps: expected an integer 1..10, got {value!r}")
            values[key] = value
        elif key in _FLOAT_FIELDS:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InputError(f"{where}.{key}: must be a number, got {value!r}")
            values[key] = float(value)
        else:
            raise InputError(f"{where}: unknown key {key!r}")
    if "x_m" not in values:
        raise InputError(f"{where}: x_m is required (where along the corridor, in metres)")
    feature = Feature(**values)
    if not START_CLEAR_M <= feature.x_m < length - 0.3:
        raise InputError(
            f"{where}.x_m: must lie in {START_CLEAR_M:g}..{length - 0.3:g} (clear of the start and the wall), "
            f"got {feature.x_m:g}"
        )
    if feature.kind in ("small", "large") and not 0.5 <= feature.height_cm <= 15.0:
        raise InputError(f"{where}.height_cm: an obstacle must be 0.5..15 cm high, got {feature.height_cm:g}")
    if feature.kind == "topple" and feature.side == "both":
        raise InputError(f"{where}.side: a topple falls to the left or the right")
    if feature.kind == "slip" and not 0.0 <= feature.slip <= 0.8:
        raise InputError(f"{where}.slip: must lie in 0..0.8, got {feature.slip:g}")
    return feature

