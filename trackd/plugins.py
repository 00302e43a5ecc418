"""The plugin manager: loads entry points of group ``trackd`` and offers a typed facade.

Nothing outside this module calls ``pm.hook.*``: callers ask the :class:`PluginHost` for a
registry. Which plugins load is decided before any plugin module is imported: an allow-list and a
deny-list, from config (``[plugins] allow/deny``) and the environment (``TRACKD_PLUGINS``,
``TRACKD_PLUGINS_DENY``, comma-separated entry-point names). Where both set an allow-list, a
plugin must be on both.
"""

from __future__ import annotations

import importlib.metadata
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import pluggy

from trackd import PROJECT_NAME, hookspecs
from trackd.actions import ArmPrimitive, PrimitiveTable
from trackd.errors import TrackdError
from trackd.registry import CommandRegistry, Registry

ENTRY_POINT_GROUP = PROJECT_NAME
ENV_ALLOW = "TRACKD_PLUGINS"
ENV_DENY = "TRACKD_PLUGINS_DENY"
#: The plugin whose primitives come first: the paper's five, u_a = 0..4.
BUILTIN_PRIMITIVES_PLUGIN = "primitives"

#: registry -> (hook, what one entry is called in messages)
REGISTRY_HOOKS = {
    "transports": ("trackd_register_transports", "transport"),
    "policies": ("trackd_register_policies", "policy"),
    "missions": ("trackd_register_missions", "mission controller"),
    "teleops": ("trackd_register_teleops", "teleop source"),
    "sinks": ("trackd_register_sinks", "frame sink"),
}


@dataclass(frozen=True, slots=True)
class PluginInfo:
    name: str
    distribution: str | None
    version: str | None
    hooks: tuple[str, ...]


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
        if entrypoints:
            self.load_entrypoints()

    # -- loading -------------------------------------------------------------------------------

    def load_entrypoints(self) -> None:
        for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
            if not self.filter.admits(ep.name) or self.pm.has_plugin(ep.name):
                continue
            try:
                plugin = ep.load()
            except Exception as exc:  # a broken third-party plugin must say who it is
                raise TrackdError(
                    f"plugin {ep.name!r} ({ep.value}) failed to load: {type(exc).__name__}: {exc}; "
                    f"disable it with {ENV_DENY}={ep.name}"
                ) from exc
            self.register(plugin, ep.name)
            if ep.dist is not None:
                self._dists[ep.name] = (ep.dist.name, ep.dist.version)
        self.pm.check_pending()

    def register(self, plugin: object, name: str) -> None:
        self.pm.register(plugin, name=name)
        self.pm.check_pending()
        self._cache.clear()

    def unregister(self, name: str) -> None:
        self.pm.unregister(name=name)
        self._cache.clear()

    # -- introspection -------------------------------------------------------------------------

    def describe(self) -> list[PluginInfo]:
        infos = []
        for name, plugin in sorted(self.pm.list_name_plugin(), key=lambda np: str(np[0])):
            hooks = tuple(sorted(h.name for h in self.pm.get_hookcallers(plugin) or ()))
            dist, version = self._dists.get(str(name), (None, None))
            infos.append(PluginInfo(str(name), dist, version, hooks))
        return infos

    # -- the typed facade ----------------------------------------------------------------------

    def _impls(self, hook_name: str) -> list[pluggy.HookImpl]:
        impls = getattr(self.pm.hook, hook_name).get_hookimpls()
        return sorted(impls, key=lambda i: (i.plugin_name != BUILTIN_PRIMITIVES_PLUGIN, i.plugin_name))

    def _registry(self, kind: str) -> Registry[Any]:
        if kind not in self._cache:
            hook_name, noun = REGISTRY_HOOKS[kind]
            registry: Registry[Any] = Registry(noun)
            for impl in self._impls(hook_name):
                registry._current_plugin = impl.plugin_name
                impl.function(register=registry.register)
            self._cache[kind] = registry
        return self._cache[kind]

    def transports(self) -> Registry[Any]:
        return self._registry("transports")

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
            table = PrimitiveTable()
            for impl in self._impls("trackd_register_primitives"):

                def register(primitive: ArmPrimitive, _plugin: str = impl.plugin_name) -> None:
                    if not isinstance(primitive, ArmPrimitive):
                        raise TrackdError(f"plugin {_plugin!r} registered {primitive!r}, not an ArmPrimitive")
                    table.add(primitive)

                impl.function(register=register)
            self._cache["primitives"] = table
        return self._cache["primitives"]

    def commands(self, program: str) -> list[Any]:
        if "commands" not in self._cache:
            registry = CommandRegistry()
            for impl in self._impls("trackd_register_commands"):
                impl.function(register=registry.register)
            self._cache["commands"] = registry
        return self._cache["commands"].for_program(program)


_default_host: PluginHost | None = None


def get_host(allow: Iterable[str] | None = None, deny: Iterable[str] = ()) -> PluginHost:
    """The process's plugin host, built on first use (idempotent for the same filter)."""
    global _default_host
    wanted = PluginFilter.from_sources(allow, deny)
    if _default_host is None or _default_host.filter != wanted:
        _default_host = PluginHost(plugin_filter=wanted)
    return _default_host
