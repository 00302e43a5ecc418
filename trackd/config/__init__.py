"""The daemon's configuration: TOML → typed, validated dataclasses.

``load_config(path)`` reads and checks the file; ``check_plugins(config, host)`` then checks every
plugin name it picks and each plugin's own ``options`` table. Every problem is one line naming
the file, the key path and what was expected (:class:`~trackd.errors.ConfigErrors`).

Every relative path in a config file resolves against the file's folder, never the working
directory: ``parse_config`` makes them absolute as the file is read (:mod:`trackd.config.paths`).
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trackd.config.bringup import BringupSection
from trackd.config.paths import (
    config_folder,
    directory_problem,
    is_path,
    nul_problem,
    path_options,
    path_problem,
    resolve_core,
    resolve_options,
    socket_parent_problem,
)
from trackd.config.settings import Parser, parse_options, setting, to_plain
from trackd.errors import ConfigError, ConfigErrors, TrackdError, UnknownNameError
from trackd.model.records import MODES
from trackd.registry import ACTUATOR_CHANNELS, LINK_CHANNEL, SENSOR_CHANNELS

if TYPE_CHECKING:
    from trackd.plugins import PluginHost

LOG_LEVELS = ("debug", "info", "warning", "error")
CHANNELS = SENSOR_CHANNELS + ACTUATOR_CHANNELS
#: Sinks that show a run but keep no record of it: a config must name another (``check_ready``).
LOGLESS_SINKS = frozenset({"web", "foxglove"})
#: The longest path an AF_UNIX socket can be bound at: sun_path is 108 bytes with its NUL.
SUN_PATH_MAX = 107


@dataclass
class DaemonSection:
    log_level: str = setting("info", choices=LOG_LEVELS)
    #: Control socket and other run-time files (systemd RuntimeDirectory=).
    runtime_dir: str = "/run/trackd"
    #: Logs of runs (systemd StateDirectory=).
    state_dir: str = "/var/lib/trackd"
    #: Each shutdown stage (safe stop, task cancellation, log flush, link close) gets this long.
    shutdown_stage_s: float = setting(2.0, gt=0, le=30)
    #: How long the MCU has to acknowledge a safe-stop command.
    safe_stop_timeout_s: float = setting(0.5, gt=0, le=10)
    #: The fixed-rate tasks' timer is armed this early and busy-waits the rest, so they wake on
    #: their deadlines to ~0.1 ms despite the kernel's wake-up tail (0: no busy-wait; costs
    #: about half of it in CPU per wake-up, ~2 % of one core at 0.6 ms).
    wake_spin_ms: float = setting(0.6, ge=0, le=5)

    def check(self) -> list[tuple[str, str]]:
        return [(key, problem) for key in ("runtime_dir", "state_dir") if (problem := nul_problem(getattr(self, key)))]


@dataclass
class PluginsSection:
    allow: list[str] = setting([])
    deny: list[str] = setting([])


@dataclass
class LinkSection:
    transport: str = "serial"
    options: dict[str, Any] = setting({})


@dataclass
class ChannelsSection:
    """Which plugin provides each channel: "link" (the MCU link, the default) or the name of a
    sensor (imu, sonar) or actuator (tracks, arm) plugin, its options in ``options.<channel>``."""

    imu: str = "link"
    sonar: str = "link"
    tracks: str = "link"
    arm: str = "link"
    options: dict[str, dict[str, Any]] = setting({})

    def chosen(self) -> dict[str, str]:
        """channel -> plugin name, for the channels not left to the link."""
        return {c: getattr(self, c) for c in CHANNELS if getattr(self, c) != LINK_CHANNEL}

    def check(self) -> list[tuple[str, str]]:
        problems = []
        for channel in self.options:
            if channel not in CHANNELS:
                problems.append((f"options.{channel}", f"unknown channel; expected one of: {', '.join(CHANNELS)}"))
            elif getattr(self, channel) == LINK_CHANNEL:
                problems.append((f"options.{channel}", (
                    f"options for a channel the link provides; set [channels] {channel} to a plugin, "
                    "or put the link's options in [link.options]"
                )))
        return problems


@dataclass
class ImuSection:
    rate_hz: float = setting(30.0, gt=0, le=1000)
    #: Low-pass cut-off. 3 Hz: the 10 Hz policy tick aliases anything above 5 Hz, and a
    #: first-order filter needs headroom below that; the robot's pitch/roll motions (a topple,
    #: a stair edge) take 0.5–2 s, well inside 3 Hz, and the filter's delay (~50 ms) is half a tick.
    cutoff_hz: float = setting(3.0, gt=0)
    order: int = setting(1, ge=1, le=4)
    #: The heading o_t's yaw is measured from; unset: the first yaw after start or resume.
    yaw_ref_deg: float | None = setting(None, ge=-180, le=180)

    def check(self) -> list[tuple[str, str]]:
        nyquist = self.rate_hz / 2
        if self.cutoff_hz >= nyquist:
            return [("cutoff_hz", f"must be below half the sampling rate ({nyquist:g} Hz at rate_hz = {self.rate_hz:g}); got {self.cutoff_hz:g}")]
        return []


@dataclass
class SonarSection:
    rate_hz: float = setting(20.0, gt=0, le=100)
    min_cm: float = setting(2.0, ge=0)
    max_cm: float = setting(400.0, gt=0, le=1000)
    #: A reading this far from the recent median is an outlier (the HC-SR04's stray echoes).
    outlier_cm: float = setting(40.0, gt=0)

    def check(self) -> list[tuple[str, str]]:
        if self.min_cm >= self.max_cm:
            return [("min_cm", f"must be below max_cm ({self.max_cm:g}); got {self.min_cm:g}")]
        return []


@dataclass
class TickSection:
    rate_hz: float = setting(10.0, gt=0, le=100)


@dataclass
class MissionSection:
    controller: str = "delivery"
    options: dict[str, Any] = setting({})


@dataclass
class PolicySlot:
    plugin: str = "idle"
    options: dict[str, Any] = setting({})


@dataclass
class TeleopSection:
    #: "" for none.
    source: str = ""
    options: dict[str, Any] = setting({})


@dataclass
class WatchdogSection:
    #: A sensor older than this many of its own periods is stale.
    stale_periods: float = setting(3.0, gt=0, le=100)
    #: A policy tick taking longer than this fraction of its period is an overrun.
    tick_budget: float = setting(0.8, gt=0, le=1.0)
    #: A plugin call that has not returned in this long is hung.
    hang_timeout_s: float = setting(0.5, gt=0, le=10)
    #: Healthy ticks before a tick-overrun or hung-plugin stop clears by itself (e-stop never does).
    resume_after_ticks: int = setting(5, ge=1, le=1000)
    #: Ticks of fresh samples and link up before a stale-sensor or link-down stop clears
    #: (1: the first tick the data flows again).
    sensor_resume_after_ticks: int = setting(1, ge=1, le=1000)
    #: The watchdog task's rate: task heartbeats, systemd's WATCHDOG=1, status lines.
    rate_hz: float = setting(10.0, gt=0, le=100)


@dataclass
class ControlSection:
    socket: str = "/run/trackd/ctl.sock"
    #: Group whose members may use trackctl, besides root and the daemon's own user.
    group: str = "trackd"
    mode: int = setting(0o660, ge=0, le=0o777, octal=True)
    max_request_bytes: int = setting(4096, ge=64, le=1 << 20)
    #: A request must arrive whole within this long of its first byte (slow senders are cut off).
    request_timeout_s: float = setting(2.0, gt=0, le=60)
    #: A connection that sends no request for this long is closed.
    idle_timeout_s: float = setting(60.0, gt=0, le=3600)
    #: Connections served at once; beyond this a connection may only send an e-stop.
    max_clients: int = setting(16, ge=1, le=1024)
    #: Connections held at once; beyond this a new one is closed at once, so connections never
    #: use up the daemon's file descriptors (the e-stop socket needs none).
    max_connections: int = setting(256, ge=1, le=65536)
    #: The e-stop datagram socket ("": estop.sock beside ``socket``); same mode and group.
    estop_socket: str = ""

    def estop_path(self) -> str:
        from trackd.ctl.protocol import estop_path_for

        return self.estop_socket or estop_path_for(self.socket)

    def check(self) -> list[tuple[str, str]]:
        problems = []
        if self.max_connections < self.max_clients:
            problems.append(("max_connections", f"must be at least max_clients ({self.max_clients}); got {self.max_connections}"))
        nul = [(key, problem) for key in ("socket", "estop_socket") if (problem := nul_problem(getattr(self, key)))]
        if nul:  # a path that cannot exist: nothing more to say of it
            return problems + nul
        if self.socket:
            estop = self.estop_path()
            if estop == self.socket:
                problems.append(("estop_socket", f"must differ from socket ({self.socket!r})"))
            elif len(estop.encode()) > 107:
                problems.append(("estop_socket", f"a Unix socket path is at most 107 bytes; {estop!r} is {len(estop.encode())}"))
        return problems


@dataclass
class LogSection:
    sinks: list[str] = setting(["msgpack"])
    options: dict[str, dict[str, Any]] = setting({})

    def check(self) -> list[tuple[str, str]]:
        # A sink listed twice gets the same run id twice: its second copy finds its file taken.
        return [(f"sinks[{i}]", f"{name!r} is listed twice; name each sink once")
                for i, name in enumerate(self.sinks) if name in self.sinks[:i]]


@dataclass
class Config:
    daemon: DaemonSection = field(default_factory=DaemonSection)
    plugins: PluginsSection = field(default_factory=PluginsSection)
    link: LinkSection = field(default_factory=LinkSection)
    channels: ChannelsSection = field(default_factory=ChannelsSection)
    imu: ImuSection = field(default_factory=ImuSection)
    sonar: SonarSection = field(default_factory=SonarSection)
    tick: TickSection = field(default_factory=TickSection)
    mission: MissionSection = field(default_factory=MissionSection)
    policies: dict[str, PolicySlot] = setting({})
    teleop: TeleopSection = field(default_factory=TeleopSection)
    watchdog: WatchdogSection = field(default_factory=WatchdogSection)
    control: ControlSection = field(default_factory=ControlSection)
    log: LogSection = field(default_factory=LogSection)
    bringup: BringupSection = field(default_factory=BringupSection)
    #: The file this came from ("" when built in code).
    source: str = ""

    def check(self) -> list[tuple[str, str]]:
        problems = [
            (f"policies.{mode}", f"unknown mode; expected one of: {', '.join(MODES)}")
            for mode in self.policies
            if mode not in MODES
        ]
        # Every socket the daemon binds, so that a socket setting added later is checked too,
        # except those the section's own check already reports (one line per problem).
        own = getattr(self.control, "check", None)
        reported = {key for key, _ in own()} if own else set()
        for f in dataclasses.fields(self.control):
            value = getattr(self.control, f.name)
            if (f.name == "socket" or f.name.endswith("_socket")) and isinstance(value, str) and f.name not in reported:
                size = len(os.fsencode(value))
                if size > SUN_PATH_MAX:
                    problems.append((f"control.{f.name}", (
                        f"{size} bytes, longer than the {SUN_PATH_MAX} a Unix socket path may have (sun_path); "
                        "use a shorter path"
                    )))
        return problems

    def resolve_path(self, value: str) -> Path:
        """A path named in this config: relative ones are relative to the config file's folder."""
        path = Path(value).expanduser()
        if not path.is_absolute() and self.source and not self.source.startswith("<"):
            path = Path(self.source).resolve().parent / path
        return path

    def to_dict(self) -> dict[str, Any]:
        data = to_plain(self)
        data.pop("source", None)
        if data.get("bringup") == to_plain(BringupSection()):
            data.pop("bringup")  # no bring-up recorded here: nothing to show
        return data


