"""The MCU wire protocol (docs/protocol.md), sans-IO: bytes in, frames and messages out.

A frame on the wire is ``COBS(header ‖ payload ‖ crc16) ‖ 0x00``. The header is four bytes:
protocol version, message id, sequence number, payload length. The CRC is CRC-16/IBM-3740
(CCITT-FALSE) over header and payload, sent low byte first like every multi-byte field.
The 0x00 delimiter never occurs inside an encoded frame, so a receiver that lost its place
waits for the next 0x00 and starts again: damage costs only the frames it touches.

Nothing here reads a clock or a port; :class:`FrameDecoder` is fed whatever bytes arrived and
returns the frames they completed, counting everything it had to throw away.
"""

from __future__ import annotations

import functools
import math
import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass, field, fields
from typing import ClassVar

from trackd.mcu.cobs import CobsError, cobs_decode, cobs_encode
from trackd.mcu.crc import crc16

PROTOCOL_VERSION = 1
HEADER_SIZE = 4
CRC_SIZE = 2
MAX_PAYLOAD = 48
#: Header + largest payload + CRC, before COBS.
MAX_RAW_FRAME = HEADER_SIZE + MAX_PAYLOAD + CRC_SIZE
#: Largest frame on the wire: COBS adds one byte per 254 (one here), plus the delimiter.
MAX_WIRE_FRAME = MAX_RAW_FRAME + 1 + 1
DELIMITER = 0x00

_HEADER = struct.Struct("<BBBB")
_CRC = struct.Struct("<H")


# ---------------------------------------------------------------------------------------------
# Frames


@dataclass(frozen=True, slots=True)
class Frame:
    msg_id: int
    seq: int
    payload: bytes
    version: int = PROTOCOL_VERSION


def encode_frame(msg_id: int, seq: int, payload: bytes, version: int = PROTOCOL_VERSION) -> bytes:
    """One frame as it goes on the wire, delimiter included."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds the {MAX_PAYLOAD}-byte maximum")
    raw = _HEADER.pack(version & 0xFF, msg_id & 0xFF, seq & 0xFF, len(payload)) + payload
    raw += _CRC.pack(crc16(raw))
    return cobs_encode(raw) + b"\x00"


DECODER_COUNTERS = ("frames", "bytes", "crc_errors", "cobs_errors", "length_errors", "oversize", "resyncs", "discarded_bytes")


class FrameDecoder:
    """Incremental: ``feed(bytes) -> [Frame]``. Never raises on any input.

    ``resyncs`` counts the times it threw bytes away and waited for the next delimiter;
    ``discarded_bytes`` how many bytes that cost.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._skipping = False
        self.counters: dict[str, int] = dict.fromkeys(DECODER_COUNTERS, 0)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        frames: list[Frame] = []
        c = self.counters
        c["bytes"] += len(data)
        start = 0
        mv = bytes(data)
        while start < len(mv):
            end = mv.find(b"\x00", start)
            chunk = mv[start:] if end < 0 else mv[start:end]
            if self._skipping:
                c["discarded_bytes"] += len(chunk)
            else:
                self._buf += chunk
                if len(self._buf) > MAX_WIRE_FRAME - 1:
                    c["oversize"] += 1
                    self._drop()
            if end < 0:
                break
            start = end + 1
            if self._skipping:
                self._skipping = False
            elif self._buf:
                frame = self._complete(bytes(self._buf))
                self._buf.clear()
                if frame is not None:
                    frames.append(frame)
        return frames

    def reset(self) -> None:
        """Forget a partial frame (the port was reopened); the counters run on."""
        self._buf.clear()
        self._skipping = False

    def _drop(self) -> None:
        self.counters["resyncs"] += 1
        self.counters["discarded_bytes"] += len(self._buf)
        self._buf.clear()
        self._skipping = True

    def _reject(self, counter: str, size: int) -> None:
        self.counters[counter] += 1
        self.counters["resyncs"] += 1
        self.counters["discarded_bytes"] += size

    def _complete(self, encoded: bytes) -> Frame | None:
        try:
            raw = cobs_decode(encoded)
        except CobsError:
            self._reject("cobs_errors", len(encoded))
            return None
        if len(raw) < HEADER_SIZE + CRC_SIZE or raw[3] != len(raw) - HEADER_SIZE - CRC_SIZE:
            self._reject("length_errors", len(encoded))
            return None
        (received,) = _CRC.unpack_from(raw, len(raw) - CRC_SIZE)
        if crc16(memoryview(raw)[: len(raw) - CRC_SIZE]) != received:
            self._reject("crc_errors", len(encoded))
            return None
        self.counters["frames"] += 1
        version, msg_id, seq, length = _HEADER.unpack_from(raw)
        return Frame(msg_id, seq, raw[HEADER_SIZE : HEADER_SIZE + length], version)


