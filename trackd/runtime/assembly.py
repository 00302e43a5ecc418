"""Builds a run's parts from the config: plugin options checked, factories called, in order.

The link comes first (the ``sim`` transport puts the simulated world in ``context.shared``, which
the scripted expert reads), then the mission controller, the policies, the teleop source and the
frame sinks. A factory may be a coroutine function (an :data:`trackd.interfaces.AsyncFactory`).
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any

from trackd.config import Config, check_plugins
from trackd.errors import TrackdError
from trackd.interfaces import FrameSink, Link, MissionController, PluginContext, Policy, TeleopSource
from trackd.plugins import PluginHost


@dataclass
class Parts:
    link: Link
    mission: MissionController
    policies: dict[str, Policy]
    #: mode -> plugin name, for status and the summary
    policy_names: dict[str, str]
    teleop: TeleopSource | None
    teleop_name: str
    sinks: list[tuple[str, FrameSink]] = field(default_factory=list)


async def _make(host_registry: Any, name: str, options: Any, context: PluginContext, what: str) -> Any:
    entry = host_registry.get(name)
    try:
        made = entry.factory(options, context)
        if inspect.isawaitable(made):
            made = await made
    except TrackdError:
        raise
    except Exception as exc:
        raise TrackdError(f"{what} {name!r} failed to start: {type(exc).__name__}: {exc}") from exc
    if made is None:
        raise TrackdError(f"{what} {name!r}: its factory returned nothing")
    return made


async def build_parts(config: Config, host: PluginHost, context: PluginContext) -> Parts:
    """Check every plugin choice and build the parts; raises TrackdError with a one-line reason."""
    options = check_plugins(config, host)
    link = await _make(host.transports(), config.link.transport, options["link.transport"], context, "transport")
    try:
        return await _build_rest(config, host, context, options, link)
    except BaseException:
        await link.close()  # e.g. the sim transport's pty and its temporary directory
        raise


async def _build_rest(config: Config, host: PluginHost, context: PluginContext, options: dict[str, Any], link: Link) -> Parts:
    mission = await _make(
        host.missions(), config.mission.controller, options["mission.controller"], context, "mission controller"
    )
    policies: dict[str, Policy] = {}
    names: dict[str, str] = {}
    for mode, slot in config.policies.items():
        policies[mode] = await _make(host.policies(), slot.plugin, options[f"policies.{mode}.plugin"], context, "policy")
        names[mode] = slot.plugin
    teleop = None
    if config.teleop.source:
        teleop = await _make(host.teleops(), config.teleop.source, options["teleop.source"], context, "teleop source")
    parts = Parts(link, mission, policies, names, teleop, config.teleop.source)
    for i, sink_name in enumerate(config.log.sinks):
        sink = await _make(host.sinks(), sink_name, options[f"log.sinks[{i}]"], context, "frame sink")
        parts.sinks.append((sink_name, sink))
    return parts
