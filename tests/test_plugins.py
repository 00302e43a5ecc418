import json
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pluggy
import pytest

from trackd import hookimpl
from trackd.errors import TrackdError, UnknownNameError
from trackd.model.actions import ArmPrimitive
from trackd.plugins import PluginFilter, PluginHost, get_host

ROOT = Path(__file__).resolve().parent.parent


def trackd_cmd(*args):
    return [str(Path(sys.executable).parent / "trackd"), *args]

BUILTINS = {"primitives", "idle", "serial", "sim", "delivery", "lstm", "expert", "msgpack-log", "ps4", "keyboard"}


def test_every_builtin_is_registered_through_the_entry_point_group(installed_host):
    loaded = {info.name: info for info in installed_host.describe()}
    assert BUILTINS <= set(loaded)
    for name in BUILTINS:
        assert loaded[name].distribution == "trackd"


def test_builtin_plugins_ship_under_their_own_import_name():
    import trackd_plugins

    assert trackd_plugins.__file__.endswith("plugins/__init__.py")


def test_deny_list_from_environment_keeps_a_plugin_out(monkeypatch):
    monkeypatch.setenv("TRACKD_PLUGINS_DENY", "idle, lstm")
    host = PluginHost()
    names = {i.name for i in host.describe()}
    assert "idle" not in names and "lstm" not in names and "primitives" in names
    with pytest.raises(UnknownNameError, match="unknown policy 'idle'"):
        host.policies().get("idle")


def test_allow_list_from_environment_admits_only_those(monkeypatch):
    monkeypatch.setenv("TRACKD_PLUGINS", "primitives,idle")
    assert {i.name for i in PluginHost().describe()} == {"primitives", "idle"}


def test_config_and_environment_allow_lists_intersect(monkeypatch):
    monkeypatch.setenv("TRACKD_PLUGINS", "primitives,idle")
    f = PluginFilter.from_sources(allow=["idle", "lstm"], deny=[])
    assert f.admits("idle") and not f.admits("lstm") and not f.admits("primitives")


def test_get_host_is_reused_for_the_same_filter():
    assert get_host() is get_host()


def test_registry_lists_known_names_on_an_unknown_one(plugin_host):
    with pytest.raises(UnknownNameError) as exc:
        plugin_host.policies().get("lsmt")
    assert str(exc.value) == "unknown policy 'lsmt'; known: idle"


def test_a_hookimpl_matching_no_spec_is_caught(plugin_host):
    class Typo:
        @hookimpl
        def trackd_register_policy(self, register):  # missing "s"
            pass

    with pytest.raises(pluggy.PluginValidationError):
        plugin_host.register(Typo(), "typo")


def test_a_hookimpl_with_a_wrong_argument_is_caught(plugin_host):
    class WrongArgs:
        @hookimpl
        def trackd_register_policies(self, registry):
            pass

    with pytest.raises(pluggy.PluginValidationError):
        plugin_host.register(WrongArgs(), "wrong")


def test_two_plugins_registering_one_name_is_an_error_naming_both(plugin_host, register_plugin):
    class Clash:
        @hookimpl
        def trackd_register_policies(self, register):
            register("idle", lambda o, c: None)

    register_plugin(Clash(), "clash")
    with pytest.raises(TrackdError, match=r"policy 'idle' registered twice \(by plugin 'clash' and 'idle'\)"):
        plugin_host.policies()


def test_register_plugin_fixture_cleans_up(plugin_host, register_plugin):
    class Extra:
        @hookimpl
        def trackd_register_policies(self, register):
            register("extra", lambda o, c: None)

    register_plugin(Extra(), "extra")
    assert "extra" in plugin_host.policies()
    plugin_host.unregister("extra")
    assert "extra" not in plugin_host.policies()


