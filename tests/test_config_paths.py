"""Every relative path in a config resolves against the config file's folder, never the working
directory, and `trackd config check` loads each model against the running primitive table."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from trackd.config import check_ready, load_config
from trackd.errors import ConfigErrors
from trackd.inference.policyfile import load_policy_file, write_policy_file

ROOT = Path(__file__).resolve().parent.parent
TRACKD = str(Path(sys.executable).parent / "trackd")
LEARNED = ROOT / "etc" / "trackd-sim-learned.toml"
POLICIES = ROOT / "trackd" / "data" / "policies"


def trackd(*args, cwd):
    return subprocess.run([TRACKD, *args], capture_output=True, text=True, cwd=cwd, timeout=120)


@pytest.fixture
def elsewhere(tmp_path, monkeypatch):
    """A working directory that is not the config's folder."""
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    return cwd


def test_the_daemons_paths_and_each_plugins_path_options_resolve_against_the_configs_folder(tmp_path, elsewhere, installed_host):
    folder = tmp_path / "robot"
    folder.mkdir()
    (folder / "course.toml").write_text("")
    path = folder / "trackd.toml"
    path.write_text(
        '[daemon]\nruntime_dir = "run"\nstate_dir = "../state"\n'
        '[link]\ntransport = "sim"\n[link.options]\ncourse = "courses/mine.toml"\nlink_path = "run/mcu"\n'
        '[policies.mobility]\nplugin = "lstm"\n[policies.mobility.options]\nmodel = "policies/m.npz"\n'
        '[teleop]\nsource = "keyboard"\n[teleop.options]\ntty = "pts/9"\n'
        '[control]\nsocket = "run/ctl.sock"\nestop_socket = "run/stop.sock"\n'
        '[log]\nsinks = ["msgpack"]\n[log.options.msgpack]\ndirectory = "logs"\n'
    )
    config = load_config(path, installed_host)
    assert config.daemon.runtime_dir == str(folder / "run")
    assert config.daemon.state_dir == str(tmp_path / "state")
    assert config.control.socket == str(folder / "run" / "ctl.sock")
    assert config.control.estop_path() == str(folder / "run" / "stop.sock")
    assert config.link.options["course"] == str(folder / "courses" / "mine.toml")
    assert config.link.options["link_path"] == str(folder / "run" / "mcu")
    assert config.policies["mobility"].options["model"] == str(folder / "policies" / "m.npz")
    assert config.teleop.options["tty"] == str(folder / "pts" / "9")
    assert config.log.options["msgpack"]["directory"] == str(folder / "logs")


def test_names_absolute_paths_and_empty_settings_are_left_as_written(tmp_path, elsewhere, installed_host):
    path = tmp_path / "trackd.toml"
    path.write_text('[daemon]\nruntime_dir = "/run/x"\n[link]\ntransport = "sim"\n[link.options]\ncourse = "paper-demo"\n'
                    '[teleop]\nsource = "keyboard"\n[control]\nsocket = "/run/x/ctl.sock"\n')
    config = load_config(path, installed_host)
    assert (config.daemon.runtime_dir, config.control.socket) == ("/run/x", "/run/x/ctl.sock")
    assert config.link.options["course"] == "paper-demo"  # a shipped course's name, not a file
    assert config.teleop.options == {}
    assert config.control.estop_socket == ""


def test_a_course_file_the_config_names_must_exist(tmp_path, elsewhere, installed_host):
    path = tmp_path / "trackd.toml"
    path.write_text('[daemon]\nruntime_dir = "run"\nstate_dir = "state"\n'
                    '[link]\ntransport = "sim"\n[link.options]\ncourse = "mine.toml"\n[control]\nsocket = "run/ctl.sock"\ngroup = ""\n')
    with pytest.raises(ConfigErrors) as exc:
        check_ready(load_config(path, installed_host), installed_host)
    assert [str(e) for e in exc.value.errors] == [
        f"{path}: link.options.course: {tmp_path / 'mine.toml'} does not exist (a relative path in a config resolves "
        f"against its folder, {tmp_path}); fix the path, or put the file there"
    ]


