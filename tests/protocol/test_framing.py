"""Framing and messages: round trips, recovery after corruption, and a decoder that never raises."""

from __future__ import annotations

import math
import struct

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trackd.mcu import wire as p
from trackd.mcu.cobs import CobsError, cobs_decode, cobs_encode
from trackd.mcu.crc import crc16

_FIELD = {
    "B": st.integers(0, 0xFF),
    "H": st.integers(0, 0xFFFF),
    "h": st.integers(-0x8000, 0x7FFF),
    "I": st.integers(0, 0xFFFFFFFF),
}


def message_strategy(cls: type[p.Message]) -> st.SearchStrategy[p.Message]:
    values = [_FIELD[c] for c in cls.LAYOUT]
    if cls is p.HelloAck:
        return st.builds(lambda *v: cls(*v[:-1], firmware_id=v[-1]), *values,
                         st.binary(max_size=p.FIRMWARE_ID_MAX))
    return st.builds(cls, *values)


any_message = st.one_of(*(message_strategy(c) for c in p.MESSAGE_TYPES.values()))


@given(st.binary(max_size=80), st.integers(0, 0xFFFF))
def test_fast_crc_equals_the_bitwise_reference_of_the_spec(data, start):
    from trackd.mcu.crc import crc16_bitwise

    assert crc16(data, start) == crc16_bitwise(data, start)


@given(st.binary(max_size=300))
def test_cobs_round_trip_and_no_zero_bytes(data):
    encoded = cobs_encode(data)
    assert 0 not in encoded
    assert cobs_decode(encoded) == data
    assert len(encoded) <= len(data) + 1 + len(data) // 254


@given(any_message, st.integers(0, 255))
def test_every_message_round_trips_through_the_wire(message, seq):
    wire = p.encode_frame(message.ID, seq, message.payload())
    assert wire.endswith(b"\x00") and 0 not in wire[:-1] and len(wire) <= p.MAX_WIRE_FRAME
    [(frame, decoded)] = p.MessageStream().feed(wire)
    assert frame.seq == seq and decoded == message


@given(st.lists(any_message, min_size=1, max_size=20), st.data())
def test_any_chunking_of_a_stream_gives_the_same_messages(messages, data):
    wire = p.encode_messages(messages)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(wire)), max_size=10)))
    stream, got = p.MessageStream(), []
    for a, b in zip([0, *cuts], [*cuts, len(wire)]):
        got += [m for _, m in stream.feed(wire[a:b])]
    assert got == messages
    assert stream.all_counters()["frames"] == len(messages)
    assert stream.counters["seq_gaps"] == 0


def test_motor_command_from_unit_clamps_and_stops_on_nan():
    assert p.MotorCommand.from_unit(0.5, -1.0) == p.MotorCommand(500, -1000)
    assert p.MotorCommand.from_unit(3.0, -7.0) == p.MotorCommand(1000, -1000)
    assert p.MotorCommand.from_unit(math.nan, math.inf) == p.MotorCommand(0, 1000)


# ---------------------------------------------------------------------------------------------
# Corruption costs only the frames it touches

CORRUPTIONS = st.sampled_from(["flip", "drop-byte", "truncate", "garbage-before", "flip-delimiter"])


