"""Registries that plugins fill through the ``trackd_register_*`` hooks.

Config picks an implementation by name; an unknown name is an error that lists the known ones.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from trackd.errors import InputError, TrackdError, UnknownNameError
from trackd.logsetup import get_logger
from trackd.plugin_declaration import import_reference

T = TypeVar("T")

#: The four channels a robot has; each comes from the MCU link unless ``[channels]`` names a
#: sensor or actuator plugin for it.
SENSOR_CHANNELS = ("imu", "sonar")
ACTUATOR_CHANNELS = ("tracks", "arm")
#: The ``[channels]`` value that keeps a channel on the MCU link.
LINK_CHANNEL = "link"


class Deferred:
    """An object named ``"module:attribute"`` by a plugin's declaration, imported on first use.

    What the import raises becomes one line naming the plugin, its distribution and the
    reference (the traceback goes to the debug log), raised by every use after it.
    """

    __slots__ = ("reference", "plugin", "where", "_value", "_error")

    def __init__(self, reference: str, plugin: str, where: str) -> None:
        self.reference = reference
        self.plugin = plugin
        #: Where the plugin comes from, as messages say it ("distribution trackd 0.1.0").
        self.where = where
        self._value: Any = None
        self._error: TrackdError | None = None

    def resolve(self) -> Any:
        if self._error is not None:
            raise self._error
        if self._value is None:
            try:
                self._value = import_reference(self.reference)
            except Exception as exc:  # a broken plugin must say who it is
                self._error = plugin_error(exc, f"plugin {self.plugin!r} ({self.where}, {self.reference}) failed to import", self.plugin)
                get_logger("trackd.plugins").debug("plugin failed to import", plugin=self.plugin,
                                                   reference=self.reference, exc_info=exc)
                raise self._error from exc
        return self._value

    def __repr__(self) -> str:
        return f"Deferred({self.reference!r})"


def _resolved(value: Any) -> Any:
    return value.resolve() if isinstance(value, Deferred) else value


class Entry(Generic[T]):
    """One registered implementation.

    ``options`` is the dataclass its config table is validated against (None: takes none).
    ``check(options, context)``, when given, checks what the factory will need (a model file
    loads, a device exists) without starting anything: ``trackd config check`` calls it. It
    raises a :class:`~trackd.errors.TrackdError` (an :class:`OptionError` to name the option).
    ``provides`` lists the channels a sensor or actuator can take (``imu``, ``sonar``,
    ``tracks``, ``arm``); empty for the other kinds.

    A declared plugin's ``factory``, ``options`` and ``check`` are :class:`Deferred`: reading any
    of them imports the implementation, so listing a registry's names and channels imports
    nothing, and the config's choices import what they choose.
    """

    __slots__ = ("name", "description", "plugin", "provides", "_factory", "_options", "_check", "_loaded")

    def __init__(self, name: str, factory: T | Deferred, options: type | Deferred | None, description: str,
                 plugin: str, check: Callable[[Any, Any], None] | Deferred | None = None,
                 provides: tuple[str, ...] = ()) -> None:
        self.name = name
        self.description = description
        self.plugin = plugin
        self.provides = provides
        self._factory = factory
        self._options = options
        self._check = check
        self._loaded = False

    def load(self) -> None:
        """Import what the entry names and check that it is what a config can use."""
        if self._loaded:
            return
        factory, options, check = _resolved(self._factory), _resolved(self._options), _resolved(self._check)
        what = f"{self.name!r} (plugin {self.plugin!r})"
        if not callable(factory):
            raise TrackdError(f"{what}: its factory {_named(self._factory, factory)} is not callable; "
                              "declare a function factory(options, context)")
        if options is not None and not isinstance(options, type):
            raise TrackdError(f"{what}: its options {_named(self._options, options)} are not a dataclass")
        if check is not None and not callable(check):
            raise TrackdError(f"{what}: its check {_named(self._check, check)} is not callable")
        self._factory, self._options, self._check = factory, options, check
        self._loaded = True

    @property
    def factory(self) -> T:
        self.load()
        return self._factory  # type: ignore[return-value]

    @property
    def options(self) -> type | None:
        self.load()
        return self._options  # type: ignore[return-value]

    @property
    def check(self) -> Callable[[Any, Any], None] | None:
        self.load()
        return self._check  # type: ignore[return-value]

    @property
    def loaded(self) -> bool:
        """Whether its implementation has been imported (always, for a plugin without a declaration)."""
        return self._loaded or not any(isinstance(v, Deferred) for v in (self._factory, self._options, self._check))


def _named(raw: Any, value: Any) -> str:
    return f"{raw.reference} ({type(value).__name__})" if isinstance(raw, Deferred) else repr(value)


def plugin_error(exc: BaseException, what: str, name: str) -> TrackdError:
    """One line for what a plugin raised: what, the exception, and how to keep the plugin out."""
    text = str(exc).strip().splitlines()
    error = TrackdError(
        f"{what}: {type(exc).__name__}: {text[0] if text else ''}; fix it, or disable it with "
        f'[plugins] deny = ["{name}"] or TRACKD_PLUGINS_DENY={name}'
    )
    error.__cause__ = exc
    return error


class OptionError(InputError):
    """A problem with one of a plugin's options; ``trackd config check`` names it as the key."""

    def __init__(self, option: str, message: str) -> None:
        self.option = option
        super().__init__(message)


