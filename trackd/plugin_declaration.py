"""A plugin's declaration: what it offers, read without importing its code.

An entry point of group ``trackd`` names a :class:`PluginDeclaration`; the host reads it to know
each implementation's kind, name, channels and description, and imports the implementation
(``"module:attribute"``) only when a config picks it or a command needs it, as Home Assistant
reads an integration's manifest and python-can a backend's ``(module, class)`` pair. A
declaration module imports nothing but this one::

    from trackd.plugin_declaration import Implementation, PluginDeclaration

    plugin = PluginDeclaration(
        Implementation("policy", "forward", "trackd_forward.policy:make_forward",
                       options="trackd_forward.policy:ForwardOptions", description="always forward"),
    )

This module is imported by every process that loads plugins: it must stay free of imports.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

#: kind -> the host's registry of that kind (``trackd.plugins.PluginHost.<registry>()``)
KIND_REGISTRIES = {
    "transport": "transports",
    "sensor": "sensors",
    "actuator": "actuators",
    "policy": "policies",
    "mission": "missions",
    "teleop": "teleops",
    "sink": "sinks",
}


class DeclarationError(ValueError):
    """A declaration that cannot be right (unknown kind, a reference without ``module:attribute``)."""


def check_reference(value: str, what: str) -> None:
    module, sep, attribute = value.partition(":")
    if not sep or not module or not attribute or not all(part.isidentifier() for part in (*module.split("."), *attribute.split("."))):
        raise DeclarationError(f"{what} must be 'module:attribute', got {value!r}")


def import_reference(value: str) -> Any:
    """The object ``"module:attribute"`` names (``attribute`` may be dotted); what the import raises, raised."""
    module_name, _, attribute = value.partition(":")
    obj: Any = importlib.import_module(module_name)
    for part in attribute.split("."):
        obj = getattr(obj, part)
    return obj


@dataclass(frozen=True, slots=True)
class Implementation:
    """One thing a plugin offers, chosen in config by ``kind`` and ``name``.

    ``factory``: ``"module:attribute"`` of ``factory(options, context)``, imported when the config
    picks it. ``options``: the dataclass its options table is validated against — the class
    itself, or ``"module:Class"`` imported with the factory — or None. ``check``:
    ``"module:attribute"`` of ``check(options, context)`` for ``trackd config check``, or None.
    ``provides``: for sensors and actuators, the channels it can take.
    """

    kind: str
    name: str
    factory: str
    options: type | str | None = None
    check: str | None = None
    provides: tuple[str, ...] = ()
    description: str = ""

    def __post_init__(self) -> None:
        where = f"{self.kind} {self.name!r}"
        if self.kind not in KIND_REGISTRIES:
            raise DeclarationError(f"{where}: kind must be one of {', '.join(KIND_REGISTRIES)}")
        if not isinstance(self.name, str) or not self.name:
            raise DeclarationError(f"{where}: name must be a non-empty string")
        check_reference(self.factory, f"{where}: factory")
        if isinstance(self.options, str):
            check_reference(self.options, f"{where}: options")
        if self.check is not None:
            check_reference(self.check, f"{where}: check")
        object.__setattr__(self, "provides", tuple(self.provides))

    @property
    def modules(self) -> set[str]:
        """The modules its references name (imported only when it is used)."""
        refs = [self.factory, self.check, self.options if isinstance(self.options, str) else None]
        return {ref.partition(":")[0] for ref in refs if ref}


@dataclass(frozen=True, slots=True)
class CommandDeclaration:
    """A subcommand of ``trackd`` (or ``trackctl``: ``program``) a plugin adds. ``add_arguments``
    and ``run`` are ``"module:attribute"`` references, imported only when the command is the one
    invoked (or a completion script lists every option): the others appear in ``--help`` by
    their ``help`` alone, so ``trackd run`` never imports a plugin's command."""

    name: str
    help: str
    add_arguments: str
    run: str
    program: str = "trackd"

    def __post_init__(self) -> None:
        where = f"command {self.name!r}"
        if not isinstance(self.name, str) or not self.name or self.name.startswith("-"):
            raise DeclarationError(f"{where}: name must be a word")
        if self.program not in ("trackd", "trackctl"):
            raise DeclarationError(f"{where}: program must be trackd or trackctl, got {self.program!r}")
        check_reference(self.add_arguments, f"{where}: add_arguments")
        check_reference(self.run, f"{where}: run")


@dataclass(frozen=True, slots=True)
class PluginDeclaration:
    """What one entry point offers: implementations, arm primitives, and hooks.

    ``primitives``: ``"module:attribute"`` of a sequence of :class:`trackd.model.actions.ArmPrimitive`,
    imported whenever the action table is built (nearly every command: keep that module light).
    ``hooks``: a module of ``@trackd.hookimpl`` functions (``trackd_register_commands`` for extra
    subcommands), imported when the plugin is loaded, as a plugin without a declaration is.
    """

    implementations: tuple[Implementation, ...] = ()
    primitives: str | None = None
    hooks: str | None = None
    commands: tuple[CommandDeclaration, ...] = ()

    def __init__(self, *implementations: Implementation, primitives: str | None = None, hooks: str | None = None,
                 commands: tuple[CommandDeclaration, ...] = ()) -> None:
        for command in commands:
            if not isinstance(command, CommandDeclaration):
                raise DeclarationError(f"a plugin declaration's commands are CommandDeclaration(...) objects, got {command!r}")
        for impl in implementations:
            if not isinstance(impl, Implementation):
                raise DeclarationError(f"a plugin declaration takes Implementation(...) objects, got {impl!r}")
        if primitives is not None:
            check_reference(primitives, "primitives")
        if hooks is not None and not all(part.isidentifier() for part in hooks.split(".")):
            raise DeclarationError(f"hooks must name a module, got {hooks!r}")
        object.__setattr__(self, "implementations", tuple(implementations))
        object.__setattr__(self, "primitives", primitives)
        object.__setattr__(self, "hooks", hooks)
        object.__setattr__(self, "commands", tuple(commands))
