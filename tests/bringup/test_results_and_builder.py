"""The results file as a config (the serial link drives with its track signs), what the MCU may put
in it, and the terminal builder's questions."""

from __future__ import annotations

import io
import os
import tomllib

import pytest

from trackd.bringup.builder import YES_NO, Question, TerminalBuilder
from trackd.bringup.link import BringupError
from trackd.bringup.results import FAIL, PASS, Findings, StepResult, to_toml, write_results
from trackd.config import load_config
from trackd.plugins import get_host


def findings(**link_options):
    f = Findings(device="/dev/rfcomm0", date="2026-12-19T23:00:00Z", firmware_id="trackd-fw 1.0 mpu6050")
    f.steps = [StepResult("handshake", PASS, "HelloAck accepted", measured={"ms": 12}),
               StepResult("left-track", FAIL, "the left track drove backward", hint="left track turned backwards: ...")]
    f.link_options = dict(link_options)
    return f


def test_the_serial_link_negates_the_track_the_results_file_inverts(tmp_path):
    from trackd_plugins.serial_link import SerialLink, SerialOptions

    path = write_results(findings(invert_left=True, invert_right=False), tmp_path / "bringup.toml")
    config = load_config(path, get_host())
    options = SerialOptions(**config.link.options)
    assert options.invert_left and not options.invert_right
    link = SerialLink(options)
    sent = []
    link.session.motors = lambda left, right: sent.append((left, right)) or b""  # type: ignore[method-assign]
    link.send_motors(0.5, 0.25)
    link.send_motors(-1.0, 0.0)
    assert sent == [(-0.5, 0.25), (1.0, 0.0)]
    assert SerialOptions().invert_left is False and SerialOptions().invert_right is False  # robots as wired


def test_config_check_notes_each_step_that_failed(tmp_path, capsys):
    from trackd.cli import main

    path = write_results(findings(invert_left=True), tmp_path / "bringup.toml")
    assert main(["config", "check", str(path)]) == 0
    out = capsys.readouterr().out
    assert "# note: bringup: left-track failed on 2026-12-19T23:00:00Z: left track turned backwards: ..." in out
    assert "invert_left = true" in out


def test_a_bad_invert_value_is_one_config_line(tmp_path, capsys):
    from trackd.cli import main

    path = tmp_path / "bad.toml"
    path.write_text('[link]\ntransport = "serial"\n[link.options]\ninvert_left = "yes"\n')
    assert main(["config", "check", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "link.options.invert_left" in err[0] and "true or false" in err[0]


def test_whatever_the_mcu_calls_itself_the_file_stays_valid_toml(tmp_path):
    f = findings()
    f.firmware_id = b'evil" = 1\n[link]\x7f\x00\xff\\'.decode("ascii", "replace")
    f.aborted = "the device went away (\x1b[31m)"
    data = tomllib.loads(to_toml(f))
    assert data["bringup"]["firmware_id"] == f.firmware_id and data["bringup"]["aborted"] == f.aborted
    assert data["link"] == {"transport": "serial", "options": {"device": "/dev/rfcomm0"}}
    assert data["bringup"]["measured"]["handshake"]["ms"] == 12


def test_an_unwritable_results_file_is_one_line(tmp_path):
    from trackd.errors import TrackdError

    with pytest.raises(TrackdError, match=r"cannot write the bring-up's results .*; choose another file with --out"):
        write_results(findings(), tmp_path / "missing" / "bringup.toml")


def test_the_terminal_builder_asks_again_and_keeps_the_link_pumped_while_it_waits():
    read_end, write_end = os.pipe()
    inp, answers = os.fdopen(read_end, "r"), os.fdopen(write_end, "w")
    out = io.StringIO()
    builder = TerminalBuilder(inp, out)
    waited = []

    def wait(seconds):  # the link's pump: the builder is still thinking on the first call
        waited.append(seconds)
        if len(waited) == 3:
            answers.write("maybe\nY\n")
            answers.flush()

    try:
        assert builder.ask(Question("stand", "On a stand?", YES_NO), wait) == "y"
    finally:
        answers.close()
    assert len(waited) >= 3 and "please answer one of: n, y" in out.getvalue()


def test_the_terminal_builder_says_which_question_the_input_ended_on():
    builder = TerminalBuilder(io.StringIO(""), io.StringIO())
    with pytest.raises(BringupError, match="the input ended before an answer to: On a stand"):
        builder.ask(Question("stand", "On a stand?", YES_NO), lambda s: None)


def test_a_port_that_is_not_there_is_a_failed_step_in_the_file_and_status_1(tmp_path, capsys):
    from trackd.cli import main

    out = tmp_path / "bringup.toml"
    assert main(["bringup", "--port", str(tmp_path / "rfcomm0"), "--out", str(out)]) == 1
    printed = capsys.readouterr().out
    assert f"[FAIL] port: cannot open {tmp_path / 'rfcomm0'}: no such device" in printed
    data = tomllib.loads(out.read_text())
    assert data["bringup"]["failed"] == ["port"] and "bind the HC-05 first" in data["bringup"]["hints"]["port"]


@pytest.mark.parametrize(("option", "value"), [("--duty", "0.9"), ("--duty", "0"), ("--hand-cm", "500")])
def test_settings_a_bring_up_refuses_are_one_line_before_the_port_opens(tmp_path, capsys, option, value):
    from trackd.cli import main

    assert main(["bringup", "--port", "/dev/null", "--out", str(tmp_path / "x.toml"), option, value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"trackd: error: {option} must lie in")
    assert not (tmp_path / "x.toml").exists()
