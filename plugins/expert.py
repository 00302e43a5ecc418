"""The scripted expert as teleop source ``expert`` and as policy ``expert`` (simulator only).

Both read the simulated world from ``context.capability(WorldPort)`` (offered by the ``sim``
transport, or by the lockstep runner) and share one :class:`~trackd.sim.expert.ScriptedExpert`
per world (offered as ``context.capability(ScriptedExpert)`` by the first of them), so switching mode never hands the robot to a second operator with other plans. The
teleop source holds the dead-man at all times: what it records is a demonstration.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from trackd import hookimpl
from trackd.errors import TrackdError
from trackd.interfaces import PluginContext, TeleopCommand
from trackd.sim.expert import ExpertOptions, ScriptedExpert
from trackd.sim.mcu.world import WorldPort


def shared_expert(options: ExpertOptions | None, context: PluginContext) -> ScriptedExpert:
    world = context.capability(WorldPort)
    if world is None:
        raise TrackdError(
            'the expert needs the simulated world: use [link] transport = "sim" or trackd sim record/eval'
        )
    expert = context.capability(ScriptedExpert)
    if expert is None or expert.world is not world:
        expert = ScriptedExpert(world, options)
        context.provide(ScriptedExpert, expert)
    return expert


class ExpertTeleop:
    def __init__(self, expert: ScriptedExpert) -> None:
        self.expert = expert

    async def run(self) -> None:
        await asyncio.Event().wait()  # nothing to read: the expert answers each poll

    def poll(self, now: float) -> TeleopCommand | None:
        return TeleopCommand(action=self.expert.act(), deadman=True)


class ExpertPolicy:
    """The expert behind the policy interface; it ignores the observation (it sees the world)."""

    window = 1

    def __init__(self, expert: ScriptedExpert) -> None:
        self.expert = expert

    def reset(self) -> None:
        pass  # one operator across modes: nothing to forget

    def step(self, observation: Any) -> int:
        return self.expert.act()


def make_teleop(options: ExpertOptions | None, context: PluginContext) -> ExpertTeleop:
    return ExpertTeleop(shared_expert(options, context))


def make_policy(options: ExpertOptions | None, context: PluginContext) -> ExpertPolicy:
    return ExpertPolicy(shared_expert(options, context))


@hookimpl
def trackd_register_teleops(register: Callable[..., None]) -> None:
    register("expert", make_teleop, options=ExpertOptions,
             description="scripted expert with ground truth and human reaction times (simulator only)")


@hookimpl
def trackd_register_policies(register: Callable[..., None]) -> None:
    register("expert", make_policy, options=ExpertOptions,
             description="the scripted expert as a policy, for lockstep evaluation (simulator only)")
