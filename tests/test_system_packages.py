"""`make test` on a machine without the Debian packages its tests need: it installs them when it
may, or stops at once with one line naming the apt-get command (.ci/system-packages)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / ".ci" / "system-packages"


def shim(folder: Path, name: str, body: str) -> None:
    path = folder / name
    path.write_text(f"#!/bin/sh\n{body}\n")
    path.chmod(0o755)


def run_with(folder: Path) -> subprocess.CompletedProcess:
    bash = subprocess.run(["sh", "-c", "command -v bash"], capture_output=True, text=True).stdout.strip()
    return subprocess.run([bash, str(SCRIPT)], capture_output=True, text=True, timeout=30,
                          env={"PATH": str(folder), "HOME": str(folder)})


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Debian's packages")
def test_a_user_who_may_not_install_gets_one_line_naming_the_command(tmp_path):
    shim(tmp_path, "id", "echo 1000")  # not root, and no sudo on PATH
    out = run_with(tmp_path)
    assert out.returncode == 1
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith("the tests need Debian packages this machine lacks; install them as root: sudo apt-get install -y ")
    for package in ("tmux", "gcc-avr", "simavr", "chromium-driver", "systemd"):
        assert package in lines[0].split()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Debian's packages")
def test_root_installs_what_is_missing_and_a_failed_install_is_one_line(tmp_path):
    shim(tmp_path, "id", "echo 0")
    log = tmp_path / "apt.log"
    shim(tmp_path, "apt-get", f'echo "$@" >> {log}; [ "$1" = update ] || exit 100')
    out = run_with(tmp_path)
    assert out.returncode == 1
    calls = log.read_text().splitlines()
    assert calls[0] == "update -qq" and calls[1].startswith("install -y -qq ") and "tmux" in calls[1]
    assert out.stderr.strip().splitlines()[-1].startswith("could not install ")
    assert "sudo apt-get install -y " in out.stderr


def test_ci_and_make_test_share_the_one_list():
    assert "system-packages" in (ROOT / "Makefile").read_text().split("\ntest:", 1)[1].split("\n\n", 1)[0]
    assert "make test" in (ROOT / ".ci" / "run").read_text() and "make lint" in (ROOT / ".ci" / "run").read_text()
    assert "apt-get" not in (ROOT / ".ci" / "run").read_text()
