"""Builds a run's parts from the config: plugin options checked, factories called, in order.

The one assembly of the daemon and the lockstep runner. The link comes first (what its factory
offers with ``context.provide``, plugins built later may read with ``context.capability``), then
the sensor and actuator plugins ``[channels]`` names, the mission controller (shared as
``context.capability(MissionController)`` for a teleop source that must know the mode), the policies, the
teleop source and the frame sinks. A start-up that fails half-way closes the link and the channel
plugins already built. A factory may be a coroutine function (an
:data:`trackd.interfaces.AsyncFactory`): it is awaited.

Lockstep passes its own link (the simulated world, on virtual time) and builds no frame sinks
(its records go to its caller's ``emit``): those two slots are neither checked nor built; every
other part is built here exactly as the daemon builds it.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from trackd.config import Config, check_plugins
from trackd.core.controller import Controller
from trackd.core.tick import Channels, CommandGate
from trackd.errors import TrackdError
from trackd.interfaces import (
    Arm,
    FrameSink,
    Link,
    LinkState,
    MissionController,
    PluginContext,
    Policy,
    SampleSink,
    Sensor,
    TeleopSource,
    Tracks,
)
from trackd.logsetup import get_logger
from trackd.model.records import ImuSample, SonarSample
from trackd.plugins import PluginHost
from trackd.registry import LINK_CHANNEL, SENSOR_CHANNELS

log = get_logger("trackd.assembly")

#: The mission controller in :attr:`PluginContext.shared`, put there before the policies and the
#: teleop source are built (the demonstrator holds idle while a fresh policy window fills).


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
    #: channel -> the sensor plugin that feeds it (channels absent here come from the link)
    sensors: dict[str, Sensor] = field(default_factory=dict)
    tracks: Tracks | None = None
    arm: Arm | None = None
    #: channel -> plugin name, for every channel not left to the link
    channel_names: dict[str, str] = field(default_factory=dict)
    #: the transport's name, for the count of what its ``health()`` raises
    link_name: str = ""

    def command_gate(self, record: Callable[[str, str, BaseException], object]) -> CommandGate:
        """The one gate commands leave through: the link, or :class:`Channels` when a plugin
        provides the tracks or the arm. A provider that raises while stopping is
        ``record(kind, name, exc)`` under its plugin, and the stop goes on."""
        if self.tracks is None and self.arm is None:
            return CommandGate(self.link)

        def on_error(channel: str, exc: BaseException) -> None:
            if channel == "link":
                record("transport", self.link_name, exc)
            else:
                record("actuator", self.channel_names[channel], exc)

        return CommandGate(Channels(self.link, self.tracks, self.arm, on_error=on_error))

    def health(self, record: Callable[[str, str, BaseException], object]) -> list[str]:
        """What the link, and each channel plugin ("imu i2c-imu: ..."), says is wrong (never raises)."""
        try:
            reasons = [str(why) for why in self.link.health()]
        except Exception as exc:
            record("transport", self.link_name, exc)
            reasons = [f"health() raised {type(exc).__name__}"]
        return reasons + self.channel_health(record)

    def channel_plugins(self) -> list[tuple[str, Any]]:
        """(channel, plugin object) for every channel a plugin provides, in config order."""
        made: list[tuple[str, Any]] = list(self.sensors.items())
        made += [(c, p) for c, p in (("tracks", self.tracks), ("arm", self.arm)) if p is not None]
        return made

    def channel_health(self, record: Callable[[str, str, BaseException], object]) -> list[str]:
        """Each channel plugin's reasons, as "imu i2c-imu: ..."; what ``health()`` raises is
        ``record(kind, name, exc)`` and a reason, never an exception."""
        reasons: list[str] = []
        for channel, plugin in self.channel_plugins():
            name = self.channel_names[channel]
            try:
                reasons += [f"{channel} {name}: {why}" for why in plugin.health()]
            except Exception as exc:
                record("sensor" if channel in self.sensors else "actuator", name, exc)
                reasons.append(f"{channel} {name}: health() raised {type(exc).__name__}")
        return reasons


#: What the runtime calls on each kind of part without asking first: a factory that returns an
#: object lacking one is refused at start in one line, not a traceback on the first tick or stop.
REQUIRED = {
    "transport": ("run", "send_motors", "send_arm", "stop_now", "release_stop"),
    "sensor": ("run",),
    "tracks": ("send_motors", "stop_now", "release_stop"),
    "arm": ("send_arm", "hold"),
    "mission controller": ("update",),
    "policy": ("reset", "step"),
    "teleop source": ("run", "poll"),
    "frame sink": ("open", "write"),
}


def _kind(what: str) -> str:
    if what.endswith(" sensor"):
        return "sensor"
    if what.endswith(" actuator"):
        return what.split()[0]  # "tracks actuator" -> tracks
    return what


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
    required = REQUIRED.get(_kind(what), ())
    missing = [m for m in required if not callable(getattr(made, m, None))]
    if missing:
        raise TrackdError(f"{what} {name!r}: its factory returned {type(made).__name__}(), which has no "
                          f"{', '.join(missing)}; a {_kind(what)} plugin's object needs {', '.join(required)} "
                          "(docs/plugins.md)")
    return made


async def build_parts(config: Config, host: PluginHost, context: PluginContext, *,
                      link: Link | None = None, sinks: bool = True) -> Parts:
    """Check every plugin choice and build the parts; raises TrackdError with a one-line reason.

    ``link``: the link to use instead of building ``[link] transport`` (lockstep's world);
    ``sinks`` False: build no ``[log] sinks``. A slot not built is not checked either."""
    skip: tuple[str, ...] = ("link.",) if link is not None else ()
    skip += () if sinks else ("log.",)
    options = check_plugins(config, host, skip=skip)
    if link is None:
        link = await _make(host.transports(), config.link.transport, options["link.transport"], context, "transport")
    built: dict[str, Any] = {}
    try:
        for channel, name in config.channels.chosen().items():
            registry, what = (host.sensors(), "sensor") if channel in SENSOR_CHANNELS else (host.actuators(), "actuator")
            built[channel] = await _make(registry, name, options[f"channels.{channel}"], context, f"{channel} {what}")
        return await _build_rest(config, host, context, options, link, built, sinks)
    except BaseException:
        for channel, made in reversed(list(built.items())):
            close = getattr(made, "close", None)
            if callable(close):
                await _quietly(close, config.channels.chosen()[channel])
        await link.close()  # e.g. the sim transport's pty and its temporary directory
        raise


async def _quietly(close: Any, name: str) -> None:
    """A channel plugin's close during a failed start: its own failure must not hide the first."""
    try:
        result = close()
        if inspect.isawaitable(result):
            await result
    except Exception:
        log.exception("closing a channel plugin after a failed start raised", plugin=name)


async def _build_rest(
    config: Config, host: PluginHost, context: PluginContext, options: dict[str, Any], link: Link, built: dict[str, Any],
    sinks: bool,
) -> Parts:
    mission = await _make(
        host.missions(), config.mission.controller, options["mission.controller"], context, "mission controller"
    )
    context.provide(MissionController, mission)  # for a teleop source that must know the mode
    policies: dict[str, Policy] = {}
    names: dict[str, str] = {}
    for mode, slot in config.policies.items():
        policies[mode] = await _make(host.policies(), slot.plugin, options[f"policies.{mode}.plugin"], context, "policy")
        names[mode] = slot.plugin
    teleop = None
    if config.teleop.source:
        teleop = await _make(host.teleops(), config.teleop.source, options["teleop.source"], context, "teleop source")
    parts = Parts(link, mission, policies, names, teleop, config.teleop.source, link_name=config.link.transport)
    parts.sensors = {c: p for c, p in built.items() if c in SENSOR_CHANNELS}
    parts.tracks, parts.arm = built.get("tracks"), built.get("arm")
    parts.channel_names = config.channels.chosen()
    for i, sink_name in enumerate(config.log.sinks if sinks else ()):
        sink = await _make(host.sinks(), sink_name, options[f"log.sinks[{i}]"], context, "frame sink")
        parts.sinks.append((sink_name, sink))
    return parts


def make_controller(config: Config, parts: Parts, context: PluginContext, **kwargs: Any) -> Controller:
    """The :class:`~trackd.core.controller.Controller` over ``parts``, its records to
    ``context.emit``; ``kwargs`` are the controller's clocks and error counter."""
    from trackd.core.controller import Controller

    names = {"mission": config.mission.controller, "teleop": config.teleop.source, **parts.policy_names}
    return Controller(config, context.primitives, parts.mission, parts.policies, parts.teleop, context.emit,
                      names=names, **kwargs)


class SampleRouter:
    """Gives each sample source a sink that passes only the channels config gives it.

    A channel taken by a sensor plugin no longer takes the link's samples: they are dropped and
    counted (two IMUs feeding one filter would be wrong), and the first drop of each is logged.
    """

    def __init__(self, target: SampleSink, chosen: dict[str, str]) -> None:
        self.target = target
        self.chosen = {c: n for c, n in chosen.items() if c in SENSOR_CHANNELS}
        #: "<source>.<channel>" -> samples dropped
        self.dropped: dict[str, int] = {}

    def for_link(self) -> SampleSink:
        if not self.chosen:
            return self.target  # nothing to route: the link feeds the daemon directly
        return _Routed(self, LINK_CHANNEL, {c for c in SENSOR_CHANNELS if c not in self.chosen}, link_state=True)

    def for_sensor(self, channel: str) -> SampleSink:
        return _Routed(self, self.chosen[channel], {channel}, link_state=False)

    def drop(self, source: str, channel: str) -> None:
        key = f"{source}.{channel}"
        self.dropped[key] = self.dropped.get(key, 0) + 1
        if self.dropped[key] == 1:
            owner = self.chosen.get(channel, LINK_CHANNEL)
            log.info("samples dropped: another source provides this channel", source=source, channel=channel, provider=owner)


class _Routed:
    def __init__(self, router: SampleRouter, source: str, accepts: set[str], *, link_state: bool) -> None:
        self.router = router
        self.source = source
        self.accepts = accepts
        self.link_state = link_state

    def on_imu(self, sample: ImuSample) -> None:
        if "imu" in self.accepts:
            self.router.target.on_imu(sample)
        else:
            self.router.drop(self.source, "imu")

    def on_sonar(self, sample: SonarSample) -> None:
        if "sonar" in self.accepts:
            self.router.target.on_sonar(sample)
        else:
            self.router.drop(self.source, "sonar")

    def on_link_state(self, state: LinkState, reason: str) -> None:
        if self.link_state:  # a sensor plugin has no say in the link's state
            self.router.target.on_link_state(state, reason)
