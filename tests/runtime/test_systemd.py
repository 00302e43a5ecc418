import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "systemd" / "trackd.service"


def unit_lines():
    return [line.strip() for line in UNIT.read_text().splitlines() if line.strip() and not line.startswith("#")]


def directives():
    found = {}
    for line in unit_lines():
        if "=" in line and not line.startswith("["):
            key, value = line.split("=", 1)
            found.setdefault(key, []).append(value)
    return found


def test_unit_has_the_promised_settings():
    d = directives()
    expect = {
        "Type": ["notify"],
        "Restart": ["on-failure"],
        "User": ["trackd"],
        "SupplementaryGroups": ["dialout input"],
        "RuntimeDirectory": ["trackd"],
        "StateDirectory": ["trackd"],
        "ProtectSystem": ["strict"],
        "NoNewPrivileges": ["yes"],
        "DevicePolicy": ["closed"],
    }
    for key, value in expect.items():
        assert d.get(key) == value, key
    assert int(d["WatchdogSec"][0]) > 0
    allowed = " ".join(d["DeviceAllow"])
    assert "rfcomm" in allowed and "input" in allowed
    assert "DynamicUser" not in d  # a static user: logs in StateDirectory keep their owner
    assert d["ExecStart"][0].split()[1:3] == ["run", "--config"]


def test_unit_allows_the_devices_of_the_link_pad_and_i2c_imu_and_nothing_more():
    # DevicePolicy=closed plus exactly these: the MCU's serial devices, the pad, and the I2C bus
    # an IMU on the companion computer ([channels] imu = "i2c-imu") reads.
    allowed = sorted(directives()["DeviceAllow"])
    assert allowed == sorted(["char-rfcomm rw", "char-ttyUSB rw", "char-ttyACM rw", "char-input r", "char-i2c rw"])


def test_unit_gives_the_daemon_room_for_descriptors() -> None:
    # At systemd's default soft limit of 1024, 1,100 idle connections ran the daemon out of
    # descriptors (accept() failing with EMFILE); the limit must stay far above max_connections.
    from trackd.config import ControlSection

    (value,) = directives()["LimitNOFILE"]
    soft, _, hard = value.partition(":")
    assert int(soft) >= 8 * ControlSection().max_connections and int(hard or soft) >= int(soft)


def test_sysusers_and_tmpfiles_declare_the_user_and_directories():
    sysusers = (ROOT / "systemd" / "trackd.sysusers").read_text()
    rows = [line.split() for line in sysusers.splitlines() if line.strip() and not line.startswith("#")]
    assert ["u", "trackd"] == rows[0][:2]
    assert {("m", "trackd", "dialout"), ("m", "trackd", "input"), ("m", "trackd", "i2c")} <= {tuple(r[:3]) for r in rows}
    tmpfiles = (ROOT / "systemd" / "trackd.tmpfiles").read_text()
    paths = {line.split()[1] for line in tmpfiles.splitlines() if line.strip() and not line.startswith("#")}
    assert {"/run/trackd", "/var/lib/trackd"} <= paths


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_verify_accepts_the_unit(tmp_path):
    # The unit names the installed binary; point it at this checkout's so verify can check it.
    trackd = Path(sys.executable).with_name("trackd")
    unit = tmp_path / "trackd.service"
    unit.write_text(UNIT.read_text().replace("/usr/local/bin/trackd", str(trackd)))
    proc = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", str(unit)], capture_output=True, text=True, timeout=60
    )
    problems = [line for line in (proc.stdout + proc.stderr).splitlines() if "trackd.service" in line]
    assert proc.returncode == 0 and not problems, proc.stdout + proc.stderr


def test_unit_allows_inet_sockets_for_the_web_view_and_only_loopback_traffic():
    # The web view (docs/webview.md) needs a TCP listener; the IP filter keeps it to loopback,
    # so the robot's controls are reached through an SSH tunnel, never straight off the network.
    d = directives()
    assert d["RestrictAddressFamilies"] == ["AF_UNIX AF_INET AF_INET6"]
    assert d["IPAddressDeny"] == ["any"] and d["IPAddressAllow"] == ["localhost"]
    assert d["RestrictRealtime"] == ["yes"] and d["RemoveIPC"] == ["yes"]
    assert "PrivateNetwork" not in d  # it would hide loopback from the tunnel's sshd


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_the_units_hardening_score_stays_at_1_4_or_better():
    # 1.7 before UMask=0027, ProcSubset=pid, PrivateMounts=, MemoryDenyWriteExecute= and
    # SystemCallFilter=~@resources; the inet families for the web view are paid for, not given away.
    proc = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(UNIT)],
                          check=False, capture_output=True, text=True, timeout=60)
    found = re.search(r"Overall exposure level for trackd\.service: (\d+\.\d+)", proc.stdout + proc.stderr)
    if found is None and "--offline" in proc.stderr:
        pytest.skip("this systemd-analyze has no --offline")
    assert found is not None, proc.stdout + proc.stderr
    assert float(found.group(1)) <= 1.4, proc.stdout


