"""The action model: motion primitives, their IDs, and motor mixing (paper eqs. 2 and 3).

An action is three channels: the arm primitive ``u_a`` (an index into the primitive table),
the movement ``u_m`` and the steering ``u_s``, both in {-1, 0, 1}. Its class ID is
``u_a·9 + (u_s+1)·3 + u_m + 1``, so a table of N arm primitives gives 9·N classes.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

from trackd.errors import InputError

MOVE_BACK, MOVE_STOP, MOVE_FORWARD = -1, 0, 1
STEER_LEFT, STEER_NONE, STEER_RIGHT = -1, 0, 1
CHANNEL_VALUES = (-1, 0, 1)

#: Combinations of one arm primitive: 3 steering × 3 movement.
CLASSES_PER_PRIMITIVE = 9

ARM_JOINTS = 6


@dataclass(frozen=True, slots=True)
class ArmPrimitive:
    """One arm motion primitive as the MCU runs it.

    ``joints`` are the six joint targets in degrees, reached in ``moving_time_s``;
    ``duration_s`` is how long the whole primitive takes before the arm is free again
    (a recovery pushes and returns, so it lasts longer than one move).
    """

    name: str
    joints: tuple[float, ...]
    moving_time_s: float
    duration_s: float
    description: str = ""

    def __post_init__(self) -> None:
        if not self.name or not self.name.replace("-", "").replace("_", "").isalnum():
            raise InputError(f"arm primitive name {self.name!r} must be letters, digits, - or _")
        if len(self.joints) != ARM_JOINTS:
            raise InputError(
                f"arm primitive {self.name!r}: expected {ARM_JOINTS} joint targets, got {len(self.joints)}"
            )
        if any(not 0.0 <= j <= 180.0 for j in self.joints):
            raise InputError(f"arm primitive {self.name!r}: joint targets must lie in 0..180 degrees")
        if not 0.0 < self.moving_time_s <= self.duration_s <= 60.0:
            raise InputError(
                f"arm primitive {self.name!r}: need 0 < moving_time_s <= duration_s <= 60 "
                f"(got {self.moving_time_s}, {self.duration_s})"
            )


# The five primitives of the paper; durations from its Table "Duration for some actions".
MIDDLE = ArmPrimitive("middle", (90, 90, 90, 90, 90, 90), 1.0, 1.0, "arm in the idle position")
BACK = ArmPrimitive("back", (90, 165, 30, 60, 90, 90), 1.0, 1.0, "arm braced behind, for stairs and large obstacles")
RECOVER_LEFT = ArmPrimitive("recover-left", (170, 150, 20, 90, 90, 90), 1.0, 2.0, "push the robot upright after a topple to the left")
RECOVER_RIGHT = ArmPrimitive("recover-right", (10, 150, 20, 90, 90, 90), 1.0, 2.0, "push the robot upright after a topple to the right")
DELIVER = ArmPrimitive("deliver", (90, 40, 120, 150, 90, 20), 2.5, 5.0, "reach forward and release the parcel")

DEFAULT_PRIMITIVES: tuple[ArmPrimitive, ...] = (MIDDLE, BACK, RECOVER_LEFT, RECOVER_RIGHT, DELIVER)


def clamp_unit(x: int) -> int:
    return max(-1, min(1, x))


def mix(move: int, steer: int) -> tuple[int, int]:
    """Track speeds (v_l, v_r) for a movement and a steering command (paper eq. 2).

    Forward + left gives (0, 1): the left track stops. Stop + left turns in place: (-1, 1).
    """
    _check_channel("move", move)
    _check_channel("steer", steer)
    return clamp_unit(move + steer), clamp_unit(move - steer)


def _check_channel(name: str, value: int) -> None:
    if value not in CHANNEL_VALUES:
        raise ValueError(f"{name} must be -1, 0 or 1, got {value!r}")


def action_id(arm: int, steer: int, move: int) -> int:
    """Paper eq. 3: ``u_a·9 + (u_s+1)·3 + u_m + 1``."""
    _check_channel("move", move)
    _check_channel("steer", steer)
    if arm < 0:
        raise ValueError(f"arm primitive index must be >= 0, got {arm}")
    return arm * CLASSES_PER_PRIMITIVE + (steer + 1) * 3 + move + 1


@dataclass(frozen=True, slots=True)
class Action:
    """One decoded action. ``arm`` indexes the primitive table."""

    arm: int
    steer: int
    move: int

    @property
    def id(self) -> int:
        return action_id(self.arm, self.steer, self.move)

    @classmethod
    def from_id(cls, ident: int) -> Action:
        if ident < 0:
            raise ValueError(f"action ID must be >= 0, got {ident}")
        arm, rest = divmod(ident, CLASSES_PER_PRIMITIVE)
        steer, move = divmod(rest, 3)
        return cls(arm, steer - 1, move - 1)

    def motors(self) -> tuple[int, int]:
        return mix(self.move, self.steer)

    @property
    def is_idle(self) -> bool:
        return self == IDLE


#: Arm in the middle, no steering, stopped: ID 4, the state a demo may be cut at.
IDLE = Action(arm=0, steer=0, move=0)
IDLE_ID = IDLE.id

#: The ten IDs of the paper's Table "Definition of The Used Actions".
PAPER_ACTION_IDS: tuple[int, ...] = (1, 3, 4, 5, 7, 13, 14, 22, 31, 40)


@dataclass(slots=True)
class PrimitiveTable:
    """The ordered arm-primitive table; the index of a primitive is its ``u_a``."""

    primitives: list[ArmPrimitive] = field(default_factory=list)

    def add(self, primitive: ArmPrimitive) -> int:
        if any(p.name == primitive.name for p in self.primitives):
            raise InputError(f"arm primitive {primitive.name!r} is registered twice")
        self.primitives.append(primitive)
        return len(self.primitives) - 1

    @classmethod
    def default(cls) -> PrimitiveTable:
        return cls(list(DEFAULT_PRIMITIVES))

    def __len__(self) -> int:
        return len(self.primitives)

    def __iter__(self) -> Iterator[ArmPrimitive]:
        return iter(self.primitives)

    def __getitem__(self, index: int) -> ArmPrimitive:
        return self.primitives[index]

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.primitives]

    @property
    def num_classes(self) -> int:
        return CLASSES_PER_PRIMITIVE * len(self.primitives)

    def index(self, name: str) -> int:
        for i, p in enumerate(self.primitives):
            if p.name == name:
                return i
        from trackd.errors import UnknownNameError

        raise UnknownNameError("arm primitive", name, self.names)

    def decode(self, ident: int) -> Action:
        """The action for a class ID, refusing IDs outside this table."""
        if not 0 <= ident < self.num_classes:
            raise ValueError(f"action ID {ident} is outside 0..{self.num_classes - 1}")
        return Action.from_id(ident)

    def describe(self, ident: int) -> str:
        a = self.decode(ident)
        move = {-1: "back", 0: "stop", 1: "forward"}[a.move]
        steer = {-1: "left", 0: "none", 1: "right"}[a.steer]
        return f"{ident}:{self.primitives[a.arm].name}/{steer}/{move}"

    def fingerprint(self) -> list[dict[str, object]]:
        """What a trained policy must agree with: names, targets and timings in order."""
        return [
            {"name": p.name, "joints": list(p.joints), "moving_time_s": p.moving_time_s, "duration_s": p.duration_s}
            for p in self.primitives
        ]
