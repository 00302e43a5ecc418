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
#: The BNO055 build (``make -C firmware IMU=bno055``); the default build reads an MPU-6050.
ELF_BNO055 = BUILD / "bno055" / "trackd-fw.elf"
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
    """firmware/build/trackd-fw.elf (the MPU-6050 build), freshly built by ``make -C firmware``
    (budget check included)."""
    require_tools(AVR_TOOLS)
    run_make()
    return ELF


@pytest.fixture(scope="session")
def firmware_elf_bno055() -> Path:
    """firmware/build/bno055/trackd-fw.elf: the build for a BNO055, budget check included."""
    require_tools(AVR_TOOLS)
    run_make("IMU=bno055")
    return ELF_BNO055


@pytest.fixture(scope="session")
def host_lib() -> ctypes.CDLL:
    """firmware/build/host/libtrackdfw.so, built by ``make -C firmware host`` and loaded."""
    require_tools(HOST_TOOLS)
    run_make("host")
    return ctypes.CDLL(str(HOST_LIB))


# -- the host build, driven on virtual time ------------------------------------------------------

STATS_H = FIRMWARE / "src" / "stats.h"


def stats_fields() -> list[str]:
    """The fw_stats field names, in order, read from firmware/src/stats.h (so they cannot drift)."""
    import re

    body = STATS_H.read_text(encoding="utf-8").split("struct fw_stats {", 1)[1].split("};", 1)[0]
    return re.findall(r"^\s*uint32_t (\w+);", body, re.M)


class HostFirmware:
    """The firmware's codec and state machine (libtrackdfw.so), with trackd's decoder on its output."""

    def __init__(self, lib: ctypes.CDLL) -> None:
        from trackd.mcu import wire

        self.lib = lib
        self.wire = wire
        fields = stats_fields()
        self._stats_type = type("FwStats", (ctypes.Structure,), {"_fields_": [(f, ctypes.c_uint32) for f in fields]})
        lib.host_stats.restype = ctypes.POINTER(self._stats_type)
        assert ctypes.sizeof(self._stats_type) == lib.host_stats_size(), "stats.h is not all uint32_t fields"
        lib.host_motor.restype = ctypes.c_int16
        lib.host_servo.restype = ctypes.c_uint16
        lib.host_pwm_duty.restype = ctypes.c_uint8
        lib.host_pwm_duty.argtypes = [ctypes.c_int16]
        lib.host_set_imu.argtypes = [ctypes.c_uint8, ctypes.c_int16, ctypes.c_int16, ctypes.c_int16]
        lib.host_set_sonar.argtypes = [ctypes.c_uint8, ctypes.c_uint16]
        lib.host_feed.argtypes = [ctypes.c_char_p, ctypes.c_uint32, ctypes.c_uint32]
        lib.fw_poll.argtypes = [ctypes.c_uint32]
        lib.fw_state.restype = ctypes.c_uint8
        lib.fw_faults.restype = ctypes.c_uint16
        lib.fw_arm_primitive.restype = ctypes.c_int8
        lib.fw_rx_errors.restype = ctypes.c_uint16
        self.encoder = wire.FrameEncoder()
        self.reset(0)

    def reset(self, now: int = 0) -> None:
        self.lib.host_reset(ctypes.c_uint32(now))
        self.stream = self.wire.MessageStream(to_mcu=False)
        self.encoder = self.wire.FrameEncoder()

    def feed(self, data: bytes, now: int) -> list:
        self.lib.host_feed(data, len(data), now)
        return self.take()

    def send(self, message, now: int) -> list:
        return self.feed(self.encoder.encode(message), now)

    def poll(self, now: int) -> list:
        self.lib.fw_poll(now)
        return self.take()

    def run(self, start: int, end: int, step: int = 1) -> list[tuple[int, object]]:
        """Poll every `step` ms from start to end inclusive; (time, message) for what came out."""
        out = []
        for t in range(start, end + 1, step):
            out += [(t, m) for m in self.poll(t)]
        return out

    def take_bytes(self) -> bytes:
        buf = ctypes.create_string_buffer(65536)
        n = self.lib.host_tx_take(buf, len(buf))
        return buf.raw[:n]

    def take(self) -> list:
        data = self.take_bytes()
        messages = [m for _, m in self.stream.feed(data)]
        assert self.stream.discarded() == 0, f"the firmware sent a frame trackd cannot read: {data.hex(' ')}"
        return messages

    def stats(self) -> dict[str, int]:
        s = self.lib.host_stats().contents
        return {name: getattr(s, name) for name, _ in s._fields_}

    @property
    def state(self) -> int:
        return self.lib.fw_state()

    @property
    def faults(self) -> int:
        return self.lib.fw_faults()

    @property
    def motors(self) -> tuple[int, int]:
        return self.lib.host_motor(0), self.lib.host_motor(1)

    def handshake(self, now: int = 0) -> list:
        out = self.send(self.wire.Hello(self.wire.PROTOCOL_VERSION, self.wire.SCHEMA_HASH), now)
        assert out and out[0].result == self.wire.HELLO_ACCEPTED
        return out


@pytest.fixture
def mcu(host_lib: ctypes.CDLL) -> HostFirmware:
    """A fresh firmware state machine at t = 0 ms, AWAITING_HELLO."""
    return HostFirmware(host_lib)