def test_unit_confines_memory_tasks_proc_and_syscalls():
    d = directives()
    assert d["UMask"] == ["0027"]  # logs 0640 in 0750 folders; the sockets are chmod-ed to 0660 after bind
    assert d["ProcSubset"] == ["pid"] and d["ProtectProc"] == ["invisible"] and d["PrivateMounts"] == ["yes"]
    assert d["MemoryDenyWriteExecute"] == ["yes"]
    assert d["SystemCallFilter"] == ["@system-service", "~@resources"] and d["SystemCallErrorNumber"] == ["EPERM"]
    memory = d["MemoryMax"][0]
    assert memory.endswith(("M", "G")) and int(memory[:-1]) * (1024 if memory.endswith("G") else 1) >= 512 + 128
    assert 16 <= int(d["TasksMax"][0]) <= 256


def test_the_daemon_runs_under_the_units_confinement(tmp_path):
    """The learned controllers, the web view and trackctl under ProcSubset=pid, UMask=0027,
    MemoryDenyWriteExecute=yes and SystemCallFilter=~@resources (tests/runtime/unit_confinement.py)."""
    from . import unit_confinement

    why = unit_confinement.available()
    if why:
        pytest.skip(why)
    text = (ROOT / "etc" / "trackd-sim-learned.toml").read_text().replace('"../', f'"{ROOT}/')
    text = re.sub(r"(?m)^runtime_dir = .*$", f'runtime_dir = "{tmp_path}/run"', text)
    text = re.sub(r"(?m)^state_dir = .*$", f'state_dir = "{tmp_path}"', text)
    text = re.sub(r"(?m)^socket = .*$", f'socket = "{tmp_path}/run/ctl.sock"', text)
    text = re.sub(r"(?m)^sinks = .*$", 'sinks = ["msgpack", "web"]', text)
    config = tmp_path / "confined.toml"
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    config.write_text(text + f"\n[log.options.web]\nport = {port}\n")
    trackd = str(Path(sys.executable).with_name("trackd"))
    trackctl = str(Path(sys.executable).with_name("trackctl"))
    daemon = subprocess.Popen(unit_confinement.command([trackd, "run", "--config", str(config), "--duration", "12"]),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(200):
            ready = subprocess.run([trackctl, "--config", str(config), "status", "--json"], check=False, capture_output=True, text=True)
            if ready.returncode == 0 and '"ready": true' in ready.stdout:
                break
            if daemon.poll() is not None:
                break
            time.sleep(0.1)
        modes = {p.name: oct(p.stat().st_mode & 0o777) for p in [*(tmp_path / "run").iterdir(), tmp_path / "logs", *(tmp_path / "logs").iterdir()]}
        estop = subprocess.run([trackctl, "--config", str(config), "estop"], check=False, capture_output=True, text=True)
    finally:
        _out, err = daemon.communicate(timeout=60)
    assert daemon.returncode == 0 and "Traceback" not in err, err[-2000:]
    assert estop.returncode == 0 and "latched" in estop.stdout
    assert modes["ctl.sock"] == modes["estop.sock"] == "0o660" and modes["web.token"] == "0o640"
    assert modes["logs"] == "0o750" and all(mode == "0o640" for name, mode in modes.items() if name.endswith(".tdlog"))


#: Where docs/robot-setup.md installs trackd: install-service stages the unit for it.
ROBOT_TRACKD = "/opt/trackd/bin/trackd"


def staged_install(root: Path) -> Path:
    """`trackd install-service --root ROOT`, its unit then pointed at this checkout's trackd;
    returns the unit folder. install-service refuses a trackd the unit would hide, and a checkout
    may well live under /tmp or /home (CI's does): so the tree is staged for /opt/trackd's, as on
    a robot, and only ExecStart's path is changed afterwards, for systemd-analyze to find it."""
    trackd = Path(sys.executable).with_name("trackd")
    done = subprocess.run([str(trackd), "install-service", "--root", str(root), "--trackd", ROBOT_TRACKD,
                           "--mcu-address", "98:D3:31:F5:1A:2B"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    units = root / "etc" / "systemd" / "system"
    unit = units / "trackd.service"
    assert unit.read_text().count(f"ExecStart={ROBOT_TRACKD} ") == 1
    unit.write_text(unit.read_text().replace(f"ExecStart={ROBOT_TRACKD} ", f"ExecStart={trackd} "))
    return units


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_verify_accepts_the_installed_units(tmp_path):
    units = staged_install(tmp_path / "root")
    env = None
    if shutil.which("rfcomm") is None or not Path("/lib/systemd/system/bluetooth.service").exists():
        # No bluez on this machine (.ci/system-packages lists it): verify the rfcomm unit against a
        # stand-in rfcomm and bluetooth.service, as the unit above is pointed at this checkout's trackd.
        stub = tmp_path / "stub"
        stub.mkdir()
        (stub / "rfcomm").write_text("#!/bin/sh\nexit 0\n")
        (stub / "rfcomm").chmod(0o755)
        (stub / "bluetooth.service").write_text("[Unit]\nDescription=stand-in\n[Service]\nExecStart=/bin/true\n")
        rfcomm_unit = units / "trackd-rfcomm.service"
        rfcomm_unit.write_text(rfcomm_unit.read_text().replace("/usr/bin/rfcomm", str(stub / "rfcomm")))
        env = {**os.environ, "SYSTEMD_UNIT_PATH": f"{stub}:"}
    proc = subprocess.run(["systemd-analyze", "verify", "--man=no", str(units / "trackd.service"),
                           str(units / "trackd-rfcomm.service")], capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 0 and not (proc.stdout + proc.stderr).strip(), proc.stdout + proc.stderr


def test_the_rfcomm_unit_binds_the_address_of_its_file_before_trackd_starts():
    text = (ROOT / "systemd" / "trackd-rfcomm.service").read_text()
    d = {}
    for line in text.splitlines():
        if "=" in line and not line.startswith(("#", "[")):
            key, value = line.split("=", 1)
            d.setdefault(key, []).append(value)
    assert d["Type"] == ["oneshot"] and d["RemainAfterExit"] == ["yes"]
    assert d["Requires"] == ["bluetooth.service"] and d["After"] == ["bluetooth.service"] and d["Before"] == ["trackd.service"]
    assert d["EnvironmentFile"] == ["/etc/trackd/rfcomm.conf"]  # no "-": a missing address fails the unit, visibly
    assert d["ExecStart"] == ["/usr/bin/rfcomm bind 0 ${MCU_ADDRESS} ${RFCOMM_CHANNEL}"]
    assert d["ExecStop"] == ["/usr/bin/rfcomm release 0"] and d["WantedBy"] == ["multi-user.target"]


UDEV_KEYS = {"SUBSYSTEM", "KERNEL", "ATTRS", "ATTR", "SYMLINK", "GROUP", "MODE", "ACTION", "ENV", "TAG"}


def udev_rules(text: str) -> list[list[tuple[str, str, str]]]:
    """Each rule of a rules file as (key, operator, value) triples; raises on a malformed one."""
    rules = []
    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        matches = list(re.finditer(r'\s*([A-Z]+(?:\{[^}]+\})?)\s*(==|!=|\+=|-=|:=|=)\s*"([^"]*)"\s*(?:,|$)', line))
        assert "".join(m.group(0) for m in matches) == line, f"not key-operator-value pairs: {line}"
        rule = [m.groups() for m in matches]
        assert rule and all(key.split("{")[0] in UDEV_KEYS for key, _, _ in rule), line
        rules.append(rule)
    return rules


def test_the_udev_rule_names_the_bound_hc05_as_the_robot_configs_device(tmp_path):
    rules_file = ROOT / "systemd" / "90-trackd.rules"
    [rule] = udev_rules(rules_file.read_text())
    assert rule == [("SUBSYSTEM", "==", "tty"), ("KERNEL", "==", "rfcomm0"), ("SYMLINK", "+=", "trackd-mcu")]
    # the commented-out USB alternative is a valid rule too, once uncommented
    usb = [line[1:] for line in rules_file.read_text().splitlines() if line.startswith("#SUBSYSTEM")]
    assert [r[-1] for r in udev_rules("\n".join(usb))] == [("SYMLINK", "+=", "trackd-mcu")]
    from trackd.config import load_config

    assert load_config(str(ROOT / "etc" / "trackd.toml")).link.options["device"] == "/dev/" + rule[-1][2]
    verify = subprocess.run(["udevadm", "verify", "--help"], capture_output=True, text=True) if shutil.which("udevadm") else None
    if verify is None or verify.returncode != 0:
        pytest.skip("this udevadm has no verify (systemd < 253): the rule's syntax is checked above only")
    proc = subprocess.run(["udevadm", "verify", str(rules_file)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.skipif(shutil.which("systemd-sysusers") is None or shutil.which("systemd-tmpfiles") is None,
                    reason="systemd-sysusers / systemd-tmpfiles not installed")
def test_the_installed_sysusers_and_tmpfiles_make_the_user_and_its_folders(tmp_path):
    # What install-service runs on the robot, here against the staged tree (--root) instead of /.
    root = tmp_path / "root"
    staged_install(root)
    for argv in (["systemd-sysusers", "--root", str(root)],
                 ["systemd-tmpfiles", "--root", str(root), "--create", str(root / "etc/tmpfiles.d/trackd.conf")]):
        done = subprocess.run(argv, capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr
    users = {line.split(":")[0]: line.split(":") for line in (root / "etc/passwd").read_text().splitlines()}
    groups = {line.split(":")[0]: line.split(":")[3].split(",") for line in (root / "etc/group").read_text().splitlines()}
    uid = int(users["trackd"][2])
    assert users["trackd"][5:] == ["/var/lib/trackd", "/usr/sbin/nologin"]
    assert all("trackd" in groups[g] for g in ("dialout", "input", "i2c"))
    for folder in ("run/trackd", "var/lib/trackd", "var/lib/trackd/logs"):
        st = (root / folder).stat()
        assert (st.st_uid, oct(st.st_mode & 0o777)) == (uid, "0o750"), folder
