"""``trackctl`` end to end against a served fake daemon: output, requests sent, exit statuses."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from trackd.cli.trackctl import main
from trackd.ctl.client import DEFAULT_SOCKET, ENV_SOCKET, resolve_socket
from trackd.ctl.render import render_status
from trackd.model.actions import action_id

from .conftest import ServedDaemon


def run(served: ServedDaemon, *argv: str) -> int:
    return main(["--socket", served.path, *argv])


def test_status_prints_every_section_the_operator_needs(served: ServedDaemon, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(served, "status") == 0
    out = capsys.readouterr().out
    for expected in ("pid 4242", "up 1h02m05s", "mode      auto", "health    ok", "e-stop    clear",
                     "link      up", "rx_frames=1200", "applied 4:middle/none/stop from override",
                     "proposed 13:back/none/stop", "policy    idle", "runs/run-1.msgpack", "imu", "0.40/1.20/3.10"):
        assert expected in out, expected


def test_status_json_is_the_daemons_dict(served: ServedDaemon, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(served, "status", "--json") == 0
    data = json.loads(capsys.readouterr().out)
    assert data["pid"] == 4242 and data["tasks"]["tick"]["overruns"] == 1 and data["nan"] is None


def test_estop_then_status_then_resume(served: ServedDaemon, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(served, "estop", "hand", "in", "the", "tracks") == 0
    assert served.target.calls[-1] == ("estop", "hand in the tracks")
    assert run(served, "status") == 0
    out = capsys.readouterr().out
    assert "e-stop    LATCHED" in out and "health    STOPPED: e-stop" in out
    assert run(served, "resume") == 0
    assert served.target.estopped is False


def test_override_sends_the_action_id_of_move_steer_and_arm(served: ServedDaemon, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(served, "override", "--move", "forward", "--steer", "left", "--arm", "back", "--for", "1.5") == 0
    assert served.target.calls[-1] == ("override", (action_id(1, -1, 1), 1.5))
    assert "override 11:back/left/forward for 1.5 s" in capsys.readouterr().out
    assert run(served, "override", "--move", "back", "--for", "3") == 0
    assert served.target.calls[-1] == ("override", (action_id(0, 0, -1), 3.0))


def test_mode_and_mark(served: ServedDaemon) -> None:
    assert run(served, "mode", "teleop") == 0
    assert run(served, "mark", "demo", "2", "start") == 0
    assert served.target.calls[-2:] == [("mode", "teleop"), ("mark", "demo 2 start")]


def test_a_refusal_exits_1_with_the_daemons_reason(served: ServedDaemon, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(served, "resume") == 1
    assert "no e-stop is latched" in capsys.readouterr().err
    run(served, "estop")
    assert run(served, "override", "--move", "forward", "--for", "1") == 1
    assert "resume first" in capsys.readouterr().err


def test_a_daemon_bug_behind_a_request_exits_1_and_the_daemon_keeps_serving(served: ServedDaemon, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(served, "mark", "crash") == 1
    assert "internal" in capsys.readouterr().err
    assert run(served, "status") == 0


@pytest.mark.parametrize(
    "argv",
    [
        ["override", "--move", "sideways", "--for", "1"],
        ["override", "--move", "forward"],
        ["override", "--move", "forward", "--for", "-2"],
        ["override", "--move", "forward", "--for", "nan"],
        ["override", "--arm", "laser", "--for", "1"],
        ["mode", "turbo"],
        ["mark"],
        ["frobnicate"],
        ["--timeout", "0", "status"],
    ],
)
def test_usage_errors_exit_2_and_send_nothing(served: ServedDaemon, argv: list[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        code = run(served, *argv)
        raise SystemExit(code)
    assert exc.value.code == 2
    assert served.target.calls == []


def test_unknown_arm_lists_the_known_ones(served: ServedDaemon, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(served, "override", "--arm", "laser", "--for", "1") == 2
    assert "recover-left" in capsys.readouterr().err


def test_unreachable_daemon_exits_3_with_one_line_naming_the_socket(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = str(tmp_path / "nope.sock")
    for argv in (["status"], ["estop", "--timeout", "0.3"], ["resume"], ["mode", "hold"], ["mark", "x"], ["override", "--for", "1"]):
        assert main(["--socket", missing, *argv]) == 3
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and missing in err
        assert "check that trackd is running" in err


def test_a_socket_nobody_listens_on_is_unreachable(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    path = tmp_path / "dead.sock"
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(path))
    s.close()
    assert main(["--socket", str(path), "status"]) == 3
    assert "nothing is listening" in capsys.readouterr().err


def test_options_may_follow_the_subcommand(served: ServedDaemon) -> None:
    assert main(["mode", "hold", "--socket", served.path]) == 0


def test_socket_resolution_order(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    config = tmp_path / "trackd.toml"
    config.write_text('[control]\nsocket = "from-config.sock"\n')
    assert resolve_socket("flag.sock", str(config), {ENV_SOCKET: "env.sock"}) == "flag.sock"
    assert resolve_socket(None, str(config), {ENV_SOCKET: "env.sock"}) == "env.sock"
    assert resolve_socket(None, str(config), {}) == str(tmp_path / "from-config.sock")  # the config's folder, not the cwd
    assert resolve_socket(None, None, {}) == DEFAULT_SOCKET


def test_env_and_config_reach_the_daemon(served: ServedDaemon, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(ENV_SOCKET, served.path)
    assert main(["mode", "hold"]) == 0
    monkeypatch.delenv(ENV_SOCKET)
    config = tmp_path / "trackd.toml"
    config.write_text(f'[control]\nsocket = "{served.path}"\n')
    assert main(["--config", str(config), "mode", "auto"]) == 0
    assert [c for c in served.target.calls if c[0] == "mode"] == [("mode", "hold"), ("mode", "auto")]


def test_a_bad_config_file_is_a_usage_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--config", str(tmp_path / "missing.toml"), "status"]) == 2
    assert "missing.toml" in capsys.readouterr().err


def test_render_survives_a_status_with_nothing_in_it() -> None:
    lines = render_status({})
    assert lines[0].startswith("trackd ?") and any("health    ?" in line for line in lines)
    lines = render_status({"tasks": {"imu": "broken"}, "action": {"applied": 999, "proposed": None}, "health": []},
                          describe=lambda i: (_ for _ in ()).throw(ValueError()))
    assert any("applied 999" in line and "proposed none" in line for line in lines)


def test_render_reads_the_core_controllers_own_status_shape() -> None:
    status = {"operator_mode": "hold", "mode": "manipulation", "link": "down", "estop": "operator",
              "faults": ["link down"], "applied": 4, "source": "estop", "proposed": None,
              "override": {"action": 13, "until": 12.0}, "now": 10.5}
    text = "\n".join(render_status(status))
    for expected in ("mode      hold  (mission: manipulation)", "health    STOPPED: link down; e-stop: operator",
                     "LATCHED: operator", "link      down", "applied 4 from estop", "for 1.5 s more"):
        assert expected in text, expected


def test_render_shows_plugin_errors_and_sink_errors_when_there_are_any() -> None:
    quiet = render_status({"plugin_errors": {"policy:lstm": 0}, "sink_errors": 0})
    assert not [ln for ln in quiet if ln.startswith("errors")]
    lines = render_status({"plugin_errors": {"policy:lstm": 3, "teleop:ps4": 0}, "sink_errors": 2})
    (line,) = [ln for ln in lines if ln.startswith("errors")]
    assert line == "errors    policy:lstm=3 sinks=2  (the first of each is in the daemon's log)"
