"""The firmware's build: its budget check fails the build, and a missing tool fails the tests
with one line that names the Debian package."""

from __future__ import annotations

import subprocess

import pytest

from . import conftest


def make_size(**variables: int) -> subprocess.CompletedProcess:
    args = [f"{k}={v}" for k, v in variables.items()]
    return subprocess.run(["make", "-C", str(conftest.FIRMWARE), "size", *args], capture_output=True, text=True)


def test_the_build_prints_the_budget_with_headroom(firmware_elf):
    proc = make_size()
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "text" in proc.stdout and "flash:" in proc.stdout and "stack reserve" in proc.stdout


def test_the_build_fails_when_flash_or_ram_leave_under_25_percent(firmware_elf):
    ram = make_size(STACK_RESERVE=1400)
    assert ram.returncode != 0 and "error: RAM (static + stack reserve) leaves under 25% headroom" in ram.stdout
    flash = make_size(FLASH_BYTES=8192)
    assert flash.returncode != 0 and "error: flash leaves under 25% headroom" in flash.stdout


def test_a_missing_tool_fails_with_one_line_naming_its_package(monkeypatch):
    monkeypatch.setattr(conftest.shutil, "which", lambda tool: None if tool == "avr-gcc" else "/usr/bin/" + tool)
    with pytest.raises(pytest.fail.Exception) as failed:
        conftest.require_tools(conftest.AVR_TOOLS)
    message = str(failed.value)
    assert message == "avr-gcc not found on PATH: install it with `apt-get install gcc-avr`"
    assert "\n" not in message