def test_primitives_come_builtin_first_then_by_plugin_name(plugin_host, register_plugin):
    def primitive_plugin(name):
        class P:
            @hookimpl
            def trackd_register_primitives(self, register):
                register(ArmPrimitive(name, (90,) * 6, 0.5, 1.0))

        return P()

    register_plugin(primitive_plugin("zz"), "b-plugin")
    register_plugin(primitive_plugin("aa"), "a-plugin")
    table = plugin_host.primitives()
    assert table.names == ["middle", "back", "recover-left", "recover-right", "deliver", "aa", "zz"]
    assert table.num_classes == 63


def test_a_primitive_that_is_not_an_arm_primitive_is_refused(plugin_host, register_plugin):
    class Bad:
        @hookimpl
        def trackd_register_primitives(self, register):
            register(("wave", 1, 2))

    register_plugin(Bad(), "bad")
    with pytest.raises(TrackdError, match="plugin 'bad' registered .* not an ArmPrimitive"):
        plugin_host.primitives()


def test_importing_trackd_and_listing_plugins_does_not_import_torch():
    code = textwrap.dedent(
        """
        import sys
        import trackd, trackd.cli, trackd.config, trackd.model.actions
        from trackd.plugins import PluginHost
        host = PluginHost()
        host.describe(); host.primitives(); host.policies(); host.transports(); host.commands("trackd")
        trackd.cli.build_parser()
        heavy = [m for m in ("torch", "matplotlib") if m in sys.modules]
        print(",".join(heavy))
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def _install_example_metadata(tmp_path):
    """Make the example distribution importable with its entry-point metadata, as pip would."""
    example = ROOT / "examples" / "trackd-wave"
    project = tomllib.loads((example / "pyproject.toml").read_text())["project"]
    dist_info = tmp_path / f"trackd_wave-{project['version']}.dist-info"
    dist_info.mkdir()
    (dist_info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: {project['version']}\n")
    eps = project["entry-points"]["trackd"]
    (dist_info / "entry_points.txt").write_text("[trackd]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()))
    return f"{tmp_path}:{example}"


def test_the_example_distribution_appears_once_installed(tmp_path):
    env_path = _install_example_metadata(tmp_path)
    import os

    env = {**os.environ, "PYTHONPATH": env_path}
    out = subprocess.run(trackd_cmd("plugins", "--json"), capture_output=True, text=True, env=env, check=True)
    listing = json.loads(out.stdout)
    wave = next(p for p in listing["plugins"] if p["name"] == "wave")
    assert wave["distribution"] == "trackd-wave" and wave["version"] == "1.0.0"
    assert wave["hooks"] == ["trackd_register_primitives"]
    assert listing["arm_primitives"][-1] == "wave"
    assert listing["action_classes"] == 54

    without = json.loads(subprocess.run(trackd_cmd("plugins", "--json"), capture_output=True, text=True, check=True).stdout)
    assert without["action_classes"] == 45


def test_a_plugin_that_fails_to_import_is_named(tmp_path):
    dist_info = tmp_path / "broken-1.0.dist-info"
    dist_info.mkdir()
    (dist_info / "METADATA").write_text("Metadata-Version: 2.1\nName: broken\nVersion: 1.0\n")
    (dist_info / "entry_points.txt").write_text("[trackd]\nbroken = trackd_broken_plugin\n")
    (tmp_path / "trackd_broken_plugin.py").write_text("raise RuntimeError('oops')\n")
    import os

    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    out = subprocess.run(trackd_cmd("plugins"), capture_output=True, text=True, env=env)
    assert out.returncode == 1
    assert out.stderr.strip() == (
        "trackd: error: plugin 'broken' (distribution broken 1.0, trackd_broken_plugin) failed to import: "
        'RuntimeError: oops; fix it, or disable it with [plugins] deny = ["broken"] or TRACKD_PLUGINS_DENY=broken'
    )
    env["TRACKD_PLUGINS_DENY"] = "broken"
    assert subprocess.run(trackd_cmd("plugins"), capture_output=True, env=env).returncode == 0


def test_a_plugin_command_joins_the_cli(plugin_host, register_plugin):
    from trackd.registry import Command

    calls = []

    class Hello:
        @hookimpl
        def trackd_register_commands(self, register):
            def add_arguments(parser):
                parser.add_argument("--name", default="world")

            register(Command("hello", "say hello", add_arguments, lambda args: calls.append(args.name) or 0))
            register(Command("ping", "ping the daemon", lambda p: None, lambda a: 0, program="trackctl"))

    register_plugin(Hello(), "hello")
    (hello,) = plugin_host.commands("trackd")
    assert hello.name == "hello"
    assert [c.name for c in plugin_host.commands("trackctl")] == ["ping"]
    import argparse

    parser = argparse.ArgumentParser()
    hello.add_arguments(parser)
    assert hello.run(parser.parse_args(["--name", "robot"])) == 0 and calls == ["robot"]


def test_sinks_teleops_missions_and_transports_register_by_name(plugin_host, register_plugin):
    class Everything:
        @hookimpl
        def trackd_register_sinks(self, register):
            register("null", lambda o, c: "sink", description="drops records")

        @hookimpl
        def trackd_register_teleops(self, register):
            register("nobody", lambda o, c: "teleop")

        @hookimpl
        def trackd_register_missions(self, register):
            register("wander", lambda o, c: "mission")

        @hookimpl
        def trackd_register_transports(self, register):
            register("loopback", lambda o, c: "link")

    register_plugin(Everything(), "everything")
    assert plugin_host.sinks().get("null").factory(None, None) == "sink"
    assert plugin_host.sinks().get("null").description == "drops records"
    assert plugin_host.sinks().get("null").plugin == "everything"
    assert plugin_host.teleops().names() == ["nobody"]
    assert plugin_host.missions().names() == ["wander"]
    assert plugin_host.transports().names() == ["loopback"]
    with pytest.raises(UnknownNameError, match="unknown teleop source 'ps5'; known: nobody"):
        plugin_host.teleops().get("ps5")


def test_sensors_and_actuators_register_by_name_with_the_channels_they_provide(plugin_host, register_plugin):
    class Devices:
        @hookimpl
        def trackd_register_sensors(self, register):
            register("bno", lambda o, c: "imu", provides=("imu",), description="an IMU")

        @hookimpl
        def trackd_register_actuators(self, register):
            register("esc", lambda o, c: "tracks", provides=["tracks"])
            register("servo-arm", lambda o, c: "arm", provides=("arm",))

    register_plugin(Devices(), "devices")
    assert plugin_host.sensors().get("bno").provides == ("imu",)
    assert plugin_host.sensors().get("bno").factory(None, None) == "imu"
    assert plugin_host.actuators().names() == ["esc", "servo-arm"]
    assert plugin_host.actuators().get("esc").provides == ("tracks",)
    with pytest.raises(UnknownNameError, match="unknown sensor 'mpu'; known: bno"):
        plugin_host.sensors().get("mpu")


@pytest.mark.parametrize("provides", [(), ("gps",), ("tracks",)])
def test_a_sensor_must_provide_a_sensor_channel(plugin_host, register_plugin, provides):
    class Odd:
        @hookimpl
        def trackd_register_sensors(self, register):
            register("odd", lambda o, c: None, provides=provides)

    register_plugin(Odd(), "odd")
    with pytest.raises(TrackdError, match=r"sensor 'odd' \(plugin 'odd'\) must provide one or more of imu, sonar"):
        plugin_host.sensors()


def test_the_i2c_imu_is_a_builtin_declared_in_the_entry_point_group_with_its_extra():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["entry-points"]["trackd"]["i2c-imu"] == "trackd_plugins.declarations:i2c_imu"
    assert any(req.startswith("smbus2") for req in project["optional-dependencies"]["i2c"])
    assert not any("smbus2" in req for req in project["dependencies"])
