from dataclasses import dataclass
from pathlib import Path

import pytest

from trackd import hookimpl
from trackd.config import check_plugins, load_config, parse_config
from trackd.config.settings import parse_options, setting
from trackd.errors import ConfigErrors, InputError


def write(tmp_path, text, name="t.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def messages(exc_info):
    return [str(e) for e in exc_info.value.errors]


def test_defaults_are_valid():
    config = parse_config({})
    assert config.imu.rate_hz == 30.0
    assert config.tick.rate_hz == 10.0
    assert config.imu.cutoff_hz < config.imu.rate_hz / 2


def test_shipped_configs_load(installed_host):
    for path in ("etc/trackd.toml", "etc/trackd-sim.toml"):
        config = load_config(path)
        check_plugins(config, installed_host)
        assert config.source == path


def test_robot_config_uses_the_bluetooth_serial_device():
    config = load_config("etc/trackd.toml")
    assert config.link.transport == "serial"
    # the udev rule's name for the bound /dev/rfcomm0 (systemd/90-trackd.rules, docs/robot-setup.md)
    assert config.link.options.get("device") == "/dev/trackd-mcu"


def test_unknown_key_names_file_and_key_path(tmp_path):
    path = write(tmp_path, "[imu]\nrate_hz = 30\nsmoothing = 2\n")
    with pytest.raises(ConfigErrors) as exc:
        load_config(path)
    (line,) = messages(exc)
    assert line.startswith(f"{path}: imu.smoothing: unknown key; expected one of: ")
    assert "cutoff_hz" in line


def test_wrong_type(tmp_path):
    path = write(tmp_path, '[sonar]\nrate_hz = "fast"\n')
    with pytest.raises(ConfigErrors) as exc:
        load_config(path)
    assert messages(exc) == [f"{path}: sonar.rate_hz: expected a number, got string 'fast'"]


def test_bool_is_not_a_number(tmp_path):
    with pytest.raises(ConfigErrors, match="tick.rate_hz: expected a number, got boolean True"):
        load_config(write(tmp_path, "[tick]\nrate_hz = true\n"))


def test_out_of_range(tmp_path):
    with pytest.raises(ConfigErrors, match=r"watchdog.stale_periods: expected a value > 0, got -1.0"):
        load_config(write(tmp_path, "[watchdog]\nstale_periods = -1\n"))


def test_choices(tmp_path):
    with pytest.raises(ConfigErrors, match="daemon.log_level: expected one of 'debug', 'info'"):
        load_config(write(tmp_path, '[daemon]\nlog_level = "loud"\n'))


@pytest.mark.parametrize(("rate", "cutoff"), [(30, 15), (30, 20), (20, 10)])
def test_cutoff_at_or_above_nyquist_is_refused(tmp_path, rate, cutoff):
    path = write(tmp_path, f"[imu]\nrate_hz = {rate}\ncutoff_hz = {cutoff}\n")
    with pytest.raises(ConfigErrors, match="imu.cutoff_hz: must be below half the sampling rate"):
        load_config(path)


def test_every_problem_is_reported_at_once(tmp_path):
    path = write(tmp_path, '[imu]\nbogus = 1\n[sonar]\nrate_hz = "x"\n[tick]\nrate_hz = 0\n')
    with pytest.raises(ConfigErrors) as exc:
        load_config(path)
    keys = [e.key for e in exc.value.errors]
    assert keys == ["imu.bogus", "sonar.rate_hz", "tick.rate_hz"]


def test_unknown_policy_mode(tmp_path):
    with pytest.raises(ConfigErrors, match="policies.dancing: unknown mode"):
        load_config(write(tmp_path, '[policies.dancing]\nplugin = "idle"\n'))


def test_syntax_error_is_one_line_with_position(tmp_path):
    path = write(tmp_path, "[imu\nrate_hz = 3\n")
    with pytest.raises(InputError) as exc:
        load_config(path)
    text = str(exc.value)
    assert "\n" not in text and text.startswith(f"{path}: invalid TOML:") and "line 1" in text


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such config file"):
        load_config(tmp_path / "nope.toml")


def test_non_utf8_file_names_the_byte(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'[daemon]\nlog_level = "caf\xe9"\n')
    with pytest.raises(InputError, match="not UTF-8 at byte 25"):
        load_config(path)


def test_unknown_plugin_name_lists_the_known_ones(tmp_path, plugin_host):
    path = write(tmp_path, '[policies.mobility]\nplugin = "lsmt"\n[link]\ntransport = "carrier-pigeon"\n')
    config = load_config(path)
    with pytest.raises(ConfigErrors) as exc:
        check_plugins(config, plugin_host)
    lines = messages(exc)
    assert f"{path}: link.transport: unknown transport 'carrier-pigeon'; known: none registered" in lines
    assert f"{path}: policies.mobility.plugin: unknown policy 'lsmt'; known: idle" in lines


@dataclass
class DeviceOptions:
    device: str = "/dev/ttyUSB0"
    baud: int = setting(115200, ge=1200)


class FakeTransport:
    @hookimpl
    def trackd_register_transports(self, register):
        register("fake", lambda options, ctx: None, options=DeviceOptions)

    @hookimpl
    def trackd_register_missions(self, register):
        register("fake", lambda options, ctx: None)


MINIMAL = '[mission]\ncontroller = "fake"\n[log]\nsinks = []\n'


def test_plugin_options_are_validated_with_the_plugins_dataclass(tmp_path, plugin_host, register_plugin):
    register_plugin(FakeTransport())
    good = load_config(write(tmp_path, MINIMAL + '[link]\ntransport = "fake"\n[link.options]\nbaud = 9600\n'))
    parsed = check_plugins(good, plugin_host)
    assert parsed["link.transport"] == DeviceOptions(baud=9600)
    bad = load_config(write(tmp_path, MINIMAL + '[link]\ntransport = "fake"\n[link.options]\nbaud = 12\nparity = "odd"\n', "b.toml"))
    with pytest.raises(ConfigErrors) as exc:
        check_plugins(bad, plugin_host)
    assert [e.key for e in exc.value.errors] == ["link.options.parity", "link.options.baud"]


def test_options_for_a_plugin_that_takes_none():
    with pytest.raises(ConfigErrors, match="takes no options"):
        parse_options(None, {"x": 1}, "policies.mobility.options")


def test_to_dict_round_trips():
    config = load_config("etc/trackd-sim.toml")
    again = parse_config(config.to_dict(), "again")
    assert again.to_dict() == config.to_dict()


def test_paths_in_a_config_are_relative_to_its_folder(tmp_path):
    config = load_config(write(tmp_path, "[log]\nsinks = []\n"))
    assert config.resolve_path("models/m.npz") == tmp_path.resolve() / "models" / "m.npz"
    assert config.resolve_path("/abs/m.npz") == Path("/abs/m.npz")
    assert parse_config({}).resolve_path("m.npz") == Path("m.npz")  # built in code: as given


class I2cDevices:
    @hookimpl
    def trackd_register_sensors(self, register):
        register("bus-imu", lambda options, ctx: None, provides=("imu",), options=DeviceOptions)

    @hookimpl
    def trackd_register_actuators(self, register):
        register("esc", lambda options, ctx: None, provides=("tracks",))


def test_channels_default_to_the_link():
    config = parse_config({})
    assert (config.channels.imu, config.channels.sonar, config.channels.tracks, config.channels.arm) == ("link",) * 4
    assert config.channels.chosen() == {}


def test_a_channel_names_a_plugin_that_provides_it_and_its_options_are_checked(tmp_path, plugin_host, register_plugin):
    register_plugin(I2cDevices())
    register_plugin(FakeTransport())
    base = MINIMAL + '[link]\ntransport = "fake"\n'
    good = load_config(write(tmp_path, base + '[channels]\nimu = "bus-imu"\ntracks = "esc"\n[channels.options.imu]\nbaud = 9600\n'))
    parsed = check_plugins(good, plugin_host)
    assert parsed["channels.imu"] == DeviceOptions(baud=9600) and parsed["channels.tracks"] is None
    bad = load_config(write(tmp_path, base + (
        '[channels]\nimu = "bno"\nsonar = "bus-imu"\narm = "esc"\ntracks = "esc"\n[channels.options.tracks]\nx = 1\n'
    ), "b.toml"))
    with pytest.raises(ConfigErrors) as exc:
        check_plugins(bad, plugin_host)
    lines = messages(exc)
    assert any(line.endswith("channels.imu: unknown imu sensor 'bno'; known: bus-imu, link") for line in lines)
    assert any(line.endswith("channels.sonar: sensor 'bus-imu' provides imu, not sonar; known for sonar: link") for line in lines)
    assert any(line.endswith("channels.arm: actuator 'esc' provides tracks, not arm; known for arm: link") for line in lines)
    assert any("channels.options.tracks" in line and "takes no options" in line for line in lines)
    assert len(lines) == 4


def test_channel_options_for_a_link_channel_or_an_unknown_channel_are_refused(tmp_path):
    path = write(tmp_path, '[channels.options.imu]\nbus = 1\n[channels.options.gps]\nbus = 2\n')
    with pytest.raises(ConfigErrors) as exc:
        load_config(path)
    lines = messages(exc)
    assert f"{path}: channels.options.imu: options for a channel the link provides; set [channels] imu to a plugin, or put the link's options in [link.options]" in lines
    assert f"{path}: channels.options.gps: unknown channel; expected one of: imu, sonar, tracks, arm" in lines


@pytest.mark.parametrize("section, key", [("daemon", "runtime_dir"), ("daemon", "state_dir"),
                                          ("control", "socket"), ("control", "estop_socket")])
def test_a_nul_byte_in_a_path_setting_is_one_line_naming_the_key(tmp_path, section, key):
    path = write(tmp_path, f'[{section}]\n{key} = "/run/trackd/a\\u0000b"\n[log]\nsinks = ["msgpack"]\n')
    with pytest.raises(ConfigErrors) as exc:
        load_config(path)
    assert messages(exc) == [f"{path}: {section}.{key}: contains a NUL byte at offset 13; no path can hold one"]


def test_a_sink_listed_twice_is_refused(tmp_path):
    with pytest.raises(ConfigErrors) as exc:
        load_config(write(tmp_path, '[log]\nsinks = ["msgpack", "web", "msgpack"]\n'))
    assert [e.key for e in exc.value.errors] == ["log.sinks[2]"] and "listed twice" in messages(exc)[0]


@pytest.mark.parametrize("options, key, words", [
    ("rotate_bytes = 1", "rotate_bytes", "0 (never) or at least 1048576"),
    ("rotate_bytes = 65536", "rotate_bytes", "0 (never) or at least 1048576"),
    ("rotate_s = 0.5", "rotate_s", "0 (never) or at least 60 s"),
    ('prefix = "logs/run"', "prefix", "holds no '/' or NUL byte"),
    (f'prefix = "{"x" * 230}"', "prefix", "at most 219 bytes"),
])
def test_msgpack_rotation_below_its_floor_and_a_prefix_that_is_no_file_name_are_refused(tmp_path, installed_host, options, key, words):
    path = write(tmp_path, f'[log]\nsinks = ["msgpack"]\n[log.options.msgpack]\n{options}\n')
    with pytest.raises(ConfigErrors) as exc:
        load_config(path, installed_host)
    assert [e.key for e in exc.value.errors] == [f"log.options.msgpack.{key}"] and words in messages(exc)[0]


def test_rotation_at_its_floor_or_off_is_accepted(tmp_path, installed_host):
    for options in ("rotate_bytes = 1048576\nrotate_s = 60", "rotate_bytes = 0\nrotate_s = 0"):
        load_config(write(tmp_path, f'[log]\nsinks = ["msgpack"]\n[log.options.msgpack]\n{options}\n'), installed_host)
