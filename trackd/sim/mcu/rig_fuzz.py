"""Fuzzing the firmware's UART in the rig: bad input at the line's full rate, then a check-up.

The input mixes random bytes, truncated and oversize frames, CRC-valid frames with odd fields
(unknown ids, wrong versions and sizes, out-of-range values, messages for the host) and floods
of valid commands. The same bytes go through :class:`trackd.mcu.wire.MessageStream`, the
spec's reading of them, so the firmware's ``fw_stats`` can be checked frame for frame.
"""

from __future__ import annotations

import random
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field

from trackd.mcu import wire as p
from trackd.mcu.cobs import cobs_decode, cobs_encode
from trackd.sim.mcu.rig_world import FirmwareRig

#: fw_stats in firmware/src/stats.h's order (uint32 each).
FW_STATS = ("frames_ok", "frames_oversize", "frames_bad_cobs", "frames_bad_len", "frames_bad_crc",
            "frames_bad_version", "frames_unknown", "frames_bad_size", "frames_wrong_dir", "frames_ignored",
            "commands_rejected", "bytes_dropped", "uart_overruns", "tx_dropped", "sessions", "wdt_resets")
#: Each firmware discard counter and the wire module's counter for the same reason.
DISCARD_PAIRS = (("frames_oversize", "oversize"), ("frames_bad_cobs", "cobs_errors"),
                 ("frames_bad_len", "length_errors"), ("frames_bad_crc", "crc_errors"),
                 ("frames_bad_version", "bad_version"), ("frames_unknown", "unknown_messages"),
                 ("frames_bad_size", "malformed"), ("frames_wrong_dir", "wrong_direction"))


def fuzz_items(seed: int, hellos: bool = True) -> Iterator[bytes]:
    """Endless chunks of hostile input, each ending on a frame delimiter or not, at random.

    Without ``hellos`` no session ever opens, so the firmware answers nothing: the input alone.
    """
    rng = random.Random(seed)
    enc = p.FrameEncoder()
    while True:
        kind = rng.random()
        if kind < 0.20:  # random bytes, delimiters wherever they fall
            yield bytes(rng.randrange(256) for _ in range(rng.randint(1, 60)))
        elif kind < 0.30:  # a frame cut short, sometimes closed by a delimiter
            frame = enc.encode(p.MotorCommand(rng.randint(-1000, 1000), rng.randint(-1000, 1000)))
            cut = frame[: rng.randint(1, len(frame) - 1)]
            yield cut + (b"\x00" if rng.random() < 0.5 else b"")
        elif kind < 0.35:  # oversize: no delimiter for far longer than the longest frame
            yield bytes(rng.randint(1, 255) for _ in range(rng.randint(56, 200))) + b"\x00"
        elif kind < 0.65:  # CRC-valid frames with odd fields
            yield _odd_frame(rng, enc)
        elif kind < 0.70 and hellos:  # a Hello, now and then, so sessions come and go
            yield enc.encode(p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH if rng.random() < 0.8 else rng.getrandbits(32)))
        elif kind >= 0.70:  # a flood of valid commands, back to back
            yield b"".join(enc.encode(_command(rng)) for _ in range(rng.randint(1, 20)))


def _command(rng: random.Random) -> p.Message:
    r = rng.random()
    if r < 0.6:
        return p.MotorCommand(rng.randint(-1000, 1000), rng.randint(-1000, 1000))
    if r < 0.8:
        return p.ArmPrimitiveCommand(rng.randrange(5))
    if r < 0.9:
        return p.HostHeartbeat(rng.getrandbits(32))
    return p.SafeStop(rng.getrandbits(8))