def test_a_copied_learned_config_alone_is_refused_by_config_check_one_line_per_model(tmp_path):
    copy = tmp_path / "mine.toml"
    shutil.copy(LEARNED, copy)
    out = trackd("config", "check", str(copy), cwd=ROOT)  # even from the checkout, where ../trackd/... would exist
    assert out.returncode == 2
    assert out.stderr.splitlines() == [
        f"trackd: error: {copy}: policies.{mode}.options.model: {tmp_path.parent / 'trackd' / 'data' / 'policies' / mode}.npz "
        f"does not exist (a relative path in a config resolves against its folder, {tmp_path}); fix the path, or put the file there"
        for mode in ("mobility", "manipulation")
    ]


def test_a_copied_learned_config_with_its_models_runs_from_any_directory(tmp_path):
    (tmp_path / "etc").mkdir()
    shutil.copy(LEARNED, tmp_path / "etc" / "learned.toml")
    shutil.copytree(POLICIES, tmp_path / "trackd" / "data" / "policies")
    cwd = tmp_path / "somewhere" / "else"
    cwd.mkdir(parents=True)
    check = trackd("config", "check", "--json", "../../etc/learned.toml", cwd=cwd)
    assert check.returncode == 0, check.stderr
    effective = json.loads(check.stdout)
    assert effective["policies"]["mobility"]["options"]["model"] == str(tmp_path / "trackd" / "data" / "policies" / "mobility.npz")
    assert effective["control"]["socket"] == str(tmp_path / "runs" / "run-learned" / "ctl.sock")
    run = trackd("run", "--config", "../../etc/learned.toml", "--duration", "1", cwd=cwd)
    assert run.returncode == 0, run.stderr
    logs = list((tmp_path / "runs" / "logs").glob("*.tdlog"))
    assert len(logs) == 1
    assert list(cwd.iterdir()) == []  # nothing written where it was started


def _config_with_model(tmp_path, model, slot="mobility", options=""):
    path = tmp_path / "trackd.toml"
    path.write_text(f'[daemon]\nruntime_dir = "run"\nstate_dir = "state"\n[link]\ntransport = "sim"\n'
                    f'[policies.{slot}]\nplugin = "lstm"\n[policies.{slot}.options]\nmodel = "{model}"\n{options}'
                    '[control]\nsocket = "run/ctl.sock"\ngroup = ""\n')
    return path


def _problems(path, host):
    with pytest.raises(ConfigErrors) as exc:
        check_ready(load_config(path, host), host)
    return [str(e) for e in exc.value.errors]


def test_config_check_refuses_a_model_for_the_other_mode_even_when_its_options_leave_mode_out(tmp_path, elsewhere, installed_host):
    shutil.copy(POLICIES / "manipulation.npz", tmp_path / "manip.npz")
    path = _config_with_model(tmp_path, "manip.npz", slot="mobility")
    assert _problems(path, installed_host) == [
        f"{path}: policies.mobility.options.model: {tmp_path / 'manip.npz'}: trained for mode 'manipulation', "
        "configured for mode 'mobility'"
    ]


def test_config_check_refuses_a_window_other_than_the_configs(tmp_path, elsewhere, installed_host):
    shutil.copy(POLICIES / "mobility.npz", tmp_path / "m.npz")
    m = load_policy_file(tmp_path / "m.npz").window
    path = _config_with_model(tmp_path, "m.npz", options=f"window = {m + 1}\n")
    assert _problems(path, installed_host) == [
        f"{path}: policies.mobility.options.model: {tmp_path / 'm.npz'}: window m = {m}, the config asks for m = {m + 1}"
    ]


def test_config_check_refuses_a_model_whose_actions_are_not_the_running_tables(tmp_path, elsewhere, installed_host):
    shipped = load_policy_file(POLICIES / "mobility.npz")
    table = installed_host.primitives().fingerprint()
    renamed = [dict(p) for p in table]
    renamed[-1]["name"] = "wave"
    write_policy_file(tmp_path / "other.npz", shipped.weights, window=shipped.window, mode="mobility",
                      features=shipped.features, primitives_fingerprint=renamed)
    path = _config_with_model(tmp_path, "other.npz")
    (line,) = _problems(path, installed_host)
    assert line.startswith(f"{path}: policies.mobility.options.model: {tmp_path / 'other.npz'}: uses arm primitive 'wave', "
                           "which the running primitive table [")


def test_a_missing_device_is_only_a_note_and_the_robot_config_passes(installed_host, elsewhere):
    notes = check_ready(load_config(ROOT / "etc" / "trackd.toml", installed_host), installed_host)
    assert "link.options.device: /dev/trackd-mcu does not exist now; the device must be there when the daemon runs" in notes \
        or Path("/dev/trackd-mcu").exists()


