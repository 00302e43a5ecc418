"""`trackd config check` checks what `trackd run` needs, and run's own validation refuses the same."""

import subprocess
import sys
from pathlib import Path

import pytest

from trackd import hookimpl
from trackd.config import SUN_PATH_MAX, check_ready, load_config, parse_config
from trackd.errors import ConfigErrors, InputError
from trackd.registry import OptionError

TRACKD = str(Path(sys.executable).parent / "trackd")
BASE = '[link]\ntransport = "sim"\n[control]\nsocket = "run/ctl.sock"\ngroup = ""\n'


def config_file(tmp_path, text, daemon='runtime_dir = "run"\nstate_dir = "state"\n'):
    path = tmp_path / "trackd.toml"
    path.write_text(f"[daemon]\n{daemon}{BASE}{text}")
    return path


def check(path):
    return subprocess.run([TRACKD, "config", "check", str(path)], capture_output=True, text=True, cwd=path.parent)


def test_an_empty_config_is_refused_by_the_loader_run_and_check_share(tmp_path):
    empty = tmp_path / "empty.toml"
    empty.write_text("# nothing but a comment\n\n")
    with pytest.raises(ConfigErrors) as exc:
        load_config(empty)
    assert str(exc.value) == (
        f"{empty}: the config is empty; start from etc/trackd-sim.toml (the simulator) or etc/trackd.toml (the robot)"
    )
    out = check(empty)
    assert out.returncode == 2 and out.stderr == f"trackd: error: {exc.value}\n"


def test_an_empty_config_makes_run_stop_before_it_creates_any_directory(tmp_path):
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    out = subprocess.run([TRACKD, "run", "--config", str(empty), "--duration", "0.1"], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 2 and out.stderr.startswith(f"trackd: error: {empty}: the config is empty;")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.toml"]


def socket_errors(socket):
    try:
        parse_config({"control": {"socket": socket}}, "t.toml")
    except ConfigErrors as exc:  # other sockets derived from this one may be reported beside it
        return [str(e) for e in exc.errors if e.key == "control.socket"]
    return []


def test_a_socket_path_longer_than_sun_path_is_refused_in_validation():
    long = "/tmp/" + "s" * (SUN_PATH_MAX - len("/tmp/") - len("/ctl.sock") + 1) + "/ctl.sock"
    assert len(long) == SUN_PATH_MAX + 1
    assert socket_errors(long) == [
        "t.toml: control.socket: 108 bytes, longer than the 107 a Unix socket path may have (sun_path); use a shorter path"
    ]
    assert socket_errors(long.replace("/ctl.sock", "/ctl.so")) == []


def test_the_socket_length_counts_bytes_not_characters():
    path = "/run/" + "é" * 52  # 109 bytes in UTF-8, 57 characters
    assert [e.split(": ")[2] for e in socket_errors(path)] == ["109 bytes, longer than the 107 a Unix socket path may have (sun_path); use a shorter path"]


def test_a_state_dir_that_is_a_file_is_an_error_and_a_missing_one_a_note(tmp_path, installed_host, monkeypatch):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # relative directories are the config's folder's, not the working directory's
    (tmp_path / "state").write_text("not a directory")
    with pytest.raises(ConfigErrors) as exc:
        check_ready(load_config(config_file(tmp_path, "")), installed_host)
    assert [str(e) for e in exc.value.errors] == [
        f"{tmp_path / 'trackd.toml'}: daemon.state_dir: {tmp_path / 'state'} exists and is not a directory; "
        "remove it or choose another path"
    ]
    (tmp_path / "state").unlink()
    notes = check_ready(load_config(config_file(tmp_path, "")), installed_host)
    assert notes == [f"daemon.state_dir: {tmp_path / 'state'} does not exist yet; run creates it",
                     f"daemon.runtime_dir: {tmp_path / 'run'} does not exist yet; run creates it"]


def test_a_state_dir_under_a_file_can_never_be_created(tmp_path, installed_host, monkeypatch):
    monkeypatch.chdir("/")
    (tmp_path / "blocker").write_text("")
    with pytest.raises(ConfigErrors, match=r"daemon.state_dir: .*/blocker/logs cannot be created: .*blocker is not a directory"):
        check_ready(load_config(config_file(tmp_path, "", daemon='runtime_dir = "run"\nstate_dir = "blocker/logs"\n')), installed_host)


def test_config_check_names_a_missing_model_file_its_key_and_where_it_was_looked_for(tmp_path):
    path = config_file(tmp_path, '[policies.mobility]\nplugin = "lstm"\n[policies.mobility.options]\nmodel = "absent.npz"\n')
    out = subprocess.run([TRACKD, "config", "check", str(path)], capture_output=True, text=True, cwd="/")
    assert out.returncode == 2
    assert out.stderr.splitlines() == [
        f"trackd: error: {path}: policies.mobility.options.model: {tmp_path / 'absent.npz'} does not exist "
        f"(a relative path in a config resolves against its folder, {tmp_path}); fix the path, or put the file there"
    ]


def test_config_check_accepts_the_shipped_learned_config():
    root = Path(__file__).resolve().parent.parent
    out = subprocess.run([TRACKD, "config", "check", "etc/trackd-sim-learned.toml"], capture_output=True, text=True, cwd=root)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("# etc/trackd-sim-learned.toml: ok\n")


def test_a_plugins_own_check_runs_and_its_option_is_the_key(tmp_path, plugin_host, register_plugin):
    seen = []

    def check_device(options, context):
        seen.append(context.config.source)
        raise OptionError("device", "/dev/nope: no such device; plug it in")

    class Device:
        @hookimpl
        def trackd_register_transports(self, register):
            register("dev", lambda o, c: None, check=check_device)

        @hookimpl
        def trackd_register_missions(self, register):
            register("delivery", lambda o, c: None)

        @hookimpl
        def trackd_register_sinks(self, register):
            register("msgpack", lambda o, c: None)

    register_plugin(Device(), "device")
    path = tmp_path / "t.toml"
    path.write_text('[daemon]\nstate_dir = "."\nruntime_dir = "."\n[link]\ntransport = "dev"\n')
    with pytest.raises(InputError) as exc:
        check_ready(load_config(path), plugin_host)
    assert str(exc.value) == f"{path}: link.options.device: /dev/nope: no such device; plug it in"
    assert seen == [str(path)]
