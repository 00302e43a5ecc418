"""Builds the firmware once per test session: the AVR .elf for the emulation rig, and the host
library (the same codec and state machine, built with the host compiler) for the host tests.

A missing tool is a failure with one line naming it and its Debian package, never a skip: the
CI installs them, so their absence is a broken machine, not an optional feature.
"""

from __future__ import annotations

import ctypes
import fcntl
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / "firmware"
BUILD = FIRMWARE / "build"
ELF = BUILD / "trackd-fw.elf"
HOST_LIB = BUILD / "host" / "libtrackdfw.so"

#: tool -> the Debian package that provides it
AVR_TOOLS = {"make": "make", "avr-gcc": "gcc-avr", "avr-size": "binutils-avr", "avr-objcopy": "binutils-avr"}
HOST_TOOLS = {"make": "make", "cc": "gcc"}


def require_tools(tools: dict[str, str]) -> None:
    """Fail (not skip) with one line naming the first missing tool and its apt package."""
    for tool, package in tools.items():
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} not found on PATH: install it with `apt-get install {package}`", pytrace=False)
    if "avr-gcc" in tools and not Path("/usr/lib/avr/include/avr/io.h").exists():
        pytest.fail("avr-libc headers not found (/usr/lib/avr/include/avr/io.h): install it with "
                    "`apt-get install avr-libc`", pytrace=False)


def run_make(*targets: str) -> None:
    """``make -C firmware`` under a lock, so parallel test processes never build over each other."""
    BUILD.mkdir(exist_ok=True)
    with open(BUILD / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        proc = subprocess.run(["make", "-C", str(FIRMWARE), *targets], capture_output=True, text=True)
    if proc.returncode != 0:
        tail = (proc.stdout + proc.stderr).strip().splitlines()[-15:]
        pytest.fail(f"make -C firmware {' '.join(targets)} failed (exit {proc.returncode}):\n" + "\n".join(tail),
                    pytrace=False)


@pytest.fixture(scope="session")
def firmware_elf() -> Path:
    """firmware/build/trackd-fw.elf, freshly built by ``make -C firmware`` (budget check included)."""
    require_tools(AVR_TOOLS)
    run_make()
    return ELF


@pytest.fixture(scope="session")
def host_lib() -> ctypes.CDLL:
    """firmware/build/host/libtrackdfw.so, built by ``make -C firmware host`` and loaded."""
    require_tools(HOST_TOOLS)
    run_make("host")
    return ctypes.CDLL(str(HOST_LIB))
