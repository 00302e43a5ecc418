"""The emulation rig's Python side: spawn ``trackd-rig`` (firmware/rig/) and step it.

The rig runs the firmware's .elf on simavr's ATmega328P. Over a socketpair this module sends it
one request per step of emulated time (the sensors' inputs, and in ``uart="ctl"`` mode the bytes
for the UART) and gets back the pins, the servo pulses and the rig's counters. The layouts are
firmware/rig/rig.h's ``rig_req_t`` and ``rig_out_t``. :mod:`trackd.sim.mcu.rig_world` puts a world
on the other side.
"""

from __future__ import annotations

import glob
import os
import shutil
import socket
import struct
import subprocess
import tempfile
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from trackd.errors import InputError
from trackd.sim.mcu.elfsym import check_avr_elf

OP_STEP, OP_READ, OP_QUIT, OP_WATCHDOG = 1, 2, 3, 4
IN_IMU_OK, IN_ARM_OK = 1, 2
EV_TRIGGER, EV_CRASHED, EV_RESET = 1, 2, 4
F_CPU = 16_000_000
RAMEND = 0x8FF

_REQ = struct.Struct("<BBHII3hHHH7f")
_OUT = struct.Struct("<BBHQ8B6HIIIIIIIHH")

#: The MPU-6050's inputs (accel x y z in g, gyro x y z in °/s, °C) of a level part at rest.
_MPU_LEVEL = (0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 25.0)

#: Where ``make -C firmware/rig`` puts the rig, in a source checkout.
DEFAULT_RIG = Path(__file__).resolve().parents[3] / "firmware" / "rig" / "build" / "trackd-rig"


class RigError(InputError):
    """The rig cannot run: not built, simavr missing, a bad .elf, or the rig died."""


@dataclass(frozen=True, slots=True)
class Pins:
    """What the rig reads back after a step (registers of the emulated chip)."""

    events: int
    cycle: int
    ocr0a: int
    ocr0b: int
    tccr0a: int
    portd: int
    ddrd: int
    portb: int
    ddrb: int
    mcusr: int
    servo_us: tuple[int, ...]
    resets: int
    wdt_resets: int
    soft_resets: int
    uart_dropped: int
    uart_queued: int
    triggers: int
    lag_us: int
    sp_min: int
    twi_naks: int

    @property
    def time_s(self) -> float:
        return self.cycle / F_CPU

    @property
    def triggered(self) -> bool:
        return bool(self.events & EV_TRIGGER)

    @property
    def crashed(self) -> bool:
        return bool(self.events & EV_CRASHED)

    def _out(self, port: int, ddr: int, bit: int) -> bool:
        # A pin drives the TB6612FNG only as an output; an input floats (pulled low by the driver).
        return bool(ddr & port & (1 << bit))

    def motor_duty(self) -> tuple[int, int]:
        """Signed duty (−255..255) of the left and right tracks, as the TB6612FNG would apply it."""
        if not self._out(self.portb, self.ddrb, 2):  # STBY low: both bridges off
            return (0, 0)
        left = self._track(self.ocr0a, 0x80, 6, 7, 4)
        right = self._track(self.ocr0b, 0x20, 5, 2, 3)
        return (left, right)

    def _track(self, ocr: int, com1: int, pwm_bit: int, in1_bit: int, in2_bit: int) -> int:
        if not self.ddrd & (1 << pwm_bit):
            duty = 0
        elif self.tccr0a & com1:
            duty = ocr  # non-inverting fast PWM on OC0x
        else:
            duty = 255 if self.portd & (1 << pwm_bit) else 0  # the pin as plain GPIO
        in1 = self._out(self.portd, self.ddrd, in1_bit)
        in2 = self._out(self.portd, self.ddrd, in2_bit)
        if in1 and not in2:
            return duty
        if in2 and not in1:
            return -duty
        return 0  # short brake or coast: no drive either way

    def directions(self) -> tuple[tuple[bool, bool], tuple[bool, bool]]:
        """(IN1, IN2) of the left and the right bridge."""
        d, dd = self.portd, self.ddrd
        return ((self._out(d, dd, 7), self._out(d, dd, 4)), (self._out(d, dd, 2), self._out(d, dd, 3)))

    @property
    def led(self) -> bool:
        return self._out(self.portb, self.ddrb, 5)


_PIN_FIELDS = tuple(f.name for f in fields(Pins))


def find_rig(path: str | None = None) -> str:
    """The rig binary: ``path``, $TRACKD_RIG, or the checkout's build; one line if missing."""
    candidate = path or os.environ.get("TRACKD_RIG") or str(DEFAULT_RIG)
    if not os.access(candidate, os.X_OK):
        hint = "build it with: make -C firmware/rig (needs gcc and libsimavr-dev: apt-get install gcc libsimavr-dev)"
        raise RigError(f"{candidate}: no trackd-rig there; {hint}")
    return candidate


