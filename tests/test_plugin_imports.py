"""A plugin's code is imported when a config picks it: the robot's commands and daemon import
what the robot runs, never an unchosen plugin and never the simulator. Each probe runs in a
fresh interpreter, which then reports ``sys.modules``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

import trackd_plugins.declarations as declarations
from trackd.plugin_declaration import DeclarationError, Implementation, PluginDeclaration
from trackd.plugins import PluginFilter, PluginHost

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / "etc" / "trackd.toml"
#: What etc/trackd.toml picks: serial link, delivery mission, idle policies, ps4 pad, msgpack log.
ROBOT_CHOICES = {("transport", "serial"), ("mission", "delivery"), ("policy", "idle"), ("teleop", "ps4"), ("sink", "msgpack")}


def _declared() -> list[Implementation]:
    return [impl for value in vars(declarations).values() if isinstance(value, PluginDeclaration)
            for impl in value.implementations]


def _unchosen_modules(chosen: set[tuple[str, str]]) -> set[str]:
    wanted = {m for impl in _declared() if (impl.kind, impl.name) in chosen for m in impl.modules}
    return {m for impl in _declared() for m in impl.modules} - wanted


def _modules_after(code: str, env: dict[str, str] | None = None) -> list[str]:
    probe = textwrap.dedent(code) + "\nimport json, sys\nprint('MODULES=' + json.dumps(sorted(sys.modules)))\n"
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120,
                          env={**os.environ, **(env or {})}, cwd=ROOT)
    line = [ln for ln in done.stdout.splitlines() if ln.startswith("MODULES=")]
    assert line, done.stderr[-2000:]
    return json.loads(line[-1].removeprefix("MODULES="))


def _simulator(modules: list[str]) -> list[str]:
    return [m for m in modules if m == "trackd.sim" or m.startswith("trackd.sim.") or m == "trackd_plugins.sim_link"]


def _cli(main: str, argv: list[str]) -> str:
    return f"""
        import contextlib, io
        from {main} import main
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            try:
                main({argv!r})
            except SystemExit:
                pass
        """


def test_trackd_run_help_imports_no_plugin_and_no_simulator():
    modules = _modules_after(_cli("trackd.cli", ["run", "--help"]))
    assert _simulator(modules) == []
    assert [m for m in modules if m.startswith("trackd_plugins.")] == ["trackd_plugins.declarations"]


def test_trackd_run_help_on_the_robots_config_imports_no_plugin_and_no_simulator():
    modules = _modules_after(_cli("trackd.cli", ["run", "--help", "--config", str(ROBOT)]))
    assert _simulator(modules) == []
    assert [m for m in modules if m.startswith("trackd_plugins.")] == ["trackd_plugins.declarations"]


def test_trackctl_status_imports_no_plugin_and_no_simulator(tmp_path):
    # No daemon listens there: the command fails as an operator's first try does (exit 3).
    modules = _modules_after(_cli("trackd.cli.trackctl", ["--config", str(ROBOT), "--socket", str(tmp_path / "ctl.sock"), "status"]))
    assert _simulator(modules) == []
    assert [m for m in modules if m.startswith("trackd_plugins.")] == ["trackd_plugins.declarations"]


DAEMON = """
    import asyncio, sys, tomllib
    from pathlib import Path
    tmp = Path({tmp!r})
    data = tomllib.loads(Path({robot!r}).read_text())
    data["daemon"].update(runtime_dir=str(tmp / "run"), state_dir=str(tmp / "state"))
    data["link"]["options"]["device"] = str(tmp / "rfcomm0")  # absent: the link waits for it
    data["control"].update(socket=str(tmp / "run" / "ctl.sock"), group="")
    from trackd.config import parse_config
    from trackd.plugins import get_host
    from trackd.runtime.daemon import Daemon
    config = parse_config(data, {robot!r}, get_host())
    asyncio.run(Daemon(config, duration_s=0.5, install_signals=False).run())
    """

DENIED = """
    from trackd.config import load_config
    from trackd.errors import TrackdError
    from trackd.plugins import get_host
    try:
        load_config({robot!r}, get_host())
    except TrackdError as exc:
        print("REFUSED", exc)
    """


def test_the_daemons_start_on_the_robots_config_imports_what_it_runs_and_nothing_else(tmp_path):
    modules = _modules_after(DAEMON.format(tmp=str(tmp_path), robot=str(ROBOT)))
    assert _simulator(modules) == []
    assert {"trackd_plugins.serial_link", "trackd_plugins.ps4", "trackd_plugins.delivery"} <= set(modules)
    unchosen = _unchosen_modules(ROBOT_CHOICES)
    assert sorted(unchosen & set(modules)) == []
    assert "trackd_plugins.web" in unchosen and "trackd.sim.demonstrator" in unchosen  # the probe sees them


def test_a_plugin_the_environment_denies_is_never_imported_by_the_daemons_config():
    # ps4 denied: the config's teleop source is unknown, and the config is refused before a start.
    modules = _modules_after(DENIED.format(robot=str(ROBOT)), env={"TRACKD_PLUGINS_DENY": "ps4"})
    assert "trackd_plugins.ps4" not in modules and "trackd_plugins.serial_link" in modules


def test_the_listing_describes_every_builtin_without_importing_one():
    code = """
        from trackd.plugins import PluginHost, PluginFilter
        host = PluginHost(plugin_filter=PluginFilter())
        for kind in ("transports", "sensors", "actuators", "policies", "missions", "teleops", "sinks"):
            registry = getattr(host, kind)()
            assert all(entry.description for entry in registry), kind
            assert not any(entry.loaded for entry in registry), kind
        host.describe(); host.primitives()
        """
    modules = _modules_after(code, env={"TRACKD_PLUGINS": "", "TRACKD_PLUGINS_DENY": ""})
    assert _simulator(modules) == []
    assert [m for m in modules if m.startswith("trackd_plugins.")] == ["trackd_plugins.declarations"]


def test_every_builtin_entry_point_names_a_declaration():
    table = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["trackd"]
    for name, value in table.items():
        module, _, attribute = value.partition(":")
        assert module == "trackd_plugins.declarations", f"{name} = {value!r}"
        assert isinstance(getattr(declarations, attribute), PluginDeclaration), name


def _entries(host: PluginHost) -> dict[tuple[str, str], tuple]:
    out = {}
    for kind in ("transports", "sensors", "actuators", "policies", "missions", "teleops", "sinks"):
        for entry in getattr(host, kind)():
            out[(kind, entry.name)] = (entry.factory, entry.options, entry.check, entry.provides, entry.description)
    return out


@pytest.mark.parametrize("name", sorted(n for n, v in vars(declarations).items() if isinstance(v, PluginDeclaration)))
def test_each_declaration_registers_what_its_modules_hook_functions_register(name):
    # Registering a plugin's module in code (as tests and trackd.testing do) gives what its
    # declaration gives: one truth for names, options, checks, channels and descriptions.
    import importlib

    declaration = getattr(declarations, name)
    declared = PluginHost(entrypoints=False, plugin_filter=PluginFilter())
    declared.register(declaration, name)
    in_code = PluginHost(entrypoints=False, plugin_filter=PluginFilter())
    modules = sorted({impl.factory.partition(":")[0] for impl in declaration.implementations})
    for i, module in enumerate(modules):
        in_code.register(importlib.import_module(module), f"{name}-{i}")
    if declaration.primitives:
        in_code.register(importlib.import_module("trackd_plugins.primitives"), name)
        assert declared.primitives().names == in_code.primitives().names
    assert _entries(declared) == _entries(in_code)


def test_a_chosen_implementation_that_fails_to_import_is_one_line_naming_the_plugin(tmp_path, monkeypatch):
    (tmp_path / "broken_impl.py").write_text("raise RuntimeError('no device library')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    host = PluginHost(entrypoints=False, plugin_filter=PluginFilter())
    host.register(PluginDeclaration(Implementation("policy", "broken", "broken_impl:make")), "broken")
    entry = host.policies().get("broken")  # listed without importing it
    assert not entry.loaded
    with pytest.raises(Exception) as caught:
        entry.factory
    message = str(caught.value)
    assert message.startswith("plugin 'broken' (registered in code, broken_impl:make) failed to import: "
                              "RuntimeError: no device library")
    assert 'TRACKD_PLUGINS_DENY=broken' in message and "\n" not in message


def test_a_reference_to_something_not_callable_is_one_line(tmp_path, monkeypatch):
    (tmp_path / "odd_impl.py").write_text("make = 42\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    host = PluginHost(entrypoints=False, plugin_filter=PluginFilter())
    host.register(PluginDeclaration(Implementation("policy", "odd", "odd_impl:make")), "odd")
    with pytest.raises(Exception, match=r"'odd' \(plugin 'odd'\): its factory odd_impl:make \(int\) is not callable"):
        host.policies().get("odd").options


@pytest.mark.parametrize("make, message", [
    (lambda: Implementation("gadget", "x", "m:f"), "kind must be one of"),
    (lambda: Implementation("policy", "x", "no_colon"), "factory must be 'module:attribute'"),
    (lambda: Implementation("policy", "x", "m:f", options="m"), "options must be 'module:attribute'"),
    (lambda: PluginDeclaration("m:f"), "takes Implementation"),
    (lambda: PluginDeclaration(primitives="m"), "primitives must be 'module:attribute'"),
])
def test_a_malformed_declaration_is_refused_where_it_is_written(make, message):
    with pytest.raises(DeclarationError, match=message):
        make()


def test_the_listing_says_what_each_declared_plugin_offers(installed_host):
    infos = {info.name: info for info in installed_host.describe()}
    assert infos["delivery"].implementations == ("mission delivery", "mission mobility-only")
    assert infos["i2c-imu"].implementations == ("sensor i2c-imu",)
    assert infos["primitives"].implementations == ()  # primitives only: no kind to pick


def test_a_declarations_hooks_module_adds_its_commands(tmp_path, monkeypatch):
    (tmp_path / "battery_hooks.py").write_text(
        "from trackd import hookimpl\nfrom trackd.registry import Command\n\n@hookimpl\n"
        "def trackd_register_commands(register):\n"
        "    register(Command('battery', 'print the battery voltage', lambda p: None, lambda a: 0, program='trackctl'))\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    host = PluginHost(entrypoints=False, plugin_filter=PluginFilter())
    host.register(PluginDeclaration(hooks="battery_hooks"), "battery")
    assert [c.name for c in host.commands("trackctl")] == ["battery"]
    assert host.describe()[0].hooks == ("trackd_register_commands",)


def test_a_hooks_module_that_repeats_the_declaration_is_refused(tmp_path, monkeypatch):
    (tmp_path / "twice_hooks.py").write_text(
        "from trackd import hookimpl\n\n@hookimpl\ndef trackd_register_policies(register):\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    host = PluginHost(entrypoints=False, plugin_filter=PluginFilter())
    declaration = PluginDeclaration(Implementation("policy", "p", "twice_hooks:make"), hooks="twice_hooks")
    with pytest.raises(Exception, match="twice_hooks.trackd_register_policies repeats what its declaration registers"):
        host.register(declaration, "twice")


def test_a_declared_command_is_refused_where_it_is_written_when_it_cannot_be_right():
    from trackd.plugin_declaration import CommandDeclaration, DeclarationError, PluginDeclaration

    ok = CommandDeclaration("battery", "print it", "m:add", "m:run", program="trackctl")
    assert PluginDeclaration(commands=(ok,)).commands == (ok,)
    for bad, message in ((lambda: CommandDeclaration("--x", "h", "m:a", "m:r"), "name must be a word"),
                         (lambda: CommandDeclaration("x", "h", "m:a", "m:r", program="make"), "program must be"),
                         (lambda: CommandDeclaration("x", "h", "nocolon", "m:r"), "add_arguments must be 'module:attribute'"),
                         (lambda: PluginDeclaration(commands=("x",)), "CommandDeclaration")):
        with pytest.raises(DeclarationError, match=message):
            bad()


def test_a_declared_command_imports_its_module_only_when_it_runs(monkeypatch):
    import argparse

    from trackd.cli import add_plugin_commands
    from trackd.plugin_declaration import CommandDeclaration, PluginDeclaration
    from trackd.plugins import declared_plugin

    imported = []

    class Module:
        @staticmethod
        def add(parser):
            imported.append("add")
            parser.add_argument("--volts", action="store_true")

        @staticmethod
        def run(args):
            imported.append("run")
            return 7

    monkeypatch.setitem(sys.modules, "battery_mod", Module)
    plugin = declared_plugin(PluginDeclaration(commands=(CommandDeclaration("battery", "h", "battery_mod:add",
                                                                            "battery_mod:run"),)), "battery", "test")
    commands = []
    plugin.trackd_register_commands(commands.append)
    for argv, expanded in ((["run", "--help"], False), (["battery", "--volts"], True), (["completion", "bash"], True)):
        imported.clear()
        parser = argparse.ArgumentParser()
        add_plugin_commands(parser.add_subparsers(dest="command"), commands, argv)
        assert imported == (["add"] if expanded else []), argv
    args = parser.parse_args(["battery", "--volts"])
    assert args.volts and args._run(args) == 7 and imported[-1] == "run"
