"""Bad input into the firmware's receiver: random bytes, CRC-valid frames with odd fields, floods.

Nothing crashes, every frame the input ends is counted exactly once (valid, or under the one
reason it was discarded), the reasons are the ones trackd's own decoder gives, and the link
resynchronises within one frame.
"""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trackd.mcu import wire as p

#: fw_stats counter -> trackd.mcu.wire counter for the same reason
REASONS = {
    "frames_oversize": "oversize",
    "frames_bad_cobs": "cobs_errors",
    "frames_bad_len": "length_errors",
    "frames_bad_crc": "crc_errors",
    "frames_bad_version": "bad_version",
    "frames_unknown": "unknown_messages",
    "frames_bad_size": "malformed",
    "frames_wrong_dir": "wrong_direction",
}
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def frames_ended(data: bytes) -> int:
    """Frames the input ends: each non-empty run before a 0x00, and a run past 55 bytes at once."""
    runs = data.split(b"\x00")
    return sum(1 for run in runs[:-1] if run) + (1 if len(runs[-1]) > 55 else 0)


def crc_valid_frame(version: int, msg_id: int, seq: int, payload: bytes) -> bytes:
    return p.encode_frame(msg_id, seq, payload, version=version)


odd_frames = st.builds(
    crc_valid_frame,
    version=st.sampled_from([1, 1, 1, 0, 2, 255]),
    msg_id=st.one_of(st.sampled_from([0x00, 0x80, *p.MESSAGE_TYPES]), st.integers(0, 255)),
    seq=st.integers(0, 255),
    payload=st.one_of(st.binary(max_size=48), st.sampled_from([b"", b"\x01", b"\x00" * 4, b"\xff" * 14])),
)
pieces = st.one_of(
    st.binary(max_size=80),
    odd_frames,
    odd_frames.map(lambda f: f[:-1]),  # truncated: the next frame's bytes run into it
    st.just(b"\x00"),
    st.integers(56, 300).map(lambda n: b"\x5a" * n),  # oversize
)
streams = st.lists(pieces, max_size=30).map(b"".join)


def assert_counted_like_trackd(mcu, data: bytes) -> None:
    stats = mcu.stats()
    reference = p.MessageStream(to_mcu=True)
    valid = len(reference.feed(data))
    counters = reference.all_counters()
    assert {name: stats[name] for name in REASONS} == {name: counters[key] for name, key in REASONS.items()}
    assert stats["frames_ok"] == valid
    assert stats["frames_ok"] + sum(stats[name] for name in REASONS) == frames_ended(data)
    assert mcu.lib.fw_rx_errors() == min(reference.discarded(), 0xFFFF)


@FUZZ
@given(data=streams)
def test_every_frame_is_counted_once_for_the_reason_trackd_gives(mcu, data):
    mcu.reset(0)
    mcu.feed(data, 0)
    assert_counted_like_trackd(mcu, data)


@FUZZ
@given(data=st.binary(max_size=600))
def test_random_bytes_never_crash_and_add_up(mcu, data):
    mcu.reset(0)
    mcu.feed(data, 0)
    assert_counted_like_trackd(mcu, data)


@FUZZ
@given(garbage=streams)
def test_the_link_resyncs_within_one_frame_after_garbage(mcu, garbage):
    mcu.reset(0)
    # one delimiter ends whatever the garbage left half-done; the very next frame is read
    mcu.feed(garbage + b"\x00", 0)
    before = mcu.stats()["frames_ok"]
    mcu.feed(p.encode_frame(p.HostHeartbeat.ID, 0, p.HostHeartbeat(1).payload()), 1)
    assert mcu.stats()["frames_ok"] == before + 1


@FUZZ
@given(data=streams, gap=st.integers(0, 400))
def test_garbage_in_a_session_never_wedges_it(mcu, data, gap):
    mcu.reset(0)
    mcu.handshake(0)
    mcu.feed(data + b"\x00", 10)  # the delimiter ends what the garbage left half-done
    mcu.run(10, 10 + gap, 5)
    # whatever it was fed, it still answers a SafeStop at once and stops
    t = 11 + gap
    out = mcu.send(p.SafeStop(3), t)
    if mcu.state != p.MCU_AWAITING_HELLO:
        assert p.SafeStopAck(3, t) in out or any(isinstance(m, p.SafeStopAck) and m.token == 3 for m in out)
        assert mcu.state == p.MCU_SAFE_STOPPED and mcu.motors == (0, 0)
    mcu.handshake(t + 1)
    assert mcu.state in (p.MCU_RUNNING, p.MCU_DEADMAN_STOPPED) and mcu.motors == (0, 0)
    beats = [m for m in mcu.run(t + 1, t + 201) if isinstance(m[1], p.Heartbeat)]
    assert beats and beats[-1][1].rx_errors == mcu.lib.fw_rx_errors()


def test_a_flood_of_valid_frames_at_the_full_rate_is_all_counted(mcu):
    # 115200 baud is 11.5 bytes a millisecond: feed 10 s of back-to-back SafeStops in 1 ms slices
    mcu.handshake(0)
    frame = p.encode_frame(p.SafeStop.ID, 0, b"\x05")
    per_ms = 11.52 / len(frame)
    sent = 0
    acks = 0
    for t in range(1, 10_001):
        due = int(t * per_ms) - sent
        if due:
            acks += sum(isinstance(m, p.SafeStopAck) for m in mcu.feed(frame * due, t))
            sent += due
        mcu.poll(t)
    stats = mcu.stats()
    assert stats["frames_ok"] == sent + 1 and acks == sent
    assert mcu.state == p.MCU_SAFE_STOPPED and mcu.lib.fw_rx_errors() == 0
