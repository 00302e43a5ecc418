import pytest

from trackd.cli import main

pytestmark = pytest.mark.timeout(60)


def write_config(tmp_path, **replace):
    text = f"""
[daemon]
runtime_dir = "{tmp_path}/run"
state_dir = "{tmp_path}"

[link]
transport = "sim"

[link.options]
course = "stationary"

[mission]
controller = "mobility-only"

[policies.mobility]
plugin = "idle"

[control]
socket = "{tmp_path}/run/ctl.sock"
group = ""

[log]
sinks = ["msgpack"]
"""
    for old, new in replace.items():
        text = text.replace(old, new)
    path = tmp_path / "trackd.toml"
    path.write_text(text)
    return path


def test_run_for_a_duration_logs_the_run(tmp_path, capsys):
    from trackd.log.reader import LogReader

    path = write_config(tmp_path)
    assert main(["run", "--config", str(path), "--duration", "1.5"]) == 0
    logs = sorted((tmp_path / "logs").glob("*"))
    assert logs
    records = list(LogReader(logs[0]))
    kinds = {r.TYPE for r in records}
    assert {"imu", "sonar", "tick", "event"} <= kinds
    shutdown = next(r for r in records if r.TYPE == "event" and r.kind == "shutdown")
    assert shutdown.data["outcome"] is None  # no course ended it
    capsys.readouterr()
    assert main(["log", "info", "--json", str(logs[0])]) == 0
    import json

    outcome = json.loads(capsys.readouterr().out)["outcome"]
    assert outcome == {"outcome": "stopped", "reason": shutdown.message} and "1.5" in outcome["reason"]


def test_demo_summary_says_not_delivered_on_a_course_without_one(tmp_path, capsys):
    path = write_config(tmp_path)
    assert main(["run", "--config", str(path), "--demo", "--duration", "1.0"]) == 1
    out = capsys.readouterr().out
    assert "NOT DELIVERED" in out and "deadlines" in out and "log" in out
    assert "tick" in out and "watchdog" in out  # the deadlines of the fixed-rate loops


def test_bad_config_is_one_line(tmp_path, capsys):
    path = write_config(tmp_path, **{'controller = "mobility-only"': 'controller = "nope"'})
    assert main(["run", "--config", str(path), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert "mission.controller" in err and "nope" in err and "Traceback" not in err


def test_bad_duration_is_a_usage_error(tmp_path, capsys):
    path = write_config(tmp_path)
    assert main(["run", "--config", str(path), "--duration", "-1"]) == 2
