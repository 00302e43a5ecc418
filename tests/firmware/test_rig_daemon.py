"""The whole daemon through the real firmware: `make demo-firmware`, as a test.

``trackd sim-mcu --firmware --daemon`` runs the rig in real time with the world of `make demo`'s
course and ``trackd run`` with etc/trackd-firmware-learned.toml (the shipped learned controllers,
over the serial link) on its pty, and stops the daemon when the course ends. About two minutes.
"""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from .rig_helpers import ROOT, rig_binary  # noqa: F401  (fixture)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

CONFIG = ROOT / "etc" / "trackd-firmware-learned.toml"
#: `make demo`'s course (etc/trackd-sim-learned.toml).
COURSE, SEED = "random:90001", "90001"


def config_for(tmp_path) -> str:
    """etc/trackd-firmware-learned.toml with this test's device, directories and socket."""
    text = CONFIG.read_text()
    text = text.replace('"../runs/firmware-mcu"', f'"{tmp_path / "mcu"}"')
    text = text.replace('"../runs/run-firmware/ctl.sock"', f'"{tmp_path / "run" / "ctl.sock"}"')
    text = text.replace('"../runs/run-firmware"', f'"{tmp_path / "run"}"')
    text = text.replace('"../runs"', f'"{tmp_path}"')
    text = text.replace('"../trackd/', f'"{ROOT / "trackd"}/')
    path = tmp_path / "firmware.toml"
    path.write_text(text)
    return str(path)


def test_daemon_delivers_on_the_demo_course_through_the_emulated_firmware(tmp_path, firmware_elf_bno055, rig_binary):  # noqa: F811
    # The BNO055 build: the learned controllers were trained on the simulator's IMU, a noisy
    # absolute attitude like the BNO055's. Through the MPU-6050 build (the default) they did not
    # deliver on every run yet (docs/firmware.md, "The MPU-6050's fusion").
    firmware_elf = firmware_elf_bno055
    config = config_for(tmp_path)
    rig = subprocess.Popen(
        [sys.executable, "-m", "trackd", "sim-mcu", "--firmware", str(firmware_elf), "--rig", str(rig_binary),
         "--course", COURSE, "--seed", SEED, "--link", str(tmp_path / "mcu"), "--daemon", config],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        out, _ = rig.communicate(timeout=480)
    finally:
        if rig.poll() is None:
            rig.kill()
            rig.communicate()
    print(out[-4000:])
    outcome = re.search(r"^course (\S+) at ([\d.]+) s emulated", out, re.M)
    assert outcome, out[-2000:]
    assert outcome.group(1) == "delivered", out[-2000:]
    assert rig.returncode == 0, out[-2000:]
    assert re.search(r"resets 0 \(watchdog 0\)", out), out[-2000:]
    stopped = [line for line in out.splitlines() if '"trackd stopped"' in line]
    assert stopped and '"crashed_tasks": []' in stopped[-1], out[-2000:]
    # The course ended, the daemon was stopped, and the firmware acknowledged its SafeStop.
    assert '"final_stop": "acknowledged"' in stopped[-1], stopped[-1]