def _sim_config(tmp_path, sinks='["msgpack"]', extra=""):
    """etc/trackd-sim.toml with its files under tmp_path, its sinks and extra tables replaced."""
    import re

    text = (ROOT / "etc" / "trackd-sim.toml").read_text()
    text = re.sub(r'(?m)^runtime_dir = .*$', f'runtime_dir = "{tmp_path}/run"', text)
    text = re.sub(r'(?m)^state_dir = .*$', f'state_dir = "{tmp_path}"', text)
    text = re.sub(r'(?m)^socket = .*$', f'socket = "{tmp_path}/run/ctl.sock"', text)
    text = re.sub(r'(?m)^sinks = .*$', f"sinks = {sinks}", text)
    path = tmp_path / "sim.toml"
    path.write_text(text + "\n" + extra + "\n")
    return path


def _ready_problems(path, host):
    try:
        check_ready(load_config(path, host), host)
    except ConfigErrors as exc:
        return [(e.key, str(e)) for e in exc.errors]
    return []


@pytest.mark.parametrize("table, key", [
    ("[log.options.msgpack]", "directory"),
    ("[link.options]", "link_path"),
    ("[log.options.web]\nport = 18766", "token_file"),
])
def test_a_nul_byte_in_a_plugins_path_option_is_one_line_naming_the_key(tmp_path, installed_host, table, key):
    sinks = '["msgpack", "web"]' if "web" in table else '["msgpack"]'
    path = _sim_config(tmp_path, sinks)
    text = path.read_text()
    if table == "[link.options]":
        path.write_text(text.replace("[link.options]\n", f'[link.options]\n{key} = "{tmp_path}/a\\u0000b"\n', 1))
    else:
        path.write_text(text + f'\n{table}\n{key} = "{tmp_path}/a\\u0000b"\n')
    problems = _ready_problems(path, installed_host)
    assert len(problems) == 1 and problems[0][0].endswith(f".{key}") and "contains a NUL byte" in problems[0][1]


def test_a_socket_under_a_regular_file_is_refused_at_check_and_at_run(tmp_path, installed_host):
    (tmp_path / "afile").write_text("not a folder")
    path = _sim_config(tmp_path)
    path.write_text(path.read_text().replace(f'socket = "{tmp_path}/run/ctl.sock"', f'socket = "{tmp_path}/afile/ctl.sock"'))
    problems = _ready_problems(path, installed_host)
    assert [key for key, _ in problems] == ["control.socket"] and "afile is not a directory" in problems[0][1]
    out = trackd("run", "--config", str(path), "--duration", "3", cwd=tmp_path)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1].endswith("is not a directory; choose another path")


@pytest.mark.parametrize("sinks, extra, key", [
    ("[]", "", "log.sinks"),
    ('["web"]', "[log.options.web]\nport = 18767", "log.sinks"),
    ('["msgpack", "msgpack"]', "", "log.sinks[1]"),
    ('["msgpack"]', '[log.options.msgpack]\nprefix = "a/b"', "log.options.msgpack.prefix"),
    ('["msgpack"]', '[log.options.msgpack]\ndirectory = "{tmp}/afile/logs"', "log.options.msgpack.directory"),
])
def test_a_config_whose_run_would_keep_no_log_is_refused_by_config_check(tmp_path, installed_host, sinks, extra, key):
    (tmp_path / "afile").write_text("not a folder")
    problems = _ready_problems(_sim_config(tmp_path, sinks, extra.format(tmp=tmp_path)), installed_host)
    assert [k for k, _ in problems] == [key], problems


def test_a_run_that_could_keep_no_log_is_refused_before_it_drives(tmp_path):
    """The check refuses what it can see; what only opening the file shows, the sink refuses at start."""
    no_sinks = trackd("run", "--config", str(_sim_config(tmp_path, "[]")), "--duration", "3", cwd=tmp_path)
    assert no_sinks.returncode == 2 and "no sink keeps a log of the run" in no_sinks.stderr
    unmakeable = _sim_config(tmp_path, extra='[log.options.msgpack]\ndirectory = "/proc/trackd-test-logs"')
    out = trackd("run", "--config", str(unmakeable), "--duration", "3", cwd=tmp_path)
    assert out.returncode != 0 and "Traceback" not in out.stderr and "ready" not in out.stderr
    assert out.stderr.strip().splitlines()[-1].startswith("trackd: error: cannot start the run's log in /proc/trackd-test-logs")
