"""`trackd install-service`: the robot's systemd, udev and config files in place with one command,
staged under --root here (tests/runtime/test_systemd.py verifies what it writes)."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from trackd import service_install as si
from trackd.cli import main

ROOT = Path(__file__).resolve().parents[1]
TRACKD = "/opt/trackd/bin/trackd"
ADDRESS = "98:d3:31:f5:1a:2b"
INSTALLED = {
    "etc/systemd/system/trackd.service": ROOT / "systemd" / "trackd.service",
    "etc/systemd/system/trackd-rfcomm.service": ROOT / "systemd" / "trackd-rfcomm.service",
    "etc/sysusers.d/trackd.conf": ROOT / "systemd" / "trackd.sysusers",
    "etc/tmpfiles.d/trackd.conf": ROOT / "systemd" / "trackd.tmpfiles",
    "etc/udev/rules.d/90-trackd.rules": ROOT / "systemd" / "90-trackd.rules",
    "etc/trackd/trackd.toml": ROOT / "etc" / "trackd.toml",
}


class Done:
    def __init__(self, returncode: int, stdout: str, stderr: str) -> None:
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def install(root: Path, *args: str, capsys=None) -> Done:
    """The command in this process (capsys given), or as the installed console script."""
    argv = ["install-service", "--root", str(root), *args]
    if capsys is not None:
        code = main(argv)
        out, err = capsys.readouterr()
        return Done(code, out, err)
    done = subprocess.run([str(Path(sys.executable).with_name("trackd")), *argv], capture_output=True, text=True, timeout=120)
    return Done(done.returncode, done.stdout, done.stderr)


def files_under(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): p.read_text() for p in root.rglob("*") if p.is_file()}


def test_a_staged_install_writes_every_file_once_with_execstart_on_the_installed_trackd(tmp_path):
    done = install(tmp_path, "--trackd", TRACKD, "--mcu-address", ADDRESS)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    files = files_under(tmp_path)
    assert set(files) == set(INSTALLED) | {"etc/trackd/rfcomm.conf"}
    for path, source in INSTALLED.items():
        if path.endswith("trackd.service"):
            assert files[path] == source.read_text().replace("ExecStart=/usr/local/bin/trackd ", f"ExecStart={TRACKD} ")
        else:
            assert files[path] == source.read_text(), path
    assert "MCU_ADDRESS=98:D3:31:F5:1A:2B\nRFCOMM_CHANNEL=1\n" in files["etc/trackd/rfcomm.conf"]
    assert all(oct(p.stat().st_mode & 0o777) == "0o644" for p in tmp_path.rglob("*") if p.is_file())
    assert [line.split()[0] for line in done.stdout.splitlines()[:7]] == ["install"] * 7
    assert "systemctl" not in done.stdout.replace("next:", "")  # a staged tree: nothing run


def test_again_it_changes_nothing_and_never_overwrites_the_builders_config(tmp_path, capsys):
    assert install(tmp_path, "--trackd", TRACKD, "--mcu-address", ADDRESS, capsys=capsys).returncode == 0
    config = tmp_path / "etc/trackd/trackd.toml"
    config.write_text(config.read_text().replace('"/dev/trackd-mcu"', '"/dev/ttyACM0"'))
    before = files_under(tmp_path)
    done = install(tmp_path, "--trackd", TRACKD, capsys=capsys)
    assert done.returncode == 0, done.stderr
    assert files_under(tmp_path) == before
    assert f"keep      {config}  (yours: never overwritten)" in done.stdout.splitlines()
    assert sum(line.startswith("unchanged ") for line in done.stdout.splitlines()) == 5
    # A new trackd is a changed unit: updated, the rest untouched.
    done = install(tmp_path, "--trackd", "/usr/local/bin/trackd", capsys=capsys)
    assert [line.split()[0] for line in done.stdout.splitlines()].count("update") == 1
    assert "ExecStart=/usr/local/bin/trackd run" in (tmp_path / "etc/systemd/system/trackd.service").read_text()


def test_a_dry_run_lists_every_file_and_writes_none(tmp_path, capsys):
    done = install(tmp_path, "--trackd", TRACKD, "--mcu-address", ADDRESS, "--dry-run", capsys=capsys)
    assert done.returncode == 0, done.stderr
    assert list(tmp_path.iterdir()) == []
    listed = [line.split()[2] for line in done.stdout.splitlines() if line.startswith("would install")]
    assert sorted(listed) == sorted(str(tmp_path / p) for p in [*INSTALLED, "etc/trackd/rfcomm.conf"])


def test_on_the_running_system_it_runs_sysusers_tmpfiles_udev_and_systemd_after_the_files():
    steps = si.plan("/", TRACKD, ADDRESS.upper(), 1, enable=True)
    files = [s for s in steps if not s.argv]
    commands = [s.argv for s in steps if s.argv]
    assert steps[: len(files)] == files  # the files first
    assert commands[:-1] == list(si.ACTIVATE)
    assert commands[-1] == ("systemctl", "enable", "--now", "trackd-rfcomm.service", "trackd.service")


def test_the_commands_run_in_order_and_a_failed_one_is_one_line(tmp_path):
    ran = []
    steps = [si.Step("run", argv=("true",)), si.Step("run", argv=("sh", "-c", "echo 'Failed to reload: no bus' >&2; exit 3"))]
    si.carry_out(steps[:1], str(tmp_path), run=ran.append)
    assert ran == [("true",)]
    with pytest.raises(si.TrackdError) as failed:
        si.carry_out(steps, str(tmp_path))
    assert str(failed.value) == "sh -c echo 'Failed to reload: no bus' >&2; exit 3 failed: Failed to reload: no bus"
    with pytest.raises(si.TrackdError, match=r"^systemd-nothing: not found; trackd install-service needs systemd"):
        si.run_command(("systemd-nothing",))


@pytest.mark.parametrize("args, message", [
    (["--mcu-address", "98:D3:31:F5:1A"], "trackd: error: --mcu-address '98:D3:31:F5:1A': not a Bluetooth address; "
     "expected six hex pairs such as 98:D3:31:F5:1A:2B (bluetoothctl devices lists the HC-05's)"),
    (["--rfcomm-channel", "31"], "trackd: error: --rfcomm-channel 31: RFCOMM channels are 1..30"),
    (["--trackd", "bin/trackd"], "trackd: error: --trackd bin/trackd: must be an absolute path, as ExecStart= needs"),
    (["--enable"], "trackd: error: --enable: only for the running system (without --root); a staged tree is enabled on the robot"),
])
def test_bad_arguments_are_one_line_and_write_nothing(tmp_path, args, message, capsys):
    done = install(tmp_path, *(args if "--trackd" in args else ["--trackd", TRACKD, *args]), capsys=capsys)
    assert done.returncode == 2 and done.stderr.splitlines() == [message]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("where", ["/home/pi/.local/bin/trackd", "/root/venv/bin/trackd", "/tmp/venv/bin/trackd"])
def test_a_trackd_the_units_hardening_would_hide_is_refused(tmp_path, where, capsys):
    done = install(tmp_path, "--trackd", where, capsys=capsys)
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1
    assert f"trackd is at {where}, under /" in done.stderr and "which the unit hides from the daemon" in done.stderr
    assert "/opt/trackd" in done.stderr and list(tmp_path.iterdir()) == []


def test_this_installs_trackd_is_refused_when_its_python_lives_where_the_unit_hides_it(tmp_path, monkeypatch):
    script = tmp_path / "trackd"
    script.write_text("#!/home/pi/.pyenv/versions/3.11.7/bin/python3.11 -I\nimport sys\n")
    assert si.interpreter_of(str(script)) == "/home/pi/.pyenv/versions/3.11.7/bin/python3.11"
    assert si.interpreter_of(str(tmp_path / "absent")) is None
    monkeypatch.setattr(si, "interpreter_of", lambda path: "/home/pi/.pyenv/versions/3.11.7/bin/python3.11")
    with pytest.raises(si.UsageError, match=r"^its Python is at /home/pi/.pyenv/versions/3.11.7/bin/python3.11, under /home,"):
        si.check_trackd("/opt/trackd/bin/trackd", package_dir="/opt/trackd/lib/python3.11/site-packages/trackd")
    si.check_trackd("/opt/trackd/bin/trackd", package_dir=None)  # named with --trackd: taken as given


def test_on_the_running_system_it_needs_root(monkeypatch, capsys):
    monkeypatch.setattr("os.geteuid", lambda: 1000)
    assert main(["install-service", "--trackd", TRACKD]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "trackd: error: install-service writes /etc and runs systemctl: run it as root (sudo), "
        "or stage the files with --root DIR, or see them with --dry-run"]


def test_a_root_it_cannot_read_or_write_is_one_line(tmp_path, capsys):
    (tmp_path / "etc").write_text("a file where a folder must go")
    done = install(tmp_path, "--trackd", TRACKD, capsys=capsys)
    assert done.returncode == 1 and done.stderr.splitlines() == [
        f"trackd: error: cannot read {tmp_path}/etc/systemd/system/trackd.service: Not a directory"]
    (tmp_path / "etc").unlink()
    (tmp_path / "etc/systemd/system/.trackd.service.trackd-install").mkdir(parents=True)  # in the way of the write
    done = install(tmp_path, "--trackd", TRACKD, capsys=capsys)
    assert done.returncode == 1 and done.stderr.splitlines() == [
        f"trackd: error: cannot write {tmp_path}/etc/systemd/system/trackd.service: Is a directory"]


def test_the_wheel_ships_the_files_it_installs_and_a_checkout_links_them():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "trackd.data.service" in project["packages"] and project["package-data"]["trackd.data.service"] == ["*"]
    shipped = ROOT / "trackd" / "data" / "service"
    for f in si.FILES:
        source = INSTALLED[f.target.lstrip("/")]
        assert (shipped / f.source).resolve() == source.resolve(), f.source  # one truth: the checkout's file
        assert si.shipped(f.source) == source.read_text()