def _odd_frame(rng: random.Random, enc: p.FrameEncoder) -> bytes:
    r = rng.random()
    seq = rng.randrange(256)
    if r < 0.1:  # a valid frame with one bit flipped before stuffing: its CRC fails
        msg = _command(rng)
        raw = bytearray(cobs_decode(p.encode_frame(msg.ID, seq, msg.payload())[:-1]))
        raw[rng.randrange(len(raw))] ^= 1 << rng.randrange(8)
        return cobs_encode(bytes(raw)) + b"\x00"
    if r < 0.25:  # any id, any payload
        return p.encode_frame(rng.randrange(256), seq, bytes(rng.randrange(256) for _ in range(rng.randint(0, 48))))
    if r < 0.4:  # a known message at another version
        msg = _command(rng)
        return p.encode_frame(msg.ID, seq, msg.payload(), version=rng.choice((0, 2, 255)))
    if r < 0.55:  # a known id, the wrong payload size
        msg = _command(rng)
        payload = msg.payload()
        payload = payload[:-1] if payload and rng.random() < 0.5 else payload + b"\x00"
        return p.encode_frame(msg.ID, seq, payload)
    if r < 0.75:  # values out of range
        which = rng.randrange(3)
        if which == 0:
            payload = struct.pack("<hh", rng.choice((-32768, -1001, 1001, 32767)), rng.randint(-32768, 32767))
            return p.encode_frame(p.MotorCommand.ID, seq, payload)
        if which == 1:
            return p.encode_frame(p.ArmPrimitiveCommand.ID, seq, bytes([rng.randint(5, 255)]))
        joints = [rng.randint(0, 65535) for _ in range(6)] + [rng.choice((0, 60001, 65535))]
        return p.encode_frame(p.ArmJointsCommand.ID, seq, struct.pack("<7H", *joints))
    # a message for the host, sent to the MCU
    return p.encode_frame(p.Heartbeat.ID, seq, p.Heartbeat(rng.getrandbits(32), 1, 0, 0).payload())


@dataclass
class FuzzResult:
    frames: int = 0
    bytes: int = 0
    emulated_s: float = 0.0
    expected: dict[str, int] = field(default_factory=dict)
    got: dict[str, int] = field(default_factory=dict)
    resets: int = 0
    wdt_resets: int = 0
    soft_resets: int = 0
    uart_dropped: int = 0

    @property
    def counted(self) -> int:
        """Frames the firmware counted, valid or discarded for any reason."""
        return sum(self.got[k] for k in self.expected)

    def mismatches(self) -> list[str]:
        """Where the firmware's counts differ from the spec's reading of the same bytes."""
        return [f"{k}: firmware {self.got.get(k)} != spec {v}" for k, v in self.expected.items() if self.got.get(k) != v]

    def misfiled(self) -> int:
        """Frames counted under another reason than the spec's (a lost byte changes a frame)."""
        return sum(abs(self.got[k] - v) for k, v in self.expected.items()) // 2


def run_fuzz(bridge: FirmwareRig, frames: int, seed: int = 0, backlog: int = 256, hellos: bool = True) -> FuzzResult:
    """Feed at least ``frames`` frames at the line's full rate; the counters, spec and firmware."""
    spec = p.MessageStream(to_mcu=True)
    before = bridge.fw_stats(FW_STATS)
    start = bridge.time_s
    items = fuzz_items(seed, hellos)
    result = FuzzResult()
    pending = bytearray()
    counted = 0
    while counted < frames:
        while len(pending) < backlog:
            pending += next(items)
        # Top the UART's queue up so the line never idles: a flood from start to end.
        queued = bridge.pins.uart_queued if bridge.pins else 0
        take = max(0, backlog - queued)
        chunk, pending = bytes(pending[:take]), pending[take:]
        spec.feed(chunk)
        c = spec.all_counters()
        counted = c["frames"] + sum(c[k] for k in ("oversize", "cobs_errors", "length_errors", "crc_errors"))
        result.bytes += len(chunk)
        bridge.step(chunk)
    # Close whatever frame is open, let the line drain and the firmware catch up.
    spec.feed(b"\x00")
    bridge.step(b"\x00")
    while bridge.pins is not None and bridge.pins.uart_queued:
        bridge.step()
    bridge.run_for(0.02)
    after = bridge.fw_stats(FW_STATS)
    c = spec.all_counters()
    result.frames = c["frames"] + sum(c[k] for k in ("oversize", "cobs_errors", "length_errors", "crc_errors"))
    ok = c["frames"] - sum(c[k] for k in ("bad_version", "unknown_messages", "malformed", "wrong_direction"))
    result.expected = {"frames_ok": ok, **{fw: c[w] for fw, w in DISCARD_PAIRS}}
    result.got = {k: after[k] - before[k] for k in (*result.expected, "bytes_dropped", "uart_overruns")}
    result.emulated_s = bridge.time_s - start
    pins = bridge.pins
    assert pins is not None
    result.resets, result.wdt_resets, result.soft_resets = pins.resets, pins.wdt_resets, pins.soft_resets
    result.uart_dropped = pins.uart_dropped
    return result
