"""The installed unit under systemd itself: `trackd install-service --root` stages the files, a
container (systemd-nspawn, systemd as its PID 1) boots with them in /etc, and `systemctl start
trackd` returns once the daemon said READY=1 against a `trackd sim-mcu` on a pseudo-terminal.

What this adds to tests/runtime/test_systemd.py (verify, security) and unit_confinement.py: the
unit as systemd runs it: the user and groups made by sysusers at boot, the folders by tmpfiles,
ProtectSystem=strict, the device ACL, Type=notify, the watchdog, and the staged shutdown on
`systemctl stop`, which must end with the MCU's acknowledgement and exit status 0; and udev's own
parser over the installed rule (`udevadm test`, in the container's /dev and /run), which
systemd 252 has instead of `udevadm verify`.

Changed from what install-service writes, and why: the config's device is the stand-in MCU's pty
(/run/sim-mcu/mcu), which the unit's device ACL must then allow (char-pts); where this
machine's Python lives under /root or /home, the drop-in also relaxes ProtectHome= to read-only,
and where the checkout lives under /tmp, PrivateTmp= to no, since the unit would otherwise hide
the interpreter or the checkout (a robot's trackd lives in /opt,
docs/robot-setup.md). The container's root is a tmpfs (--volatile=yes) with the host's /usr, the
checkout and the interpreter bound read-only, and it has no network (--private-network).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TRACKD = Path(sys.executable).with_name("trackd")
HIDDEN = ("/home/", "/root/", "/run/user/")
HIDDEN_TMP = ("/tmp/", "/var/tmp/")
ROBOT_TRACKD = "/opt/trackd/bin/trackd"

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

SIM_MCU_UNIT = f"""[Unit]
Description=stand-in MCU on a pseudo-terminal (trackd sim-mcu)
Before=trackd.service
[Service]
# The daemon's user, so that the pty it opens is the daemon's to open.
User=trackd
ExecStart={TRACKD} sim-mcu --link /run/sim-mcu/mcu --course stationary
RuntimeDirectory=sim-mcu
RuntimeDirectoryMode=0755
ProtectHome=read-only
"""

PROBE = """#!/bin/sh
for dir in {parents}; do chmod o+x "$dir"; done  # the container's own folders, on its tmpfs
udevadm test --action=add /sys/class/tty/tty0 > /out/udev 2>&1  # the container's /dev and /run only
systemctl start trackd-sim-mcu.service
for _ in $(seq 100); do [ -e /run/sim-mcu/mcu ] && break; sleep 0.1; done
timeout 90 systemctl start trackd.service; echo "start=$?" > /out/start
systemctl show trackd.service -p ActiveState -p SubState > /out/running
{trackctl} --config /etc/trackd/trackd.toml status --json > /out/status.json 2> /out/status.err
systemctl stop trackd.service; echo "stop=$?" > /out/stop
systemctl show trackd.service -p Result -p ExecMainStatus -p NRestarts > /out/stopped
journalctl -u trackd.service -o cat --no-pager > /out/journal
systemctl poweroff
"""


def why_not() -> str | None:
    if os.geteuid() != 0:
        return "booting a container needs root"
    if shutil.which("systemd-nspawn") is None:
        return "systemd-nspawn not installed (Debian: systemd-container)"
    if not Path("/usr/lib/systemd/systemd").exists():
        return "no systemd to boot"
    return None


def write(path: Path, text: str, mode: int = 0o644) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    path.chmod(mode)


@pytest.fixture(scope="module")
def booted(tmp_path_factory) -> Path:
    """Boot the container once; returns the folder its probe wrote into."""
    why = why_not()
    if why:
        pytest.skip(why)
    tmp_path = tmp_path_factory.mktemp("boot")
    stage, out = tmp_path / "stage", tmp_path / "out"
    out.mkdir()
    # Staged for /opt/trackd's trackd, as on a robot (install-service refuses one the unit would
    # hide, and this checkout may live under /tmp or /home), then pointed at this checkout's.
    done = subprocess.run([str(TRACKD), "install-service", "--root", str(stage), "--trackd", ROBOT_TRACKD],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    etc = stage / "etc"
    unit = etc / "systemd/system/trackd.service"
    unit.write_text(unit.read_text().replace(f"ExecStart={ROBOT_TRACKD} ", f"ExecStart={TRACKD} "))
    config = etc / "trackd" / "trackd.toml"
    config.write_text(config.read_text().replace('device = "/dev/trackd-mcu"', 'device = "/run/sim-mcu/mcu"'))
    interpreter = Path(os.path.realpath(sys.executable))
    binds = sorted({str(ROOT), sys.prefix, str(interpreter.parents[1])})
    drop_in = "[Service]\nDeviceAllow=char-pts rw\n"
    if any(b.startswith(HIDDEN) for b in binds):
        drop_in += "ProtectHome=read-only\n"
    if any(b.startswith(HIDDEN_TMP) for b in binds):
        drop_in += "PrivateTmp=no\n"  # a checkout under /tmp: the unit's private /tmp would hide it
    write(etc / "systemd/system/trackd.service.d/stand-in-mcu.conf", drop_in)
    write(etc / "systemd/system/trackd-sim-mcu.service", SIM_MCU_UNIT)
    # The rule as udev's own parser reads it, once as shipped and once on a device every container
    # has (no rfcomm0 there), to see it make the link.
    rule = (etc / "udev/rules.d/90-trackd.rules").read_text()
    write(etc / "udev/rules.d/91-trackd-on-tty0.rules", rule.replace('KERNEL=="rfcomm0"', 'KERNEL=="tty0"'))
    write(etc / "systemd/system/probe.service",
          "[Unit]\nAfter=basic.target\n[Service]\nType=oneshot\nExecStart=/out/probe.sh\n")
    write(etc / "systemd/system/probe.target", "[Unit]\nRequires=basic.target probe.service\nAfter=basic.target\n")
    (etc / "systemd/system/systemd-firstboot.service").symlink_to("/dev/null")  # an empty /etc is not a first boot
    parents = sorted({str(p) for b in binds for p in Path(b).parents} - {"/", *binds})
    write(out / "probe.sh", PROBE.format(parents=" ".join(parents), trackctl=TRACKD.with_name("trackctl")), 0o755)
    argv = ["systemd-nspawn", "--quiet", "--keep-unit", "--register=no", "--directory=/", "--volatile=yes",
            "--private-network", "--console=pipe", f"--bind={out}:/out"]
    argv += [f"--bind-ro={etc / d}:/etc/{d}" for d in ("systemd/system", "sysusers.d", "tmpfiles.d", "trackd", "udev/rules.d")]
    argv += [f"--bind-ro={b}" for b in binds]
    booted = subprocess.run([*argv, "--boot", "systemd.unit=probe.target"], capture_output=True, text=True, timeout=200)
    if not (out / "start").exists():
        pytest.skip(f"no container booted here (systemd-nspawn exit {booted.returncode}): "
                    + " ".join((booted.stdout + booted.stderr).split())[-300:])
    return out


def test_systemctl_start_brings_the_installed_unit_to_ready_and_stop_ends_it_cleanly(booted):
    out = booted
    journal = (out / "journal").read_text()
    assert (out / "start").read_text().strip() == "start=0", journal[-3000:]
    assert (out / "running").read_text().split() == ["ActiveState=active", "SubState=running"]
    status = json.loads((out / "status.json").read_text())
    assert status["link"]["state"] == "up" and status["estop"]["latched"] is False, status
    assert (out / "stop").read_text().strip() == "stop=0"
    assert sorted((out / "stopped").read_text().split()) == ["ExecMainStatus=0", "NRestarts=0", "Result=success"]
    stopped = [json.loads(line) for line in journal.splitlines() if '"event": "trackd stopped"' in line]
    assert len(stopped) == 1 and stopped[0]["final_stop"] == "acknowledged" and stopped[0]["failed_stages"] == []
    assert "Traceback" not in journal


def test_udev_reads_the_installed_rule_without_complaint_and_it_makes_dev_trackd_mcu(booted):
    said = (booted / "udev").read_text().splitlines()
    assert "Reading rules file: /etc/udev/rules.d/90-trackd.rules" in said
    assert not [line for line in said if "trackd" in line and ("Invalid" in line or "ignoring" in line)], said
    assert [line for line in said if re.fullmatch(r"tty0: /etc/udev/rules.d/91-trackd-on-tty0.rules:\d+ LINK 'trackd-mcu'", line)]
    assert "DEVLINKS=/dev/trackd-mcu" in said