@settings(max_examples=150, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(any_message, min_size=2, max_size=25), st.data())
def test_corrupted_stream_recovers_every_untouched_frame(messages, data):
    encoder = p.FrameEncoder()
    frames = [bytearray(encoder.encode(m)) for m in messages]
    touched: set[int] = set()
    for i in sorted(data.draw(st.sets(st.integers(0, len(frames) - 1), max_size=len(frames) // 2 + 1))):
        kind = data.draw(CORRUPTIONS)
        frame = frames[i]
        pos = data.draw(st.integers(0, len(frame) - 2))  # a byte inside the encoded frame
        if kind == "flip":
            frame[pos] ^= 1 << data.draw(st.integers(0, 7))
            touched.add(i)
        elif kind == "drop-byte":
            del frame[pos]
            touched.add(i)
        elif kind == "truncate":
            del frame[pos:-1]  # a torn frame, its delimiter still comes
            touched.add(i)
        elif kind == "garbage-before":
            junk = data.draw(st.binary(min_size=1, max_size=80))
            frames[i] = bytearray(junk) + frame
            # Junk merges with this frame unless it ends in a delimiter of its own.
            touched.add(i)
        else:  # the delimiter becomes a data byte: this frame and the next run together
            frame[-1] = data.draw(st.integers(1, 255))
            touched.update({i, i + 1})
    stream = p.MessageStream()
    got = [(frame.seq, message) for frame, message in stream.feed(b"".join(frames))]
    # Every untouched frame comes through, in order (sequence numbers are unique here) ...
    untouched = [(i, m) for i, m in enumerate(messages) if i not in touched]
    assert [g for g in got if g[0] not in touched] == untouched
    # ... and nothing corrupted masquerades as something it was not.
    assert all(m == messages[seq] for seq, m in got)


def test_a_flipped_bit_costs_exactly_one_frame_and_is_counted():
    messages = [p.ImuReport(t, t, -t, 2 * t) for t in range(10)]
    wire = bytearray(p.encode_messages(messages))
    frame_len = len(wire) // 10
    wire[3 * frame_len + 5] ^= 0x10
    stream = p.MessageStream()
    got = [m for _, m in stream.feed(bytes(wire))]
    assert got == messages[:3] + messages[4:]
    counters = stream.all_counters()
    assert counters["crc_errors"] + counters["cobs_errors"] + counters["length_errors"] == 1
    assert counters["resyncs"] == 1
    assert counters["seq_gaps"] == 1  # frame 3's number never arrived


def test_endless_garbage_without_delimiter_is_bounded_and_the_next_frame_survives():
    stream = p.MessageStream()
    assert stream.feed(b"\xaa" * 10_000) == []
    assert stream.decoder.counters["oversize"] == 1
    message = p.SonarReport(5, 700)
    # The first delimiter ends the garbage; the frame after it is whole.
    got = stream.feed(b"\xaa\x00" + p.encode_frame(message.ID, 0, message.payload()))
    assert [m for _, m in got] == [message]
    assert stream.decoder.counters["discarded_bytes"] >= 10_000


def test_leading_and_repeated_delimiters_are_ignored():
    message = p.Heartbeat(1, p.MCU_RUNNING, 0, 0)
    wire = b"\x00\x00" + p.encode_frame(message.ID, 9, message.payload()) + b"\x00\x00"
    stream = p.MessageStream()
    assert [m for _, m in stream.feed(wire)] == [message]
    assert stream.decoder.counters["resyncs"] == 0


def test_sequence_gaps_count_missing_frames_across_the_wrap():
    stream = p.MessageStream()
    m = p.HostHeartbeat(0)
    for seq in (250, 251, 254, 1):  # 252, 253 missing; then 255, 0 missing
        stream.feed(p.encode_frame(m.ID, seq, m.payload()))
    assert stream.counters["seq_gaps"] == 4
    stream.restart()
    stream.feed(p.encode_frame(m.ID, 77, m.payload()))
    assert stream.counters["seq_gaps"] == 4  # a new session starts counting afresh


# ---------------------------------------------------------------------------------------------
# CRC-valid but odd frames, and random bytes: never raise, always counted


def raw_frame(version: int, msg_id: int, seq: int, length_field: int, payload: bytes) -> bytes:
    raw = bytes([version, msg_id, seq, length_field]) + payload
    return cobs_encode(raw + struct.pack("<H", crc16(raw))) + b"\x00"


@settings(max_examples=400)
@given(st.integers(0, 255), st.integers(0, 255), st.integers(0, 255), st.binary(max_size=70), st.booleans())
def test_crc_valid_but_odd_frames_never_raise(version, msg_id, seq, payload, honest_length):
    length = len(payload) if honest_length else (len(payload) + 1) % 256
    stream = p.MessageStream()
    out = stream.feed(raw_frame(version, msg_id, seq, length & 0xFF, payload))
    counters = stream.all_counters()
    if out:
        [(frame, message)] = out
        assert type(message) is p.MESSAGE_TYPES[msg_id] and message.payload() == payload
    else:
        assert sum(counters[k] for k in ("length_errors", "oversize", "malformed", "unknown_messages", "bad_version")) == 1


@settings(max_examples=300)
@given(st.lists(st.one_of(st.binary(max_size=120), any_message.map(lambda m: p.encode_frame(m.ID, 0, m.payload()))), max_size=20))
def test_decoder_never_raises_on_random_bytes_mixed_with_frames(chunks):
    stream = p.MessageStream()
    for chunk in chunks:
        for _, message in stream.feed(chunk):
            assert isinstance(message, p.Message)


def test_wrong_version_is_dropped_except_for_the_handshake():
    stream = p.MessageStream()
    imu = p.ImuReport(1, 2, 3, 4)
    ack = p.HelloAck(2, 0xDEADBEEF, p.HELLO_BAD_VERSION, 33, 50, b"v2")
    got = stream.feed(p.encode_frame(imu.ID, 0, imu.payload(), version=2) + p.encode_frame(ack.ID, 1, ack.payload(), version=2))
    assert [m for _, m in got] == [ack]
    assert stream.counters["bad_version"] == 1


def test_cobs_decode_rejects_broken_frames():
    for broken in (b"\x05\x01", b"\x00", b"\x02\x00"):
        try:
            cobs_decode(broken)
        except CobsError:
            continue
        raise AssertionError(f"{broken!r} decoded")


def test_payload_too_large_is_refused_by_the_encoder():
    try:
        p.encode_frame(0x10, 0, bytes(p.MAX_PAYLOAD + 1))
    except ValueError as exc:
        assert "48" in str(exc)
    else:
        raise AssertionError("oversized payload encoded")
