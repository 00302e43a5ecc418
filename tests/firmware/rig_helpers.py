"""The emulation rig for the tests: built once, then the real firmware talked to in emulated time.

The UART goes through the control channel (``uart="ctl"``), so every byte enters the emulated
USART at a known cycle and every answer is stamped with the step it came out in: timings are
emulated, never wall-clock.
"""

from __future__ import annotations

import fcntl
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from trackd.mcu import wire as p
from trackd.sim.mcu.rig import have_tools
from trackd.sim.mcu.rig_fuzz import FW_STATS
from trackd.sim.mcu.rig_world import FirmwareRig
from trackd.sim.mcu.world import StationaryWorld

ROOT = Path(__file__).resolve().parents[2]
RIG_DIR = ROOT / "firmware" / "rig"
RIG = RIG_DIR / "build" / "trackd-rig"
#: One UART frame (start, 8 data, stop) at U2X0=1, UBRR0=16: 10 * 8 * 17 cycles at 16 MHz.
BYTE_S = 10 * 8 * 17 / 16e6



def build_rig() -> Path:
    """``make -C firmware/rig`` under a lock; a missing tool fails with the package to install."""
    missing = [m for m in have_tools() if "avr-gcc" not in m]
    if missing:
        pytest.fail(missing[0], pytrace=False)
    (RIG_DIR / "build").mkdir(exist_ok=True)
    with open(RIG_DIR / "build" / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        proc = subprocess.run(["make", "-C", str(RIG_DIR)], capture_output=True, text=True)
    if proc.returncode != 0:
        tail = (proc.stdout + proc.stderr).strip().splitlines()[-10:]
        pytest.fail("make -C firmware/rig failed:\n" + "\n".join(tail), pytrace=False)
    return RIG


@pytest.fixture(scope="session")
def rig_binary() -> Path:
    return build_rig()


@dataclass
class Received:
    t: float
    message: p.Message


@dataclass
class FirmwareSession:
    """A host's end of the link, written by hand: frames in, messages out, all on emulated time."""

    bridge: FirmwareRig
    encoder: p.FrameEncoder = field(default_factory=p.FrameEncoder)
    stream: p.MessageStream = field(default_factory=lambda: p.MessageStream(to_mcu=False))
    received: list[Received] = field(default_factory=list)
    #: Emulated time at which the last byte of the last frame sent has entered the USART.
    sent_at: float = 0.0

    @property
    def now(self) -> float:
        return self.bridge.time_s

    def send(self, *messages: p.Message, raw: bytes = b"") -> None:
        data = raw + b"".join(self.encoder.encode(m) for m in messages)
        self.sent_at = self.now + len(data) * BYTE_S
        self._take(self.bridge.step(data))

    def run(self, seconds: float) -> None:
        end = self.now + seconds
        while self.now < end - 1e-9:
            self._take(self.bridge.step())

    def run_until(self, condition, limit_s: float) -> float:
        """Steps until ``condition()`` holds; its emulated time. Fails after ``limit_s``."""
        end = self.now + limit_s
        while not condition():
            if self.now >= end:
                raise AssertionError(f"not reached within {limit_s} s of emulated time")
            self._take(self.bridge.step())
        return self.now

    def _take(self, data: bytes) -> None:
        for _, message in self.stream.feed(data):
            self.received.append(Received(self.now, message))

    def of(self, kind: type, since: float = 0.0) -> list[Received]:
        return [r for r in self.received if isinstance(r.message, kind) and r.t >= since]

    def handshake(self) -> p.HelloAck:
        start = self.now
        self.send(p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH))
        self.run_until(lambda: bool(self.of(p.HelloAck, start)), 0.5)
        ack = self.of(p.HelloAck, start)[-1].message
        assert isinstance(ack, p.HelloAck)
        return ack

    def stats(self) -> dict[str, int]:
        return self.bridge.fw_stats(FW_STATS)


def open_session(elf: Path, world: StationaryWorld | None = None, *, rig: Path | None = None,
                 step_us: int = 1000) -> FirmwareSession:
    bridge = FirmwareRig(world or StationaryWorld(), str(elf), uart="ctl", speed="max", step_us=step_us,
                         rig=str(rig) if rig else None)
    session = FirmwareSession(bridge)
    session.run(0.05)  # boot
    return session
