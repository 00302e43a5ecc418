"""The firmware's build: its budget check fails the build, and a missing tool fails the tests
with one line that names the Debian package."""

from __future__ import annotations

import re
import subprocess

import pytest

from . import conftest


def make_size(**variables: int | str) -> subprocess.CompletedProcess:
    args = [f"{k}={v}" for k, v in variables.items()]
    return subprocess.run(["make", "-C", str(conftest.FIRMWARE), "size", *args], capture_output=True, text=True)


def budget(stdout: str) -> tuple[int, int]:
    """(flash bytes, RAM bytes with the stack reserve) from the budget lines ``make size`` prints."""
    flash = re.search(r"^flash: (\d+) of 32768 bytes", stdout, re.M)
    ram = re.search(r"^ram: \d+ static \+ \d+ stack reserve = (\d+) of 2048 bytes", stdout, re.M)
    assert flash and ram, stdout
    return int(flash.group(1)), int(ram.group(1))


@pytest.mark.parametrize("imu", ["mpu6050", "bno055"])
def test_each_imus_build_prints_its_budget_with_25_percent_headroom(firmware_elf, firmware_elf_bno055, imu):
    proc = make_size(IMU=imu)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "text" in proc.stdout and f"imu: {imu}" in proc.stdout and "stack reserve" in proc.stdout
    flash, ram = budget(proc.stdout)
    assert flash <= 32768 * 3 // 4 and ram <= 2048 * 3 // 4


def test_the_default_build_is_the_mpu6050_and_an_unknown_imu_is_one_line(firmware_elf):
    assert "imu: mpu6050" in make_size().stdout
    proc = make_size(IMU="mpu9250")
    assert proc.returncode != 0
    assert "IMU=mpu9250 is not a supported IMU; use IMU=mpu6050 (the default) or IMU=bno055" in proc.stderr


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
