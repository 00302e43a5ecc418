"""The plugin manager: loads entry points of group ``trackd`` and offers a typed facade.

An entry point names a :class:`~trackd.plugin_declaration.PluginDeclaration`: the host turns it
into a pluggy plugin whose registration hooks register :class:`~trackd.registry.Deferred`
references, so a plugin's code is imported only when a config picks it (or a command needs it),
and an unchosen one never is. An entry point that names a module of ``@hookimpl`` functions (a
plugin written before declarations) is imported when it is loaded, as it always was.

Nothing outside this module calls ``pm.hook.*``: callers ask the :class:`PluginHost` for a
registry. Which plugins load is decided by entry-point name before any plugin module is imported:
an allow-list and a deny-list, from config (``[plugins] allow/deny``) and the environment
(``TRACKD_PLUGINS``, ``TRACKD_PLUGINS_DENY``, comma-separated entry-point names). Where both set an
allow-list, a plugin must be on both. Two distributions declaring one name are an error naming both.

A plugin that fails to import, or whose hook raises, is one line naming the plugin, its
distribution and the exception (the traceback goes to the debug log). An import failure is held
until the host is used for anything but the CLI's command list: a host built before the config is
read (the CLI's parser) must not fail a command whose config denies that plugin.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import pluggy

from trackd import PROJECT_NAME, hookimpl, hookspecs
from trackd.errors import TrackdError
from trackd.inputfiles import CONFIG, read_toml
from trackd.logsetup import get_logger
from trackd.model.actions import ArmPrimitive, PrimitiveTable
from trackd.plugin_declaration import KIND_REGISTRIES, PluginDeclaration
from trackd.registry import (
    ACTUATOR_CHANNELS,
    SENSOR_CHANNELS,
    Command,
    CommandRegistry,
    Deferred,
    Registry,
    plugin_error,
)

ENTRY_POINT_GROUP = PROJECT_NAME
ENV_ALLOW = "TRACKD_PLUGINS"
ENV_DENY = "TRACKD_PLUGINS_DENY"
#: The plugin whose primitives come first: the paper's five, u_a = 0..4.
BUILTIN_PRIMITIVES_PLUGIN = "primitives"

#: registry -> (hook, what one entry is called in messages)
REGISTRY_HOOKS = {
    "transports": ("trackd_register_transports", "transport"),
    "sensors": ("trackd_register_sensors", "sensor"),
    "actuators": ("trackd_register_actuators", "actuator"),
    "policies": ("trackd_register_policies", "policy"),
    "missions": ("trackd_register_missions", "mission controller"),
    "teleops": ("trackd_register_teleops", "teleop source"),
    "sinks": ("trackd_register_sinks", "frame sink"),
}

#: registry -> the channels its entries provide (``register(..., provides=...)``)
REGISTRY_CHANNELS = {"sensors": SENSOR_CHANNELS, "actuators": ACTUATOR_CHANNELS}


@dataclass(frozen=True, slots=True)
class PluginInfo:
    name: str
    distribution: str | None
    version: str | None
    hooks: tuple[str, ...]
    #: What its declaration offers, as "kind name" ("policy idle"), read without importing its
    #: code; empty for a plugin of hook functions.
    implementations: tuple[str, ...] = ()


def _split_env(name: str) -> set[str] | None:
    raw = os.environ.get(name)
    if raw is None:
        return None
    return {part.strip() for part in raw.split(",") if part.strip()}


@dataclass
class PluginFilter:
    allow: set[str] | None = None
    deny: set[str] = field(default_factory=set)

    @classmethod
    def from_sources(cls, allow: Iterable[str] | None = None, deny: Iterable[str] = ()) -> PluginFilter:
        env_allow = _split_env(ENV_ALLOW)
        allowed: set[str] | None = set(allow) if allow else None
        if env_allow is not None:
            allowed = env_allow if allowed is None else allowed & env_allow
        return cls(allowed, set(deny) | (_split_env(ENV_DENY) or set()))

    def admits(self, name: str) -> bool:
        if name in self.deny:
            return False
        return self.allow is None or name in self.allow


class PluginHost:
    """Owns the pluggy manager and builds the registries from the loaded plugins."""

    def __init__(self, *, entrypoints: bool = True, plugin_filter: PluginFilter | None = None) -> None:
        self.pm = pluggy.PluginManager(PROJECT_NAME)
        self.pm.add_hookspecs(hookspecs)
        self.filter = plugin_filter or PluginFilter.from_sources()
        self._dists: dict[str, tuple[str, str]] = {}
        self._cache: dict[str, Any] = {}
        #: Plugins that could not be loaded: raised by the first use of the host (see above).
        self.failures: dict[str, TrackdError] = {}
        if entrypoints:
            self.load_entrypoints()

    # -- loading -------------------------------------------------------------------------------

    def load_entrypoints(self) -> None:
        by_name: dict[str, list[importlib.metadata.EntryPoint]] = {}
        for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
            if self.filter.admits(ep.name):  # by name only: a denied plugin is never imported
                by_name.setdefault(ep.name, []).append(ep)
        for name, eps in sorted(by_name.items()):
            unique = {(_dist_label(ep), ep.value): ep for ep in eps}
            if len(unique) > 1:
                declared = " and ".join(f"{dist} ({value})" for dist, value in sorted(unique))
                self.failures[name] = TrackdError(
                    f"plugin name {name!r} is declared by two distributions: {declared}; uninstall one "
                    f"(denying {name!r} with [plugins] deny or {ENV_DENY} keeps both out)"
                )
                continue
            (ep,) = unique.values()
            if self.pm.has_plugin(name):
                continue
            try:
                plugin = ep.load()
                if isinstance(plugin, PluginDeclaration):
                    plugin = declared_plugin(plugin, name, _dist_label(ep))
            except Exception as exc:  # a broken third-party plugin must say who it is
                self.failures[name] = plugin_error(
                    exc, f"plugin {name!r} ({_dist_label(ep)}, {ep.value}) failed to import", name
                )
                continue
            try:
                self.register(plugin, name)
            except pluggy.PluginValidationError as exc:  # held like an import failure
                if self.pm.has_plugin(name):
                    self.pm.unregister(name=name)
                self.failures[name] = plugin_error(exc, f"plugin {name!r} ({_dist_label(ep)}, {ep.value}) is invalid", name)
                continue
            if ep.dist is not None:
                self._dists[name] = (ep.dist.name, ep.dist.version)
        self.pm.check_pending()

    def raise_failures(self) -> None:
        """Raise the first plugin that failed to load, its traceback logged at debug level."""
        for name, error in sorted(self.failures.items()):
            cause = error.__cause__
            if cause is not None:
                get_logger("trackd.plugins").debug(
                    "plugin failed to load", plugin=name, exc_info=(type(cause), cause, cause.__traceback__)
                )
            raise error

    def register(self, plugin: object, name: str) -> None:
        """Add a plugin: a :class:`PluginDeclaration`, or a module or object with hook functions."""
        if isinstance(plugin, PluginDeclaration):
            plugin = declared_plugin(plugin, name, "registered in code")
        self.pm.register(plugin, name=name)
        self.pm.check_pending()
        self._cache.clear()

    def unregister(self, name: str) -> None:
        self.pm.unregister(name=name)
        self._cache.clear()

    # -- introspection -------------------------------------------------------------------------

    def describe(self) -> list[PluginInfo]:
        self.raise_failures()
        infos = []
        for name, plugin in sorted(self.pm.list_name_plugin(), key=lambda np: str(np[0])):
            hooks = tuple(sorted(h.name for h in self.pm.get_hookcallers(plugin) or ()))
            dist, version = self._dists.get(str(name), (None, None))
            declaration = getattr(plugin, "declaration", None)
            impls = declaration.implementations if isinstance(declaration, PluginDeclaration) else ()
            offers = tuple(f"{i.kind} {i.name}" for i in impls)
            infos.append(PluginInfo(str(name), dist, version, hooks, offers))
        return infos

    # -- the typed facade ----------------------------------------------------------------------

    def _impls(self, hook_name: str) -> list[pluggy.HookImpl]:
        impls = getattr(self.pm.hook, hook_name).get_hookimpls()
        return sorted(impls, key=lambda i: (i.plugin_name != BUILTIN_PRIMITIVES_PLUGIN, i.plugin_name))

    def _call(self, impl: pluggy.HookImpl, hook_name: str, register: Callable[..., Any]) -> None:
        """One plugin's registration hook; what it raises is one line naming it."""
        try:
            impl.function(register=register)
        except TrackdError:
            raise
        except Exception as exc:
            name = impl.plugin_name
            dist = self._dists.get(name)
            where = f"{dist[0]} {dist[1]}" if dist else "registered in code"
            error = plugin_error(exc, f"plugin {name!r} ({where}) raised in {hook_name}", name)
            get_logger("trackd.plugins").debug("plugin hook raised", plugin=name, hook=hook_name, exc_info=True)
            raise error from exc

    def _registry(self, kind: str) -> Registry[Any]:
        if kind not in self._cache:
            self.raise_failures()
            hook_name, noun = REGISTRY_HOOKS[kind]
            registry: Registry[Any] = Registry(noun, REGISTRY_CHANNELS.get(kind, ()))
            for impl in self._impls(hook_name):
                registry._current_plugin = impl.plugin_name
                self._call(impl, hook_name, registry.register)
            self._cache[kind] = registry
        return self._cache[kind]

    def transports(self) -> Registry[Any]:
        return self._registry("transports")

    def sensors(self) -> Registry[Any]:
        """Sensors (:class:`trackd.interfaces.Sensor`) that ``[channels] imu/sonar`` may name."""
        return self._registry("sensors")

    def actuators(self) -> Registry[Any]:
        """Tracks and arms (:class:`trackd.interfaces.Tracks`, :class:`~trackd.interfaces.Arm`)."""
        return self._registry("actuators")

    def policies(self) -> Registry[Any]:
        return self._registry("policies")

    def missions(self) -> Registry[Any]:
        return self._registry("missions")

    def teleops(self) -> Registry[Any]:
        return self._registry("teleops")

    def sinks(self) -> Registry[Any]:
        return self._registry("sinks")

    def primitives(self) -> PrimitiveTable:
        if "primitives" not in self._cache:
            self.raise_failures()
            table = PrimitiveTable()
            for impl in self._impls("trackd_register_primitives"):

                def register(primitive: ArmPrimitive, _plugin: str = impl.plugin_name) -> None:
                    if not isinstance(primitive, ArmPrimitive):
                        raise TrackdError(f"plugin {_plugin!r} registered {primitive!r}, not an ArmPrimitive")
                    table.add(primitive)

                self._call(impl, "trackd_register_primitives", register)
            self._cache["primitives"] = table
        return self._cache["primitives"]

    def commands(self, program: str) -> list[Any]:
        """The plugins' subcommands; the one use that does not raise :attr:`failures`."""
        if "commands" not in self._cache:
            registry = CommandRegistry()
            for impl in self._impls("trackd_register_commands"):
                self._call(impl, "trackd_register_commands", registry.register)
            self._cache["commands"] = registry
        return self._cache["commands"].for_program(program)


