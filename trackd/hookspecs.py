"""Every trackd hook, in one module.

Registration hooks receive a ``register`` callable and add named factories to a registry; config
then picks implementations by name. A factory is called as ``factory(options, context)`` with
the plugin's validated options dataclass (or None) and a :class:`trackd.interfaces.PluginContext`.
See docs/plugins.md for a worked example of each.

A plugin installed through an entry point is a :class:`trackd.plugin_declaration.PluginDeclaration`:
the host implements these hooks for it (``trackd.plugins.declared_plugin``), registering
references that import the plugin's code only when a config picks it. A plugin registered in code,
or one written before declarations, implements them itself with ``@trackd.hookimpl``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

from trackd import PROJECT_NAME

if TYPE_CHECKING:
    from collections.abc import Callable

    from trackd.model.actions import ArmPrimitive
    from trackd.registry import Command

hookspec = pluggy.HookspecMarker(PROJECT_NAME)

# ---------------------------------------------------------------------------------------------
# Devices


@hookspec
def trackd_register_transports(register: Callable[..., None]) -> None:
    """Register MCU links (the IMU, sonar, tracks and arm behind one transport; each channel
    may be taken from a sensor or actuator plugin instead, see ``[channels]``).

    :param register: ``register(name, factory, *, options=None, description="", check=None)``; the factory
        returns a :class:`trackd.interfaces.Link`. Config: ``[link] transport = "name"``.
    """


@hookspec
def trackd_register_sensors(register: Callable[..., None]) -> None:
    """Register sensors that provide a channel the MCU link would otherwise provide.

    :param register: ``register(name, factory, *, provides=("imu",), options=None,
        description="", check=None)``; ``provides`` names the channels (``imu``, ``sonar``) it can feed and
        the factory returns a :class:`trackd.interfaces.Sensor`. Config: ``[channels] imu = "name"``,
        options in ``[channels.options.imu]``.
    """


@hookspec
def trackd_register_actuators(register: Callable[..., None]) -> None:
    """Register actuators that drive a channel the MCU link would otherwise drive.

    :param register: ``register(name, factory, *, provides=("tracks",), options=None,
        description="", check=None)``; the factory returns a :class:`trackd.interfaces.Tracks` (for
        ``tracks``) or a :class:`trackd.interfaces.Arm` (for ``arm``). Config:
        ``[channels] tracks = "name"``, options in ``[channels.options.tracks]``.
    """


# ---------------------------------------------------------------------------------------------
# Decisions


@hookspec
def trackd_register_policies(register: Callable[..., None]) -> None:
    """Register policies mapping observations to action IDs.

    :param register: ``register(name, factory, *, options=None, description="", check=None)``; the factory
        returns a :class:`trackd.interfaces.Policy`. Config: ``[policies.<mode>] plugin = "name"``.
    """


@hookspec
def trackd_register_missions(register: Callable[..., None]) -> None:
    """Register mission controllers (the state machine that picks the mode each tick).

    :param register: ``register(name, factory, *, options=None, description="", check=None)``; the factory
        returns a :class:`trackd.interfaces.MissionController`. Config: ``[mission] controller``.
    """


@hookspec
def trackd_register_teleops(register: Callable[..., None]) -> None:
    """Register operator input sources (gamepad, keyboard, scripted expert).

    :param register: ``register(name, factory, *, options=None, description="", check=None)``; the factory
        returns a :class:`trackd.interfaces.TeleopSource`. Config: ``[teleop] source``.
    """


@hookspec
def trackd_register_primitives(register: Callable[[ArmPrimitive], None]) -> None:
    """Add arm motion primitives to the action table.

    Each primitive appends one ``u_a`` value and 9 action classes. The built-in five come first;
    other plugins' primitives follow in plugin-name order, so the table is the same on every run.

    :param register: ``register(primitive)`` with a :class:`trackd.model.actions.ArmPrimitive`.
    """


# ---------------------------------------------------------------------------------------------
# Output and commands


@hookspec
def trackd_register_sinks(register: Callable[..., None]) -> None:
    """Register frame sinks that receive every record of a run (logs, live status, ...).

    :param register: ``register(name, factory, *, options=None, description="", check=None)``; the factory
        returns a :class:`trackd.interfaces.FrameSink`. Config: ``[log] sinks = ["name", ...]``.
    """


@hookspec
def trackd_register_commands(register: Callable[[Command], None]) -> None:
    """Add subcommands to ``trackd`` or ``trackctl``.

    :param register: ``register(Command(name, help, add_arguments, run, program="trackd"))``.
    """
