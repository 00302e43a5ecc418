"""The firmware's C codec against every test vector of docs/protocol.md section 5.

The vectors are parsed from the spec itself, by tests/protocol/test_vectors.py's parser, so the
firmware, trackd and the page cannot drift apart.
"""

from __future__ import annotations

import ctypes

import pytest

from tests.protocol.test_vectors import SPEC, spec_vectors
from trackd.mcu import wire as p

VECTORS = spec_vectors()
RUN = bytes(range(1, 255))
#: section 5's COBS table (its rows are written with ellipses, so spelled out here by name)
COBS_VECTORS = [
    ("253", RUN[:253], b"\xfe" + RUN[:253]),
    ("254", RUN, b"\xff" + RUN),
    ("254+00", RUN + b"\x00", b"\xff" + RUN + b"\x01\x01"),
    ("255", RUN + b"\xff", b"\xff" + RUN + b"\x02\xff"),
]


def c_cobs_encode(lib, data: bytes) -> bytes:
    out = ctypes.create_string_buffer(len(data) + len(data) // 254 + 2)
    n = lib.fw_cobs_encode(data, len(data), out)
    return out.raw[:n]


def c_cobs_decode(lib, data: bytes) -> bytes | None:
    lib.fw_cobs_decode.restype = ctypes.c_int32
    out = ctypes.create_string_buffer(len(data) + 1)
    n = lib.fw_cobs_decode(data, len(data), out, len(out))
    return None if n < 0 else out.raw[:n]


def c_crc16(lib, data: bytes) -> int:
    lib.fw_crc16.restype = ctypes.c_uint16
    return lib.fw_crc16(data, len(data))


def test_the_spec_has_a_vector_for_every_message():
    assert len(VECTORS) == 21
    ids = {wire[0] for _, wire in VECTORS.values()}
    assert ids  # parsed at all
    assert {p.cobs_decode(w[:-1])[1] for _, w in VECTORS.values()} == set(p.MESSAGE_TYPES)


def test_crc_check_value(host_lib):
    assert c_crc16(host_lib, b"123456789") == 0x29B1


@pytest.mark.parametrize("name", sorted(VECTORS))
def test_c_codec_decodes_and_encodes_the_spec_vector(host_lib, name):
    seq, wire = VECTORS[name]
    raw = c_cobs_decode(host_lib, wire[:-1])
    assert raw is not None
    version, msg_id, raw_seq, length = raw[:4]
    assert (version, raw_seq, length) == (1, seq, len(raw) - 6)
    assert c_crc16(host_lib, raw[:-2]) == int.from_bytes(raw[-2:], "little")
    # trackd reads the same message out of the C decoder's bytes
    message = p.decode_message(p.Frame(msg_id, seq, raw[4:-2], version))
    assert type(message).__name__ == name.split("-")[0]
    out = ctypes.create_string_buffer(p.MAX_WIRE_FRAME)
    n = host_lib.fw_frame_encode(msg_id, seq, raw[4:-2], length, out)
    assert out.raw[:n] == wire


@pytest.mark.parametrize(("name", "data", "encoded"), COBS_VECTORS, ids=[v[0] for v in COBS_VECTORS])
def test_c_cobs_at_the_254_byte_piece(host_lib, name, data, encoded):
    assert f"| {name} |" in SPEC.read_text(encoding="utf-8")
    assert c_cobs_encode(host_lib, data) == encoded
    assert c_cobs_decode(host_lib, encoded) == data


def test_c_cobs_accepts_a_trailing_empty_piece_and_rejects_bad_codes(host_lib):
    assert c_cobs_decode(host_lib, b"\xff" + RUN + b"\x01") == RUN
    assert c_cobs_decode(host_lib, bytes.fromhex("05 11 22")) is None  # points past the end
    assert c_cobs_decode(host_lib, bytes.fromhex("03 11 00")) is None  # a zero inside


def test_the_receiver_takes_every_host_vector_and_discards_every_echoed_mcu_vector(mcu):
    to_mcu = [w for _, w in VECTORS.values() if p.cobs_decode(w[:-1])[1] < 0x80]
    to_host = [w for _, w in VECTORS.values() if p.cobs_decode(w[:-1])[1] >= 0x80]
    for wire in to_mcu + to_host:
        mcu.feed(wire, 0)
    stats = mcu.stats()
    assert stats["frames_ok"] == len(to_mcu) == 7
    # an echoing link must not look like a live peer: MCU -> host frames are wrong-direction
    assert stats["frames_wrong_dir"] == len(to_host) == 14
    assert mcu.lib.fw_rx_errors() == 14