def _dist_label(ep: importlib.metadata.EntryPoint) -> str:
    return f"distribution {ep.dist.name} {ep.dist.version}" if ep.dist is not None else "no distribution"


def declared_plugin(declaration: PluginDeclaration, name: str, where: str) -> SimpleNamespace:
    """The pluggy plugin of a declaration: its registration hooks register :class:`Deferred`
    references, so registering imports none of the plugin's code. Its ``hooks`` module, if any,
    is imported here and its hook functions join the plugin's."""
    hooks: dict[str, Callable[..., None]] = {}
    by_registry: dict[str, list[Any]] = {}
    for impl in declaration.implementations:
        by_registry.setdefault(KIND_REGISTRIES[impl.kind], []).append(impl)
    for registry_name, impls in by_registry.items():
        hooks[REGISTRY_HOOKS[registry_name][0]] = _registration_hook(impls, name, where)
    if declaration.primitives is not None:
        hooks["trackd_register_primitives"] = _primitives_hook(Deferred(declaration.primitives, name, where))
    if declaration.commands:
        hooks["trackd_register_commands"] = _commands_hook(declaration.commands, name, where)
    if declaration.hooks is not None:
        module = importlib.import_module(declaration.hooks)
        for attr in dir(module):
            function = getattr(module, attr)
            if attr.startswith("trackd_") and hasattr(function, f"{PROJECT_NAME}_impl"):
                if attr in hooks:
                    raise TrackdError(f"plugin {name!r}: {declaration.hooks}.{attr} repeats what its declaration registers")
                hooks[attr] = function
    return SimpleNamespace(declaration=declaration, **hooks)