# ---------------------------------------------------------------------------------------------
# Messages. Each is a fixed little-endian struct; HelloAck ends in a variable firmware id.


@functools.cache
def _layout(layout: str) -> struct.Struct:
    return struct.Struct("<" + layout)


class MalformedMessage(ValueError):
    """A frame with a good CRC whose payload does not fit its message (or an unknown id)."""


@dataclass(frozen=True, slots=True)
class Message:
    ID: ClassVar[int]
    #: struct format characters, one per field, in field order.
    LAYOUT: ClassVar[str]
    TO_MCU: ClassVar[bool]

    def payload(self) -> bytes:
        return _layout(self.LAYOUT).pack(*(getattr(self, f.name) for f in fields(self)))

    @classmethod
    def from_payload(cls, payload: bytes) -> Message:
        fmt = _layout(cls.LAYOUT)
        if len(payload) != fmt.size:
            raise MalformedMessage(f"{cls.__name__}: payload of {len(payload)} bytes, expected {fmt.size}")
        return cls(*fmt.unpack(payload))


# Host → MCU -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Hello(Message):
    """Opens a session. The MCU answers HelloAck; it moves nothing before a matching Hello."""

    ID: ClassVar[int] = 0x01
    LAYOUT: ClassVar[str] = "BI"
    TO_MCU: ClassVar[bool] = True
    protocol_version: int
    schema_hash: int


@dataclass(frozen=True, slots=True)
class MotorCommand(Message):
    """Track speeds in thousandths of full speed, −1000..1000; positive drives forward."""

    ID: ClassVar[int] = 0x02
    LAYOUT: ClassVar[str] = "hh"
    TO_MCU: ClassVar[bool] = True
    left: int
    right: int

    @classmethod
    def from_unit(cls, v_left: float, v_right: float) -> MotorCommand:
        """From speeds in [−1, 1]; out of range clamps, NaN means stop."""
        return cls(_permille(v_left), _permille(v_right))


@dataclass(frozen=True, slots=True)
class ArmPrimitiveCommand(Message):
    ID: ClassVar[int] = 0x03
    LAYOUT: ClassVar[str] = "B"
    TO_MCU: ClassVar[bool] = True
    primitive: int


@dataclass(frozen=True, slots=True)
class ArmJointsCommand(Message):
    """Six joint targets in tenths of a degree (0..1800), reached in ``moving_time_ms``."""

    ID: ClassVar[int] = 0x04
    LAYOUT: ClassVar[str] = "HHHHHHH"
    TO_MCU: ClassVar[bool] = True
    j1: int
    j2: int
    j3: int
    j4: int
    j5: int
    j6: int
    moving_time_ms: int


@dataclass(frozen=True, slots=True)
class SafeStop(Message):
    """Motors 0 and arm hold now; answered by SafeStopAck with the same token."""

    ID: ClassVar[int] = 0x05
    LAYOUT: ClassVar[str] = "B"
    TO_MCU: ClassVar[bool] = True
    token: int


@dataclass(frozen=True, slots=True)
class HostHeartbeat(Message):
    """Keeps the MCU's session open while no command is due. Does not feed the dead-man timer."""

    ID: ClassVar[int] = 0x06
    LAYOUT: ClassVar[str] = "I"
    TO_MCU: ClassVar[bool] = True
    host_ms: int


# MCU → host -----------------------------------------------------------------------------------

HELLO_ACCEPTED = 0
HELLO_BAD_VERSION = 1
HELLO_BAD_SCHEMA = 2
FIRMWARE_ID_MAX = MAX_PAYLOAD - 10


