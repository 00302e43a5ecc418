"""The plugin API: everything a plugin author imports, from one module (docs/plugins.md).

::

    from trackd.api import Implementation, PluginDeclaration          # a declaration module
    from trackd.api import PluginContext, Sensor, ImuSample, hookimpl  # an implementation
    from trackd.api import run_on_course                               # a plugin's test

Each name is imported from its home module when first asked for (PEP 562), so a declaration
module that takes ``PluginDeclaration`` from here loads nothing else, and the daemon's start stays
as light as the plugins it chose. The home modules (``trackd.interfaces``, ``trackd.model.records``, ...)
are the implementation; what is listed here is the contract this project keeps stable.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

#: name -> the module it lives in
_HOMES: dict[str, str] = {
    # hooks and declarations
    "hookimpl": "trackd",
    "PluginDeclaration": "trackd.plugin_declaration",
    "Implementation": "trackd.plugin_declaration",
    "CommandDeclaration": "trackd.plugin_declaration",
    "DeclarationError": "trackd.plugin_declaration",
    # what the host hands a plugin, and the contracts of each kind
    "PluginContext": "trackd.interfaces",
    "LinkState": "trackd.interfaces",
    "Link": "trackd.interfaces",
    "SampleSink": "trackd.interfaces",
    "CourseOutcome": "trackd.interfaces",
    "Sensor": "trackd.interfaces",
    "Tracks": "trackd.interfaces",
    "Arm": "trackd.interfaces",
    "Policy": "trackd.interfaces",
    "MissionStep": "trackd.interfaces",
    "MissionController": "trackd.interfaces",
    "TeleopCommand": "trackd.interfaces",
    "TeleopSource": "trackd.interfaces",
    "FrameSink": "trackd.interfaces",
    # the data a plugin reads and writes
    "ImuSample": "trackd.model.records",
    "SonarSample": "trackd.model.records",
    "Tick": "trackd.model.records",
    "Event": "trackd.model.records",
    "Record": "trackd.model.records",
    "MODES": "trackd.model.records",
    "OBSERVATION_FEATURES": "trackd.model.records",
    # the motion primitives
    "Action": "trackd.model.actions",
    "ArmPrimitive": "trackd.model.actions",
    "PrimitiveTable": "trackd.model.actions",
    "action_id": "trackd.model.actions",
    "mix": "trackd.model.actions",
    "IDLE_ID": "trackd.model.actions",
    "MOVE_BACK": "trackd.model.actions",
    "MOVE_STOP": "trackd.model.actions",
    "MOVE_FORWARD": "trackd.model.actions",
    "STEER_LEFT": "trackd.model.actions",
    "STEER_NONE": "trackd.model.actions",
    "STEER_RIGHT": "trackd.model.actions",
    # options and errors
    "setting": "trackd.config.settings",
    "TrackdError": "trackd.errors",
    "OptionError": "trackd.registry",
    "Command": "trackd.registry",
    # testing a plugin
    "run_on_course": "trackd.testing",
    "bare_host": "trackd.testing",
}

__all__ = sorted(_HOMES)


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'trackd.api' has no attribute {name!r}; the plugin API is: {', '.join(__all__)}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value  # the next lookup is a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


if TYPE_CHECKING:  # for type checkers and editors: the same names, imported eagerly
    from trackd import hookimpl
    from trackd.config.settings import setting
    from trackd.errors import TrackdError
    from trackd.interfaces import (
        Arm,
        CourseOutcome,
        FrameSink,
        Link,
        LinkState,
        MissionController,
        MissionStep,
        PluginContext,
        Policy,
        SampleSink,
        Sensor,
        TeleopCommand,
        TeleopSource,
        Tracks,
    )
    from trackd.model.actions import (
        IDLE_ID,
        MOVE_BACK,
        MOVE_FORWARD,
        MOVE_STOP,
        STEER_LEFT,
        STEER_NONE,
        STEER_RIGHT,
        Action,
        ArmPrimitive,
        PrimitiveTable,
        action_id,
        mix,
    )
    from trackd.model.records import MODES, OBSERVATION_FEATURES, Event, ImuSample, Record, SonarSample, Tick
    from trackd.plugin_declaration import CommandDeclaration, DeclarationError, Implementation, PluginDeclaration
    from trackd.registry import Command, OptionError
    from trackd.testing import bare_host, run_on_course
