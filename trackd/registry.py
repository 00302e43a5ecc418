"""Registries that plugins fill through the ``trackd_register_*`` hooks.

Config picks an implementation by name; an unknown name is an error that lists the known ones.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from trackd.errors import InputError, TrackdError, UnknownNameError

T = TypeVar("T")

#: The four channels a robot has; each comes from the MCU link unless ``[channels]`` names a
#: sensor or actuator plugin for it.
SENSOR_CHANNELS = ("imu", "sonar")
ACTUATOR_CHANNELS = ("tracks", "arm")
#: The ``[channels]`` value that keeps a channel on the MCU link.
LINK_CHANNEL = "link"


@dataclass(frozen=True, slots=True)
class Entry(Generic[T]):
    """One registered implementation.

    ``options`` is the dataclass its config table is validated against (None: takes none).
    ``check(options, context)``, when given, checks what the factory will need (a model file
    loads, a device exists) without starting anything: ``trackd config check`` calls it. It
    raises a :class:`~trackd.errors.TrackdError` (an :class:`OptionError` to name the option).
    ``provides`` lists the channels a sensor or actuator can take (``imu``, ``sonar``,
    ``tracks``, ``arm``); empty for the other kinds.
    """

    name: str
    factory: T
    options: type | None
    description: str
    plugin: str
    check: Callable[[Any, Any], None] | None = None
    provides: tuple[str, ...] = ()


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
        factory: T,
        *,
        options: type | None = None,
        description: str = "",
        check: Callable[[Any, Any], None] | None = None,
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