def _registration_hook(impls: list[Any], plugin: str, where: str) -> Callable[..., None]:
    def register_declared(register: Callable[..., None]) -> None:
        for impl in impls:
            options = Deferred(impl.options, plugin, where) if isinstance(impl.options, str) else impl.options
            check = Deferred(impl.check, plugin, where) if impl.check else None
            register(impl.name, Deferred(impl.factory, plugin, where), options=options, check=check,
                     provides=impl.provides, description=impl.description)

    return hookimpl(register_declared)


def _commands_hook(commands: tuple[Any, ...], plugin: str, where: str) -> Callable[..., None]:
    def register_declared(register: Callable[[Command], None]) -> None:
        for c in commands:
            register(Command(c.name, c.help, LazyCall(Deferred(c.add_arguments, plugin, where)),
                             LazyCall(Deferred(c.run, plugin, where)), c.program))

    return hookimpl(register_declared)


class LazyCall:
    """A declared command's ``add_arguments`` or ``run``: its module imported at the first call.
    ``lazy`` tells the CLI it may leave a command it does not run unimported."""

    lazy = True

    def __init__(self, target: Deferred) -> None:
        self.target = target

    def __call__(self, *args: Any) -> Any:
        return self.target.resolve()(*args)


def _primitives_hook(primitives: Deferred) -> Callable[..., None]:
    def register_declared(register: Callable[[ArmPrimitive], None]) -> None:
        for primitive in primitives.resolve():
            register(primitive)

    return hookimpl(register_declared)