class Registry(Generic[T]):
    def __init__(self, kind: str, channels: tuple[str, ...] = ()) -> None:
        self.kind = kind
        #: For sensors and actuators: the channels an entry may provide (it must name one).
        self.channels = channels
        self._entries: dict[str, Entry[T]] = {}
        self._current_plugin = "?"

    def register(
        self,
        name: str,
        factory: T | Deferred,
        *,
        options: type | Deferred | None = None,
        description: str = "",
        check: Callable[[Any, Any], None] | Deferred | None = None,
        provides: tuple[str, ...] | list[str] = (),
    ) -> None:
        provides = tuple(provides)
        if self.channels:
            wrong = [c for c in provides if c not in self.channels]
            if not provides or wrong:
                raise TrackdError(
                    f"{self.kind} {name!r} (plugin {self._current_plugin!r}) must provide one or more of "
                    f"{', '.join(self.channels)}; got provides={provides!r}"
                )
        elif provides:
            raise TrackdError(f"{self.kind} {name!r} (plugin {self._current_plugin!r}): provides= is for sensors and actuators")
        if name in self._entries:
            other = self._entries[name].plugin
            raise TrackdError(
                f"{self.kind} {name!r} registered twice (by plugin {other!r} and {self._current_plugin!r}); "
                "disable one with [plugins] deny or TRACKD_PLUGINS_DENY"
            )
        self._entries[name] = Entry(name, factory, options, description, self._current_plugin, check, provides)

    __call__ = register

    def get(self, name: str) -> Entry[T]:
        try:
            return self._entries[name]
        except KeyError:
            raise UnknownNameError(self.kind, name, self._entries) from None

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[Entry[T]]:
        return iter(self._entries.values())

    def names(self) -> list[str]:
        return sorted(self._entries)


@dataclass(frozen=True, slots=True)
class Command:
    """A ``trackd`` or ``trackctl`` subcommand a plugin adds.

    ``add_arguments`` fills the subparser; ``run`` gets the parsed namespace and returns the exit
    status. Keep both cheap to import: do heavy imports inside ``run``.
    """

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
    program: str = "trackd"


class CommandRegistry:
    def __init__(self) -> None:
        self._commands: dict[tuple[str, str], Command] = {}

    def register(self, command: Command) -> None:
        key = (command.program, command.name)
        if key in self._commands:
            raise TrackdError(f"{command.program} subcommand {command.name!r} registered twice")
        self._commands[key] = command

    __call__ = register

    def for_program(self, program: str) -> list[Command]:
        return [c for (p, _), c in sorted(self._commands.items()) if p == program]


def known(registry: Registry[Any]) -> list[str]:
    return registry.names()