@dataclass(frozen=True, slots=True)
class HelloAck(Message):
    ID: ClassVar[int] = 0x81
    LAYOUT: ClassVar[str] = "BIBHH"
    TO_MCU: ClassVar[bool] = False
    protocol_version: int
    schema_hash: int
    result: int
    imu_period_ms: int
    sonar_period_ms: int
    firmware_id: bytes = b""

    def payload(self) -> bytes:
        head = struct.pack("<" + self.LAYOUT, self.protocol_version, self.schema_hash, self.result,
                           self.imu_period_ms, self.sonar_period_ms)
        return head + self.firmware_id[:FIRMWARE_ID_MAX]

    @classmethod
    def from_payload(cls, payload: bytes) -> HelloAck:
        fmt = _layout(cls.LAYOUT)
        if len(payload) < fmt.size:
            raise MalformedMessage(f"HelloAck: payload of {len(payload)} bytes, expected at least {fmt.size}")
        version, schema, result, imu_ms, sonar_ms = fmt.unpack_from(payload)
        return cls(version, schema, result, imu_ms, sonar_ms, firmware_id=bytes(payload[fmt.size :]))


@dataclass(frozen=True, slots=True)
class ImuReport(Message):
    """Angles in hundredths of a degree; yaw in −18000..17999; ``t_ms`` the MCU's millis()."""

    ID: ClassVar[int] = 0x82
    LAYOUT: ClassVar[str] = "Ihhh"
    TO_MCU: ClassVar[bool] = False
    t_ms: int
    yaw: int
    pitch: int
    roll: int


NO_ECHO = 0xFFFF


@dataclass(frozen=True, slots=True)
class SonarReport(Message):
    """Distance in millimetres; 0xFFFF when no echo came back."""

    ID: ClassVar[int] = 0x83
    LAYOUT: ClassVar[str] = "IH"
    TO_MCU: ClassVar[bool] = False
    t_ms: int
    distance_mm: int


# MCU session states, as Heartbeat.state reports them.
MCU_AWAITING_HELLO = 0
MCU_RUNNING = 1
MCU_DEADMAN_STOPPED = 2
MCU_SAFE_STOPPED = 3
MCU_STATE_NAMES = {0: "awaiting-hello", 1: "running", 2: "dead-man-stopped", 3: "safe-stopped"}

# Fault codes (FaultReport.code); Heartbeat.faults has bit (code − 1) set while a fault is active.
FAULT_DEADMAN = 1
FAULT_BAD_COMMAND = 2
FAULT_RX_OVERFLOW = 3
FAULT_IMU = 4
FAULT_SONAR = 5
FAULT_ARM = 6
#: The MCU was reset by its watchdog: said once, right after the HelloAck of the first session since.
FAULT_WATCHDOG_RESET = 7
FAULT_NAMES = {1: "dead-man", 2: "bad-command", 3: "rx-overflow", 4: "imu", 5: "sonar", 6: "arm",
               7: "watchdog-reset"}


@dataclass(frozen=True, slots=True)
class Heartbeat(Message):
    ID: ClassVar[int] = 0x84
    LAYOUT: ClassVar[str] = "IBHH"
    TO_MCU: ClassVar[bool] = False
    t_ms: int
    state: int
    faults: int
    rx_errors: int


@dataclass(frozen=True, slots=True)
class FaultReport(Message):
    ID: ClassVar[int] = 0x85
    LAYOUT: ClassVar[str] = "IBH"
    TO_MCU: ClassVar[bool] = False
    t_ms: int
    code: int
    detail: int


@dataclass(frozen=True, slots=True)
class SafeStopAck(Message):
    ID: ClassVar[int] = 0x86
    LAYOUT: ClassVar[str] = "BI"
    TO_MCU: ClassVar[bool] = False
    token: int
    t_ms: int


MESSAGE_TYPES: dict[int, type[Message]] = {
    m.ID: m
    for m in (Hello, MotorCommand, ArmPrimitiveCommand, ArmJointsCommand, SafeStop, HostHeartbeat,
              HelloAck, ImuReport, SonarReport, Heartbeat, FaultReport, SafeStopAck)
}


