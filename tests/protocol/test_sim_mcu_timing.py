"""trackd's simulated MCU (trackd.sim.mcu.sim) does what the firmware does where an independent
implementation of docs/protocol.md found them apart: Heartbeats never more than 200 ms apart
though its ticks come late, the at-once Heartbeat when a session opens, and fault 3 for an
oversize frame that arrives in one read with a valid one. Driven on a clock of its own, through
its real pty."""

from __future__ import annotations

import os
import random
import select

import pytest

from trackd.mcu import wire as p
from trackd.sim.mcu.sim import SimulatedMcu
from trackd.sim.mcu.world import StationaryWorld


class Bench:
    def __init__(self) -> None:
        self.t = 0.0
        self.mcu = SimulatedMcu(StationaryWorld(), clock=lambda: self.t)
        path = self.mcu.open()
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        self.encoder = p.FrameEncoder()
        self.stream = p.MessageStream(to_mcu=False)
        #: (time, messages of one read), in the order the host reads them.
        self.reads: list[tuple[float, list[p.Message]]] = []

    def send(self, data: bytes) -> None:
        os.write(self.fd, data)
        assert select.select([self.mcu._master], [], [], 2.0)[0], "the pty never handed the bytes over"
        self.mcu._on_readable()  # what the event loop does when the pty is readable
        self._read()

    def tick(self, dt: float) -> None:
        self.t += dt
        self.mcu._tick(self.t)
        self._read()

    def _read(self) -> None:
        try:
            data = os.read(self.fd, 65536)
        except BlockingIOError:
            return
        messages = [m for _, m in self.stream.feed(data)]
        if messages:
            self.reads.append((self.t, messages))

    def drain(self) -> list[p.Message]:
        """Everything the MCU has written, without a tick (a pty hands bytes over a little later)."""
        out = []
        while select.select([self.fd], [], [], 0.2)[0]:
            out += [m for _, m in self.stream.feed(os.read(self.fd, 65536))]
        if out:
            self.reads.append((self.t, out))
        return out

    def of(self, kind: type) -> list[tuple[float, p.Message]]:
        return [(t, m) for t, ms in self.reads for m in ms if isinstance(m, kind)]

    def close(self) -> None:
        os.close(self.fd)
        self.mcu.close()


@pytest.fixture
def bench():
    b = Bench()
    yield b
    b.close()


def test_heartbeats_are_never_more_than_200_ms_apart_though_ticks_come_late(bench):
    bench.send(bench.encoder.encode(p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)))
    rng = random.Random(5)
    next_beat = 0.0
    while bench.t < 10.0:
        # 5 ms steps, each up to 15 ms late: a loaded machine's event loop.
        bench.tick(bench.mcu.step_s + rng.uniform(0.0, 0.015))
        if bench.t >= next_beat:
            bench.send(bench.encoder.encode(p.HostHeartbeat(int(bench.t * 1000))))
            next_beat += 0.25
    bench.drain()
    # Their own t_ms: when the MCU sent them (a pty's hand-over adds its own delay to reading).
    beats = [m.t_ms for _, m in bench.of(p.Heartbeat)]
    gaps = [b - a for a, b in zip(beats, beats[1:])]
    assert len(beats) >= 50 and max(gaps) <= 200, max(gaps)


@pytest.mark.parametrize("in_session", [False, True])
def test_a_session_opening_is_followed_by_a_heartbeat_in_the_same_read(bench, in_session):
    hello = p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)
    if in_session:
        bench.send(bench.encoder.encode(hello))
        for _ in range(20):
            bench.tick(0.005)
    bench.tick(0.001)
    bench.drain()
    bench.reads.clear()
    bench.send(bench.encoder.encode(hello))
    first = [m for _, ms in bench.reads for m in ms] + bench.drain()  # no tick since the Hello: what its own read answered
    assert [type(m) for m in first[:2]] == [p.HelloAck, p.Heartbeat], first
    assert first[1].state == p.MCU_RUNNING


@pytest.mark.parametrize("valid_first", [True, False])
def test_an_oversize_frame_read_with_a_valid_one_is_fault_3(bench, valid_first):
    bench.send(bench.encoder.encode(p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)))
    bench.tick(0.005)
    valid, oversize = bench.encoder.encode(p.HostHeartbeat(1)), b"\x01" * 60 + b"\x00"
    bench.send(valid + oversize if valid_first else oversize + valid)
    bench.drain()
    faults = [m for _, m in bench.of(p.FaultReport)]
    assert [f.code for f in faults] == [p.FAULT_RX_OVERFLOW]
    beats = [m for _, m in bench.of(p.Heartbeat)]
    # Valid last, the bit is cleared again at once, as the firmware does; oversize last, it stays.
    assert beats[-1].faults == (0 if not valid_first else 1 << (p.FAULT_RX_OVERFLOW - 1)), beats