_default_host: PluginHost | None = None


def get_host(allow: Iterable[str] | None = None, deny: Iterable[str] = ()) -> PluginHost:
    """The process's plugin host, built on first use (idempotent for the same filter)."""
    global _default_host
    wanted = PluginFilter.from_sources(allow, deny)
    if _default_host is None or _default_host.filter != wanted:
        _default_host = PluginHost(plugin_filter=wanted)
    return _default_host


def config_path_in(argv: Sequence[str]) -> str | None:
    """The config file a command line names: ``--config FILE``, ``--config=FILE``, ``config check FILE``."""
    args = list(argv)
    for i, arg in enumerate(args):
        if arg == "--config" and i + 1 < len(args):
            return args[i + 1]
        if arg.startswith("--config="):
            return arg.split("=", 1)[1]
    positional = [a for a in args if not a.startswith("-")]
    if positional[:2] == ["config", "check"] and len(positional) > 2:
        return positional[2]
    return None


def get_host_for_argv(argv: Sequence[str] | None = None) -> PluginHost:
    """The host a command line's config asks for, built before the command is parsed.

    A CLI needs its plugins' subcommands to parse its arguments, so it must load plugins before
    it reads the config properly; reading ``[plugins]`` first keeps a plugin the config denies
    from ever being imported. Any problem with the file leaves the filter to the environment:
    the command itself reports it.
    """
    path = config_path_in(sys.argv[1:] if argv is None else argv)
    allow: list[str] = []
    deny: list[str] = []
    if path:
        try:
            section = read_toml(path, CONFIG).get("plugins", {})  # a FIFO or device must not hang here
        except (OSError, TrackdError):
            section = {}
        if isinstance(section, dict):
            allow, deny = _names(section.get("allow")), _names(section.get("deny"))
    return get_host(allow, deny)


def _names(value: object) -> list[str]:
    return [v for v in value if isinstance(v, str)] if isinstance(value, list) else []
