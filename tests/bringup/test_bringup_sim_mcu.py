"""The bring-up over a real pseudo-terminal against ``trackd sim-mcu``'s simulated MCU, on the wall
clock, through the same serial pipe the command opens on /dev/rfcomm0; and ``trackd bringup`` itself
as a process, answered on its stdin, stopped by Ctrl-C while a track turns."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from trackd.bringup.command import run_bringup
from trackd.bringup.link import SerialPipe
from trackd.bringup.results import FAIL
from trackd.mcu import wire as p
from trackd.sim.mcu.world import StationaryWorld

from .helpers import ScriptedBuilder, Wiring, simulated_mcu_on_pty

pytestmark = [pytest.mark.timeout(180), pytest.mark.slow]


def test_a_wrongly_wired_robot_behind_the_simulated_mcu_is_caught_by_pitch_and_right_track(tmp_path):
    world = StationaryWorld()
    link = str(tmp_path / "mcu")
    with simulated_mcu_on_pty(Wiring(world, right=-1, pitch=-1), link) as mcu:
        findings = run_bringup(SerialPipe(link), ScriptedBuilder(world), device=link)
        state = mcu.firmware.state
    assert findings.of(FAIL) == ["imu-pitch", "right-track"], [s.line() for s in findings.steps]
    assert findings.step("imu-pitch").hint.startswith("pitch falls when the nose goes up")
    assert findings.step("right-track").hint.startswith("right track turned backwards")
    assert findings.link_options == {"invert_left": False, "invert_right": True}
    assert findings.firmware_id == "trackd-sim 1" and findings.exit_stop == "acknowledged"
    assert state == p.MCU_SAFE_STOPPED and world.motors == (0.0, 0.0)


def test_a_port_held_by_another_process_is_refused_in_one_line(tmp_path):
    from trackd.bringup.link import BringupError

    world = StationaryWorld()
    link = str(tmp_path / "mcu")
    with simulated_mcu_on_pty(world, link):
        first = SerialPipe(link)
        try:
            with pytest.raises(BringupError, match=r"^device busy: .* is held by pid"):
                SerialPipe(link)
        finally:
            first.close()


def wait_for(condition, seconds, what):
    deadline = time.monotonic() + seconds
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {seconds} s: {what}")
        time.sleep(0.01)


@pytest.mark.parametrize(("signum", "said"), [(signal.SIGINT, "Ctrl-C"), (signal.SIGHUP, "SIGHUP")])
def test_trackd_bringup_answered_on_stdin_stops_the_tracks_on_ctrl_c_or_a_closed_terminal(tmp_path, signum, said):
    world = StationaryWorld()
    link = str(tmp_path / "mcu")
    out = tmp_path / "bringup.toml"
    with simulated_mcu_on_pty(world, link) as mcu:
        # SIG_DFL for SIGINT in the child, as in a builder's terminal: a test run started in the
        # background (`make test &`) has SIGINT ignored, and a child inherits that.
        proc = subprocess.Popen([sys.executable, "-m", "trackd", "bringup", "--port", link, "--out", str(out)],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                cwd=tmp_path, env={**os.environ, "PYTHONUNBUFFERED": "1"},
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        try:
            # Nobody turns this robot: Enter at each IMU and sonar question, yes to the stand.
            proc.stdin.write("\n\n\n\n\ny\n")
            proc.stdin.flush()
            wait_for(lambda: world.motors != (0.0, 0.0), 60, "the left track turning")
            assert world.motors[0] > 0 and world.motors[1] == 0  # the left track alone, forward
            proc.send_signal(signum)
            # Its stdin stays open until it has exited: closing it first would race the signal
            # with an input that ends (a different way out, status 1).
            proc.wait(timeout=30)
            stdout, stderr = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        state = mcu.firmware.state
    assert proc.returncode == 128 + signum, stderr
    assert world.motors == (0.0, 0.0) and state == p.MCU_SAFE_STOPPED
    assert "Traceback" not in stderr
    assert "[FAIL] imu-yaw: yaw changed by only" in stdout
    text = out.read_text()
    assert f'aborted = "interrupted ({said})"' in text and 'exit_stop = "acknowledged"' in text
    assert 'failed = ["imu-yaw", "imu-pitch", "sonar"]' in text
