"""Fault injection for the simulated MCU: what a Bluetooth serial link does to bytes.

Seeded, so a failing run repeats. Byte-level faults (drops, bit flips, garbage) are decided
here; stalls and disconnects are scheduled here and carried out by the pty server.
"""

from __future__ import annotations

import random
from dataclasses import dataclass

from trackd.config.settings import setting


@dataclass
class FaultSettings:
    #: Probability that an outgoing frame is lost whole.
    drop_rate: float = setting(0.0, ge=0, le=1)
    #: Probability, per byte in either direction, of one flipped bit.
    flip_rate: float = setting(0.0, ge=0, le=1)
    #: Mean bursts of random bytes per second on the MCU → host direction.
    garbage_per_s: float = setting(0.0, ge=0, le=100)
    garbage_max_bytes: int = setting(64, ge=1, le=4096)
    #: Every this many seconds (0: never) the MCU stops answering for ``stall_s``.
    stall_every_s: float = setting(0.0, ge=0)
    stall_s: float = setting(0.5, gt=0, le=60)
    #: Every this many seconds (0: never) the device vanishes for ``disconnect_s``.
    disconnect_every_s: float = setting(0.0, ge=0)
    disconnect_s: float = setting(1.0, gt=0, le=60)
    seed: int = 0

    @property
    def any(self) -> bool:
        return any((self.drop_rate, self.flip_rate, self.garbage_per_s, self.stall_every_s, self.disconnect_every_s))


class FaultInjector:
    def __init__(self, settings: FaultSettings | None = None, now: float = 0.0) -> None:
        self.settings = settings or FaultSettings()
        self.rng = random.Random(self.settings.seed)
        self.counters = {"frames_dropped": 0, "bits_flipped": 0, "garbage_bursts": 0, "stalls": 0, "disconnects": 0}
        s = self.settings
        self._next_garbage = self._after(now, 1 / s.garbage_per_s) if s.garbage_per_s else None
        self.next_stall = now + s.stall_every_s if s.stall_every_s else None
        self.next_disconnect = now + s.disconnect_every_s if s.disconnect_every_s else None

    def outgoing(self, frame: bytes) -> bytes:
        if self.settings.drop_rate and self.rng.random() < self.settings.drop_rate:
            self.counters["frames_dropped"] += 1
            return b""
        return self._flip(frame)

    def incoming(self, data: bytes) -> bytes:
        return self._flip(data)

    def garbage(self, now: float) -> bytes:
        """Random bytes due by ``now`` (often none)."""
        if self._next_garbage is None or now < self._next_garbage:
            return b""
        self._next_garbage = self._after(now, 1 / self.settings.garbage_per_s)
        self.counters["garbage_bursts"] += 1
        n = self.rng.randint(1, self.settings.garbage_max_bytes)
        return self.rng.randbytes(n)

    def stall_due(self, now: float) -> bool:
        if self.next_stall is None or now < self.next_stall:
            return False
        self.next_stall = now + self.settings.stall_s + self.settings.stall_every_s
        self.counters["stalls"] += 1
        return True

    def disconnect_due(self, now: float) -> bool:
        if self.next_disconnect is None or now < self.next_disconnect:
            return False
        self.next_disconnect = now + self.settings.disconnect_s + self.settings.disconnect_every_s
        self.counters["disconnects"] += 1
        return True

    def _flip(self, data: bytes) -> bytes:
        rate = self.settings.flip_rate
        if not rate or not data:
            return data
        out = bytearray(data)
        # Draw the number of flips instead of one coin per byte: same distribution, far cheaper.
        for _ in range(_binomial(self.rng, len(out), rate)):
            out[self.rng.randrange(len(out))] ^= 1 << self.rng.randrange(8)
            self.counters["bits_flipped"] += 1
        return bytes(out)

    def _after(self, now: float, mean: float) -> float:
        return now + self.rng.expovariate(1 / mean)


def _binomial(rng: random.Random, n: int, p: float) -> int:
    if p >= 1:
        return n
    return sum(1 for _ in range(n) if rng.random() < p) if n * p > 0.05 or n < 8 else int(rng.random() < n * p)
