"""docs/protocol.md's test vectors are the code's bytes, both ways.

Run this file as a script to print the vector table for the spec:
``.venv/bin/python tests/protocol/test_vectors.py``.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

from trackd.mcu import wire as p
from trackd.mcu.cobs import cobs_decode, cobs_encode
from trackd.mcu.crc import CRC16_CHECK, crc16, crc16_bitwise

SPEC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"

#: (name, sequence number, message): one vector for every message, with values that exercise
#: negative numbers, zero bytes inside the payload and the no-echo sentinel.
VECTORS: list[tuple[str, int, p.Message]] = [
    ("Hello", 0, p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)),
    ("MotorCommand", 1, p.MotorCommand(left=1000, right=-500)),
    ("MotorCommand-stop", 2, p.MotorCommand(left=0, right=0)),
    ("ArmPrimitiveCommand", 3, p.ArmPrimitiveCommand(primitive=4)),
    ("ArmJointsCommand", 4, p.ArmJointsCommand(900, 1650, 300, 600, 900, 900, moving_time_ms=1000)),
    ("SafeStop", 5, p.SafeStop(token=7)),
    ("HostHeartbeat", 6, p.HostHeartbeat(host_ms=123456)),
    ("HelloAck", 0, p.HelloAck(p.PROTOCOL_VERSION, p.SCHEMA_HASH, p.HELLO_ACCEPTED, 33, 50, b"trackd-sim 1")),
    ("HelloAck-bad-schema", 0, p.HelloAck(p.PROTOCOL_VERSION, 0x12345678, p.HELLO_BAD_SCHEMA, 33, 50, b"")),
    ("ImuReport", 1, p.ImuReport(t_ms=1000, yaw=-4512, pitch=250, roll=-18000)),
    ("SonarReport", 2, p.SonarReport(t_ms=1017, distance_mm=1234)),
    ("SonarReport-no-echo", 3, p.SonarReport(t_ms=1067, distance_mm=p.NO_ECHO)),
    ("Heartbeat", 4, p.Heartbeat(t_ms=1200, state=p.MCU_RUNNING, faults=0, rx_errors=3)),
    ("FaultReport", 5, p.FaultReport(t_ms=1500, code=p.FAULT_DEADMAN, detail=300)),
    ("SafeStopAck", 6, p.SafeStopAck(token=7, t_ms=1520)),
    ("SafeStopAck-repeat", 7, p.SafeStopAck(token=8, t_ms=1520)),
    ("Heartbeat-session-over", 8, p.Heartbeat(t_ms=2600, state=p.MCU_AWAITING_HELLO, faults=0, rx_errors=3)),
    # N1: a Hello accepted at 2270 ms, 750 ms after the last accepted command (a SafeStop at 1520).
    ("FaultReport-after-hello", 9, p.FaultReport(t_ms=2270, code=p.FAULT_DEADMAN, detail=750)),
    # N2: detail saturates at 65535 (a stop held 121 s with HostHeartbeats only, then a Hello).
    ("FaultReport-saturated", 10, p.FaultReport(t_ms=122520, code=p.FAULT_DEADMAN, detail=0xFFFF)),
    # N3: the session ends dead-man-stopped; its state-0 Heartbeat still shows fault bit 1.
    ("Heartbeat-session-over-tripped", 11, p.Heartbeat(t_ms=3270, state=p.MCU_AWAITING_HELLO, faults=0x0001,
                                                       rx_errors=3)),
    # The first session after a watchdog reset hears of it once (detail: resets since power-on).
    ("FaultReport-watchdog-reset", 12, p.FaultReport(t_ms=52, code=p.FAULT_WATCHDOG_RESET, detail=1)),
]


def vector_hex(seq: int, message: p.Message) -> str:
    return p.encode_frame(message.ID, seq, message.payload()).hex(" ")


def vector_lines() -> list[str]:
    return [f"{name:<30} seq={seq:<3} {vector_hex(seq, m)}" for name, seq, m in VECTORS]


def spec_vectors() -> dict[str, tuple[int, bytes]]:
    text = SPEC.read_text(encoding="utf-8")
    found = {}
    for m in re.finditer(r"^(\S+)\s+seq=(\d+)\s+((?:[0-9a-f]{2} ?)+)$", text, re.M):
        found[m.group(1)] = (int(m.group(2)), bytes.fromhex(m.group(3)))
    return found


def test_crc_check_value_is_the_catalogue_one():
    assert crc16(b"123456789") == CRC16_CHECK == 0x29B1
    assert crc16_bitwise(b"123456789") == 0x29B1
    assert str(hex(CRC16_CHECK)).upper().replace("X", "x") in SPEC.read_text().replace("0X", "0x")


def test_every_message_has_a_vector_in_the_spec():
    covered = {type(m) for _, _, m in VECTORS}
    assert covered == set(p.MESSAGE_TYPES.values())
    assert set(spec_vectors()) == {name for name, _, _ in VECTORS}


@pytest.mark.parametrize(("name", "seq", "message"), VECTORS, ids=[v[0] for v in VECTORS])
def test_spec_vector_is_what_the_encoder_writes_and_the_decoder_reads(name, seq, message):
    spec_seq, wire = spec_vectors()[name]
    assert spec_seq == seq
    assert wire == p.encode_frame(message.ID, seq, message.payload())
    stream = p.MessageStream()
    [(frame, decoded)] = stream.feed(wire)
    assert (frame.seq, frame.version, decoded) == (seq, p.PROTOCOL_VERSION, message)
    assert len(wire) <= p.MAX_WIRE_FRAME


def test_spec_states_the_schema_hash_and_text_the_code_uses():
    text = SPEC.read_text(encoding="utf-8")
    assert f"0x{p.SCHEMA_HASH:08X}" in text
    assert p.schema_text() in text.replace("\n", "")


def test_spec_states_the_frame_limits():
    text = SPEC.read_text(encoding="utf-8")
    assert f"{p.MAX_PAYLOAD} bytes" in text and f"{p.MAX_WIRE_FRAME} bytes" in text
    assert p.MAX_WIRE_FRAME <= 64  # the ATmega328's Arduino RX buffer


#: COBS around the 254-byte piece (section 2), as section 5 writes them: data → encoding.
RUN = bytes(range(1, 255))  # 01 02 … FE: 254 non-zero bytes
COBS_VECTORS = [
    ("253", RUN[:253], b"\xfe" + RUN[:253]),
    ("254", RUN, b"\xff" + RUN),
    ("254+00", RUN + b"\x00", b"\xff" + RUN + b"\x01\x01"),
    ("255", RUN + b"\xff", b"\xff" + RUN + b"\x02\xff"),
]


@pytest.mark.parametrize(("name", "data", "encoded"), COBS_VECTORS, ids=[v[0] for v in COBS_VECTORS])
def test_cobs_at_the_254_byte_piece(name, data, encoded):
    assert cobs_encode(data) == encoded
    assert cobs_decode(encoded) == data
    assert f"| {name} |" in SPEC.read_text(encoding="utf-8")


def test_cobs_decoders_accept_a_trailing_empty_piece_after_0xff():
    assert cobs_decode(b"\xff" + RUN + b"\x01") == RUN


def test_cobs_examples_from_the_spec():
    # The worked examples of the spec's framing section.
    assert cobs_encode(b"\x11\x22\x00\x33") == bytes.fromhex("03 11 22 02 33")
    assert cobs_encode(b"\x00") == bytes.fromhex("01 01")
    assert cobs_decode(bytes.fromhex("03 11 22 02 33")) == b"\x11\x22\x00\x33"


if __name__ == "__main__":
    sys.stdout.write("\n".join(vector_lines()) + "\n")