def schema_text() -> str:
    """The canonical description of every message; its CRC-32 is the handshake's schema hash."""
    parts = []
    for msg_id in sorted(MESSAGE_TYPES):
        cls = MESSAGE_TYPES[msg_id]
        names = [f.name for f in fields(cls)]
        layout = cls.LAYOUT + ("*" if cls is HelloAck else "")
        parts.append(f"{msg_id:02x}:{cls.__name__}:{layout}:{','.join(names)}")
    return f"trackd-mcu/{PROTOCOL_VERSION};" + ";".join(parts)


#: CRC-32/ISO-HDLC (zlib.crc32) of :func:`schema_text`.
SCHEMA_HASH = zlib.crc32(schema_text().encode("ascii"))


def decode_message(frame: Frame) -> Message:
    cls = MESSAGE_TYPES.get(frame.msg_id)
    if cls is None:
        raise MalformedMessage(f"unknown message id 0x{frame.msg_id:02x}")
    return cls.from_payload(frame.payload)


def _permille(v: float) -> int:
    if not isinstance(v, (int, float)) or math.isnan(v):
        return 0
    return int(round(max(-1.0, min(1.0, float(v))) * 1000))


# ---------------------------------------------------------------------------------------------
# Both ends: sequence numbers out, frames → messages in.


class FrameEncoder:
    """Numbers outgoing frames 0, 1, …, 255, 0, … (the receiver counts the gaps)."""

    def __init__(self) -> None:
        self.seq = 0

    def encode(self, message: Message) -> bytes:
        data = encode_frame(message.ID, self.seq, message.payload())
        self.seq = (self.seq + 1) & 0xFF
        return data


STREAM_COUNTERS = ("malformed", "unknown_messages", "bad_version", "wrong_direction", "seq_gaps")
#: The counters of frames a receiver threw away, whatever the reason (Heartbeat.rx_errors).
DISCARD_COUNTERS = ("crc_errors", "cobs_errors", "length_errors", "oversize",
                    "malformed", "unknown_messages", "bad_version", "wrong_direction")


@dataclass
class MessageStream:
    """Bytes in, messages out, never raising; counts what it could not use.

    A Hello or HelloAck is accepted under any header version (their layout is frozen, so a peer
    of another version can still say why it refuses); other messages must carry ours.
    ``to_mcu`` says which end this is: True at the MCU, False at the host (a message meant for
    the other direction is discarded and counted as ``wrong_direction``), None accepts both.
    ``seq_gaps`` counts frames missing between the sequence numbers received.
    """

    decoder: FrameDecoder = field(default_factory=FrameDecoder)
    to_mcu: bool | None = None
    counters: dict[str, int] = field(default_factory=lambda: dict.fromkeys(STREAM_COUNTERS, 0))
    _last_seq: int | None = None

    def feed(self, data: bytes | bytearray | memoryview) -> list[tuple[Frame, Message]]:
        out: list[tuple[Frame, Message]] = []
        for frame in self.decoder.feed(data):
            if frame.version != PROTOCOL_VERSION and frame.msg_id not in (Hello.ID, HelloAck.ID):
                self.counters["bad_version"] += 1
                continue
            if self._last_seq is not None:
                self.counters["seq_gaps"] += (frame.seq - self._last_seq - 1) & 0xFF
            self._last_seq = frame.seq
            try:
                message = decode_message(frame)
            except MalformedMessage:
                key = "unknown_messages" if frame.msg_id not in MESSAGE_TYPES else "malformed"
                self.counters[key] += 1
                continue
            if self.to_mcu is not None and message.TO_MCU != self.to_mcu:
                self.counters["wrong_direction"] += 1
                continue
            out.append((frame, message))
        return out

    def discarded(self) -> int:
        """Every frame thrown away so far, for whatever reason (the MCU's ``rx_errors``)."""
        counters = self.all_counters()
        return sum(counters[k] for k in DISCARD_COUNTERS)

    def restart(self) -> None:
        """Forget the previous session's sequence number (after a reconnect)."""
        self._last_seq = None
        self.decoder.reset()

    def all_counters(self) -> dict[str, int]:
        return {**self.decoder.counters, **self.counters}


def encode_messages(messages: Iterable[Message], first_seq: int = 0) -> bytes:
    encoder = FrameEncoder()
    encoder.seq = first_seq & 0xFF
    return b"".join(encoder.encode(m) for m in messages)
