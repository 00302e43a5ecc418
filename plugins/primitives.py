"""The paper's five arm primitives: middle, back, recover-left, recover-right, deliver."""

from __future__ import annotations

from collections.abc import Callable

from trackd import hookimpl
from trackd.model.actions import DEFAULT_PRIMITIVES, ArmPrimitive


@hookimpl
def trackd_register_primitives(register: Callable[[ArmPrimitive], None]) -> None:
    for primitive in DEFAULT_PRIMITIVES:
        register(primitive)