def parse_config(data: dict[str, Any], file: str = "<config>", host: PluginHost | None = None) -> Config:
    """Build the config; with ``host``, also check plugin names and options, reporting all at once.
    Relative paths become absolute, against the folder of ``file``."""
    parser = Parser(file)
    if "source" in data:
        parser.error("source", "unknown key")
        data = {k: v for k, v in data.items() if k != "source"}
    folder = config_folder(file)
    if folder is not None:
        data = resolve_core(data, folder)
    config = parser.parse(Config, data, "")
    config.source = file
    if folder is not None:
        # The inner tables may be the caller's own: copied before their paths change.
        config.log.options = {k: dict(v) if isinstance(v, dict) else v for k, v in config.log.options.items()}
        config.channels.options = {k: dict(v) if isinstance(v, dict) else v for k, v in config.channels.options.items()}
        resolve_options(_slots(config), folder, host)
    if host is not None:
        try:
            check_plugins(config, host)
        except ConfigErrors as exc:
            parser.errors.extend(exc.errors)
    parser.raise_if_errors()
    return config


def load_config(path: str | Path, host: PluginHost | None = None) -> Config:
    from trackd.inputfiles import CONFIG, read_toml

    path = Path(path)
    data = read_toml(path, CONFIG)  # a regular file, bounded in size and nesting
    if not data:  # else the daemon would run on the robot's defaults, creating /var/lib/trackd
        raise ConfigErrors([ConfigError(str(path), "", (
            "the config is empty; start from etc/trackd-sim.toml (the simulator) or etc/trackd.toml (the robot)"
        ))])
    return parse_config(data, str(path), host)


