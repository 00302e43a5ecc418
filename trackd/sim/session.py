"""One simulated run, assembled the way the daemon assembles one: config → plugins → controller.

The mission controller, the policies and the teleop source come from the plugin registries by
the names in the config, so a policy evaluated here is built exactly as the daemon builds it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

from trackd.config import Config, PolicySlot, TeleopSection
from trackd.errors import ConfigErrors, InputError
from trackd.interfaces import PluginContext
from trackd.records import MODES, Record
from trackd.settings import parse_options
from trackd.sim.course import Course
from trackd.sim.lockstep import LockstepRunner, RunResult
from trackd.sim.world import SimWorld

#: Shared-object keys of the simulator in :attr:`PluginContext.shared`.
SHARED_WORLD = "sim.world"
SHARED_EXPERT = "sim.expert"
#: The mission controller, for a teleop source that must know the mode (the demonstrator holds
#: idle while a fresh policy window fills). Lockstep runs share it; the daemon does not.
SHARED_MISSION = "sim.mission"


def sim_config(config: Config | None = None, *, policy: str | None = None,
               policy_options: dict[str, Any] | None = None, teleop: str | None = None,
               teleop_options: dict[str, Any] | None = None) -> Config:
    """A copy of ``config`` (or the defaults) with the policy of every mode and the teleop
    source replaced where given."""
    config = config or Config()
    if policy is not None:
        slot = PolicySlot(policy, dict(policy_options or {}))
        config = replace(config, policies={mode: slot for mode in MODES})
    if teleop is not None:
        config = replace(config, teleop=TeleopSection(teleop, dict(teleop_options or {})))
    return config


def _build(registry: Any, name: str, options: dict[str, Any], where: str, context: PluginContext, file: str) -> Any:
    entry = registry.get(name)
    try:
        parsed = parse_options(entry.options, options, where, file)
    except ConfigErrors as exc:
        raise InputError(str(exc)) from None
    return entry.factory(parsed, context)


def build_controller(world: SimWorld, config: Config, *, emit: Callable[[Record], None] | None = None,
                     host: Any = None) -> Any:
    """The daemon's :class:`~trackd.core.controller.Controller` over ``world``, its plugins built
    from ``config`` with the world in ``context.shared["sim.world"]``."""
    from trackd.core.controller import Controller
    from trackd.plugins import get_host

    host = host or get_host()
    primitives = host.primitives()
    file = config.source or "<config>"
    context = PluginContext(config, primitives, emit=emit, shared={SHARED_WORLD: world})
    mission = _build(host.missions(), config.mission.controller, config.mission.options, "mission.options", context, file)
    context.shared[SHARED_MISSION] = mission
    policies = {
        mode: _build(host.policies(), slot.plugin, slot.options, f"policies.{mode}.options", context, file)
        for mode, slot in config.policies.items()
    }
    teleop = None
    if config.teleop.source:
        teleop = _build(host.teleops(), config.teleop.source, config.teleop.options, "teleop.options", context, file)
    return Controller(config, primitives, mission, policies, teleop, emit)


def run_course(course: str | Course, seed: int, config: Config, *, emit: Callable[[Record], None] | None = None,
               trace: bool = False, host: Any = None, world: SimWorld | None = None) -> RunResult:
    """One lockstep run of ``config`` on ``course`` with sensor noise from ``seed``."""
    from trackd.plugins import get_host
    from trackd.sim import build_world

    host = host or get_host()
    if world is None:
        world = build_world(course, seed, primitives=host.primitives())
    controller = build_controller(world, config, emit=emit, host=host)
    runner = LockstepRunner(world, controller, imu_hz=config.imu.rate_hz, sonar_hz=config.sonar.rate_hz,
                            tick_hz=config.tick.rate_hz, trace=trace)
    try:
        return runner.run()
    finally:
        close_policies(controller)


def close_policies(controller: Any) -> None:
    """Close each policy of ``controller`` once (the lstm plugin's worker thread ends with it):
    an evaluation of many courses would otherwise leave one behind per course."""
    for policy in {id(p): p for p in controller.policies.values()}.values():
        close = getattr(policy, "close", None)
        if close is not None:
            close()
