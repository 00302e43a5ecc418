import json
import os
import subprocess
import sys
from pathlib import Path

BIN = Path(sys.executable).parent


def run(prog, *args, **kw):
    return subprocess.run([str(BIN / prog), *args], capture_output=True, text=True, **kw)


def test_help_of_both_commands():
    for prog in ("trackd", "trackctl"):
        out = run(prog, "--help")
        assert out.returncode == 0, out.stderr
        assert out.stdout.startswith(f"usage: {prog}")


def test_config_check_prints_the_effective_config():
    out = run("trackd", "config", "check", "etc/trackd-sim.toml")
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("# etc/trackd-sim.toml: ok")
    assert "cutoff_hz = 3.0" in out.stdout
    import tomllib

    printed = tomllib.loads(out.stdout)  # the output is itself a valid config
    assert printed["imu"]["rate_hz"] == 30.0


def test_config_check_json():
    out = run("trackd", "config", "check", "--json", "etc/trackd-sim.toml")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["imu"]["rate_hz"] == 30.0 and data["tick"]["rate_hz"] == 10.0


def test_config_check_reports_each_problem_on_one_line_and_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[imu]\nratehz = 30\n'                  # unknown key
        '[sonar]\nrate_hz = "twenty"\n'         # wrong type
        '[policies.mobility]\nplugin = "lsmt"\n'  # bad plugin name
        '[log]\nsinks = []\n'
    )
    out = run("trackd", "config", "check", str(bad))
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 3, out.stderr
    assert lines[0].startswith(f"trackd: error: {bad}: imu.ratehz: unknown key")
    assert lines[1] == f"trackd: error: {bad}: sonar.rate_hz: expected a number, got string 'twenty'"
    assert lines[2].startswith(f"trackd: error: {bad}: policies.mobility.plugin: unknown policy 'lsmt'; known: ")
    assert "Traceback" not in out.stderr and out.stdout == ""


def test_config_check_on_a_missing_file():
    out = run("trackd", "config", "check", "/nonexistent.toml")
    assert out.returncode == 2
    assert out.stderr.strip() == "trackd: error: /nonexistent.toml: no such config file; copy etc/trackd-sim.toml or etc/trackd.toml"


def test_usage_errors_exit_2():
    assert run("trackd", "no-such-command").returncode == 2
    assert run("trackd", "config").returncode == 2


def test_plugins_human_listing():
    out = run("trackd", "plugins")
    assert out.returncode == 0, out.stderr
    assert "primitives" in out.stdout and "-> 45 action classes" in out.stdout


def test_log_level_flag_turns_on_debug_lines_as_json_when_not_a_tty():
    env = {**os.environ}
    code = (
        "import sys, json; from trackd.logsetup import configure_logging, get_logger; "
        "configure_logging('debug', sys.stdout); get_logger('t').debug('hello', n=1)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    record = json.loads(out.stdout)
    assert record["event"] == "hello" and record["level"] == "debug" and record["n"] == 1


def test_log_level_filters():
    code = (
        "import sys; from trackd.logsetup import configure_logging, get_logger; "
        "configure_logging('warning', sys.stdout); get_logger('t').info('quiet'); get_logger('t').warning('loud')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "loud" in out.stdout and "quiet" not in out.stdout


def test_logging_follows_a_replaced_stderr(capsys):
    from trackd.logsetup import configure_logging, get_logger

    configure_logging("info", json=True)
    get_logger("t").info("first")
    assert "first" in capsys.readouterr().err
    get_logger("t").info("second")  # the stream captured above is gone; this must not raise
    assert "second" in capsys.readouterr().err
    configure_logging("warning")


def test_the_parser_is_built_where_no_temporary_folder_is_writable(monkeypatch):
    # A hardened unit's /tmp may be read-only: no command may need one just to parse its arguments.
    import tempfile

    from trackd.cli import build_parser

    def no_temp_dir():
        raise FileNotFoundError("No usable temporary directory found")

    monkeypatch.setattr(tempfile, "gettempdir", no_temp_dir)
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    parser = build_parser(["run", "--config", "x.toml"])
    assert parser.parse_args(["run", "--config", "x.toml"]).config == "x.toml"