def _slots(config: Config) -> list[tuple[str, str, str, dict[str, Any]]]:
    """(registry, chosen name, key path of the name, options) for each plugin the config picks."""
    slots = [
        ("transports", config.link.transport, "link.transport", config.link.options),
        ("missions", config.mission.controller, "mission.controller", config.mission.options),
    ]
    slots += [("policies", s.plugin, f"policies.{m}.plugin", s.options) for m, s in config.policies.items()]
    for channel, name in config.channels.chosen().items():
        registry = "sensors" if channel in SENSOR_CHANNELS else "actuators"
        slots.append((registry, name, f"channels.{channel}", config.channels.options.get(channel, {})))
    if config.teleop.source:
        slots.append(("teleops", config.teleop.source, "teleop.source", config.teleop.options))
    for i, sink in enumerate(config.log.sinks):
        slots.append(("sinks", sink, f"log.sinks[{i}]", config.log.options.get(sink, {})))
    return slots


def check_plugins(config: Config, host: PluginHost, *, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """Check every plugin name and options table; returns the parsed options by key path.
    ``skip``: key prefixes of slots the caller does not build (lockstep: "link.", "log.")."""
    file = config.source or "<config>"
    errors: list[ConfigError] = []
    parsed: dict[str, Any] = {}
    for registry_name, name, key, options in _slots(config):
        if key.startswith(skip):
            continue
        registry = getattr(host, registry_name)()
        try:
            entry = registry.get(name)
        except UnknownNameError as unknown:
            problem = _unknown_channel(registry, key.split(".", 1)[1], name) if key.startswith("channels.") else unknown
            errors.append(ConfigError(file, key, str(problem)))
            continue
        channel = key.split(".", 1)[1] if key.startswith("channels.") else None
        if channel is not None and channel not in entry.provides:
            errors.append(ConfigError(file, key, (
                f"{registry.kind} {name!r} provides {', '.join(entry.provides)}, not {channel}; "
                f"known for {channel}: {', '.join(_known_for(registry, channel))}"
            )))
            continue
        where = _options_key(key, name)
        try:
            parsed[key] = parse_options(entry.options, options, where, file)
        except ConfigErrors as exc:
            errors.extend(exc.errors)
    for sink in config.log.options:
        if sink not in config.log.sinks:
            errors.append(ConfigError(file, f"log.options.{sink}", f"options for a sink not in log.sinks ({', '.join(config.log.sinks)})"))
    if errors:
        raise ConfigErrors(errors)
    return parsed


def _options_key(key: str, name: str) -> str:
    """Where a plugin's options live in the file, for the plugin chosen at ``key``."""
    if key.startswith("log."):
        return f"log.options.{name}"
    if key.startswith("channels."):
        return f"channels.options.{key.split('.', 1)[1]}"
    return key.rsplit(".", 1)[0] + ".options"


def _known_for(registry: Any, channel: str) -> list[str]:
    return [LINK_CHANNEL] + sorted(e.name for e in registry if channel in e.provides)


def _unknown_channel(registry: Any, channel: str, name: str) -> UnknownNameError:
    return UnknownNameError(f"{channel} {registry.kind}", name, _known_for(registry, channel))


def check_ready(config: Config, host: PluginHost) -> list[str]:
    """What ``trackd run`` needs beyond a valid file; returns notes, raises :class:`ConfigErrors`.

    Each chosen plugin's ``check`` runs (the ``lstm`` policy loads its model file with the
    loader ``run`` uses), and the daemon's directories must be, or be able to become, directories.
    Permissions are only noted: the check may run as another user than the daemon.
    """
    from trackd.interfaces import PluginContext
    from trackd.registry import OptionError

    file = config.source or "<config>"
    errors: list[ConfigError] = []
    notes: list[str] = []
    parsed = check_plugins(config, host)
    context = PluginContext(config=config, primitives=host.primitives())
    for registry_name, name, key, options in _slots(config):
        entry = getattr(host, registry_name)().get(name)
        where = _options_key(key, name)
        missing = False
        for option, kind in path_options(registry_name, name, entry.options).items():
            value = options.get(option) if isinstance(options, dict) else None
            if not is_path(kind, value):
                continue
            problem, note = path_problem(kind, value, file)
            if problem:
                errors.append(ConfigError(file, f"{where}.{option}", problem))
                missing = True
            elif note:
                notes.append(f"{where}.{option}: {note}")
        if entry.check is None or missing:  # a missing file is one line, not one more from its loader
            continue
        options = parsed[key]
        mode = key.split(".")[1] if registry_name == "policies" else ""
        if mode in MODES and getattr(options, "mode", None) == "":
            # A policy is checked against the slot it fills even where its options leave mode out.
            options = dataclasses.replace(options, mode=mode)
        try:
            entry.check(options, context)
        except OptionError as exc:
            errors.append(ConfigError(file, f"{where}.{exc.option}", str(exc)))
        except TrackdError as exc:
            errors.append(ConfigError(file, key, str(exc)))
    for key in ("state_dir", "runtime_dir"):
        problem, note = directory_problem(getattr(config.daemon, key))
        if problem:
            errors.append(ConfigError(file, f"daemon.{key}", problem))
        elif note:
            notes.append(f"daemon.{key}: {note}")
    if config.control.socket:
        sockets = [("socket", config.control.socket)] + ([("estop_socket", config.control.estop_socket)] if config.control.estop_socket else [])
        for key, path in sockets:  # the default e-stop socket lies beside the control socket: one line
            if problem := socket_parent_problem(path):
                errors.append(ConfigError(file, f"control.{key}", problem))
    notes += config.bringup.notes()
    if not [name for name in config.log.sinks if name not in LOGLESS_SINKS]:
        errors.append(ConfigError(file, "log.sinks", (
            f"no sink keeps a log of the run ([{', '.join(map(json.dumps, config.log.sinks))}]); add \"msgpack\": "
            "a run is never driven without its log"
        )))
    if errors:
        raise ConfigErrors(errors)
    return notes


