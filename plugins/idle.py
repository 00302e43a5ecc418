"""The ``idle`` policy: always the idle action (ID 4). The safe default for a mode with no model."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from trackd import hookimpl
from trackd.interfaces import PluginContext
from trackd.model.actions import IDLE_ID


class IdlePolicy:
    window = 1

    def reset(self) -> None:
        pass

    def step(self, observation: Any) -> int:
        return IDLE_ID


def make_idle(options: None, context: PluginContext) -> IdlePolicy:
    return IdlePolicy()


@hookimpl
def trackd_register_policies(register: Callable[..., None]) -> None:
    register("idle", make_idle, description="always the idle action: arm middle, stopped")