class Rig:
    """One running ``trackd-rig`` process and its control channel."""

    def __init__(self, elf: str, *, uart: str = "ctl", speed: str = "max", link: str | None = None,
                 rig: str | None = None) -> None:
        if uart not in ("ctl", "pty") or speed not in ("real", "max"):
            raise RigError(f"uart must be ctl or pty (got {uart!r}), speed real or max (got {speed!r})")
        check_avr_elf(elf)
        binary = find_rig(rig)
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        argv = [binary, "--ctl-fd", str(theirs.fileno()), "--uart", uart, "--speed", speed]
        if link:
            argv += ["--link", link]
        argv.append(elf)
        # stderr to a file, not a pipe: a chatty rig (TRACKD_RIG_TRACE) never blocks on it, and
        # its last line is there to report when it dies.
        self._stderr = tempfile.TemporaryFile()
        try:
            self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=self._stderr,
                                         pass_fds=(theirs.fileno(),))
        except OSError as e:
            raise RigError(f"{binary}: {e.strerror}; rebuild it with: make -C firmware/rig") from None
        theirs.close()
        self.sock = ours
        self.elf = elf
        assert self.proc.stdout is not None
        first = self.proc.stdout.readline().decode(errors="replace").strip()
        if not first:
            raise RigError(self._death())
        #: The pty's path in ``uart="pty"`` mode.
        self.pty = first if uart == "pty" else None
        self.pins: Pins | None = None
        #: Wall seconds spent in exchanges with the rig (simavr's emulation and the socket's
        #: round trips), and their count: what a bench weighs against the Python side.
        self.call_wall_s = 0.0
        self.calls = 0

    def _death(self) -> str:
        code = self.proc.wait(timeout=10)
        self._stderr.seek(0)
        err = self._stderr.read().decode(errors="replace").strip().splitlines()
        if err and "libsimavr" in err[-1]:
            return f"trackd-rig cannot load libsimavr ({err[-1]}); apt-get install libsimavr2"
        last = err[-1] if err else f"exit status {code}"
        return last if last.startswith("trackd-rig") else f"trackd-rig: {last}"

    def _call(self, op: int, *, flags: int = 0, step_us: int = 0, echo_us: int = 0,
              euler: tuple[int, int, int] = (0, 0, 0), addr: int = 0, length: int = 0,
              uart: bytes = b"", mpu: tuple[float, ...] = _MPU_LEVEL) -> tuple[Pins, bytes]:
        req = _REQ.pack(op, flags, len(uart), step_us, echo_us, *euler, addr, length, 0, *mpu)
        start = time.perf_counter()
        try:
            self.sock.sendall(req + uart)
            head = self._recv(_OUT.size)
        except OSError:
            raise RigError(self._death()) from None
        f = _OUT.unpack(head)
        data = self._recv(f[2]) if f[2] else b""
        self.call_wall_s += time.perf_counter() - start
        self.calls += 1
        values: tuple[Any, ...] = (f[1], f[3], *f[4:12], tuple(f[12:18]), *f[18:])
        pins = Pins(**dict(zip(_PIN_FIELDS, values, strict=True)))
        return pins, data

    def _recv(self, n: int) -> bytes:
        buf = bytearray()
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise RigError(self._death())
            buf += chunk
        return bytes(buf)

    def step(self, step_us: int, *, uart: bytes = b"", echo_us: int = 0,
             euler: tuple[int, int, int] = (0, 0, 0), imu_ok: bool = True, arm_ok: bool = True,
             mpu: tuple[float, ...] = _MPU_LEVEL) -> tuple[Pins, bytes]:
        """Run up to ``step_us`` of emulated time; returns the pins and the UART's output (ctl mode).

        ``euler`` feeds the BNO055's registers, ``mpu`` the MPU-6050's (accel x, y, z in g, gyro
        x, y, z in °/s, temperature in °C); both parts are on the bus, each build reads its own.
        """
        flags = (IN_IMU_OK if imu_ok else 0) | (IN_ARM_OK if arm_ok else 0)
        pins, data = self._call(OP_STEP, flags=flags, step_us=step_us, echo_us=echo_us, euler=euler, uart=uart,
                                mpu=mpu)
        self.pins = pins
        return pins, data

    def watchdog_reset(self) -> Pins:
        """Reset the chip as its watchdog does when it times out (MCUSR.WDRF set)."""
        pins, _ = self._call(OP_WATCHDOG)
        self.pins = pins
        return pins

    def read(self, addr: int, length: int) -> bytes:
        """``length`` bytes of the chip's data space (registers, I/O, RAM) at ``addr``."""
        return self._call(OP_READ, addr=addr, length=length)[1]

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.sock.sendall(_REQ.pack(OP_QUIT, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, *_MPU_LEVEL))
            except OSError:
                pass
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.sock.close()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self._stderr.close()

    def log_text(self) -> str:
        """What the rig wrote on stderr so far (TRACKD_RIG_TRACE=1 traces the TWI bus there)."""
        self._stderr.seek(0)
        return self._stderr.read().decode(errors="replace")


def have_tools() -> list[str]:
    """What is missing to build and run the rig, one line each (apt package named)."""
    missing = []
    if not shutil.which("make"):
        missing.append("make missing: apt-get install make")
    if not shutil.which("gcc"):
        missing.append("gcc missing: apt-get install gcc")
    if not os.path.exists("/usr/include/simavr/sim_avr.h"):
        missing.append("simavr headers missing (/usr/include/simavr/sim_avr.h): apt-get install libsimavr-dev")
    if not glob.glob("/usr/lib/*/libsimavr.so") and not glob.glob("/usr/lib/libsimavr.so"):
        missing.append("libsimavr missing (/usr/lib/*/libsimavr.so): apt-get install libsimavr-dev")
    if not shutil.which("avr-gcc"):
        missing.append("avr-gcc missing: apt-get install gcc-avr avr-libc")
    return missing
