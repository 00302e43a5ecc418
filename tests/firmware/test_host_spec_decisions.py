"""docs/protocol.md's decisions N1-N3, as the wire shows them, from the C firmware and trackd's
model of it alike (the pair of tests/firmware/test_host_model.py), with the spec's vectors."""

from __future__ import annotations

import ctypes

from tests.protocol.test_vectors import VECTORS
from trackd.mcu import wire as p

from .test_host_model import HELLO, Pair, ms_model  # noqa: F401  (fixture)

VECTOR = {name: message for name, _, message in VECTORS}


def held_stop_then_hello(pair: Pair, held_ms: int) -> list:
    """A session, a SafeStop at 1520 ms, HostHeartbeats every 250 ms for held_ms, then a Hello."""
    pair.advance(1400)  # t = 1400
    pair.send(HELLO)
    pair.advance(120)  # t = 1520
    pair.send(p.SafeStop(7))
    t_hello = 1520 + held_ms
    while pair.t + 250 < t_hello:
        pair.advance(250)
        pair.send(p.HostHeartbeat(pair.t))
    pair.advance(t_hello - pair.t)
    start = len(pair.c_out)
    pair.send(HELLO)
    pair._c(pair.c.poll(pair.t))  # the rest of the main loop's pass
    pair._py(pair.py.step(float(pair.t)))
    pair.assert_same()
    return [m for _, m in pair.c_out[start:] if not isinstance(m, (p.ImuReport, p.SonarReport))]


def test_n1_a_hello_after_a_held_stop_trips_the_dead_man_at_once(mcu, ms_model):  # noqa: F811
    pair = Pair(mcu, ms_model)
    out = held_stop_then_hello(pair, 750)
    assert [type(m) for m in out] == [p.HelloAck, p.Heartbeat, p.FaultReport, p.Heartbeat], out
    assert out[1].state == p.MCU_RUNNING and out[3].state == p.MCU_DEADMAN_STOPPED and out[3].faults == 1
    assert out[2].code == p.FAULT_DEADMAN and out[2].t_ms == 2270
    # The pair normalises the dead-man's detail (the model's is scaled); the firmware alone:
    mcu.reset(0)
    mcu.handshake(1400)
    mcu.send(p.SafeStop(7), 1520)
    for t in range(1770, 2270, 250):
        mcu.send(p.HostHeartbeat(t), t)
    mcu.send(HELLO, 2270)
    assert [m for m in mcu.poll(2270) if isinstance(m, p.FaultReport)] == [VECTOR["FaultReport-after-hello"]]


def test_n2_the_dead_man_detail_saturates_at_65535(mcu):
    mcu.handshake(0)
    mcu.send(p.SafeStop(7), 1520)
    for t in range(1770, 122520, 250):
        mcu.send(p.HostHeartbeat(t), t)
        mcu.poll(t)
    mcu.send(HELLO, 122520)
    faults = [m for m in mcu.poll(122520) if isinstance(m, p.FaultReport)]
    assert faults == [VECTOR["FaultReport-saturated"]]


def test_n3_a_session_that_ends_dead_man_stopped_says_state_0_with_bit_1(mcu):
    mcu.handshake(2270)
    out = []
    for t in range(2271, 3300):
        out += mcu.poll(t)
    beats = [m for m in out if isinstance(m, p.Heartbeat)]
    # 300 ms without a command: dead-man at 2570; 1000 ms without a frame: session over at 3270.
    assert beats[-1] == p.Heartbeat(3270, p.MCU_AWAITING_HELLO, 0x0001, 0)
    expected = VECTOR["Heartbeat-session-over-tripped"]
    assert (expected.t_ms, expected.state, expected.faults) == (3270, p.MCU_AWAITING_HELLO, 0x0001)


def test_a_watchdog_reset_is_fault_7_once_in_the_first_session_after_it(mcu):
    mcu.lib.host_watchdog_reset.argtypes = [ctypes.c_uint32]
    mcu.lib.host_watchdog_reset(0)
    assert mcu.poll(40) == []  # a reset ends a session silently: nothing before a Hello
    refused = mcu.send(p.Hello(p.PROTOCOL_VERSION, 0x1234), 45)
    assert [type(m) for m in refused] == [p.HelloAck]  # a refused Hello does not hear of it
    out = mcu.send(HELLO, 52) + mcu.poll(52)
    assert [type(m) for m in out[:3]] == [p.HelloAck, p.FaultReport, p.Heartbeat], out
    assert out[1] == VECTOR["FaultReport-watchdog-reset"]
    assert out[2].faults == 1 << (p.FAULT_WATCHDOG_RESET - 1)
    beat = [m for m in mcu.send(p.MotorCommand(0, 0), 60) if isinstance(m, p.Heartbeat)]
    assert beat and beat[-1].faults == 0  # cleared by the next accepted command
    assert not [m for m in mcu.send(HELLO, 80) + mcu.poll(80) if isinstance(m, p.FaultReport)]  # same session
    for t in range(81, 1200):
        mcu.poll(t)
    again = mcu.send(HELLO, 1300) + mcu.poll(1300)  # a new session: said once, not again
    assert not [m for m in again if isinstance(m, p.FaultReport) and m.code == p.FAULT_WATCHDOG_RESET]
    mcu.lib.host_watchdog_reset(2000)  # the count since power-on goes on
    second = [m for m in mcu.send(HELLO, 2010) if isinstance(m, p.FaultReport)]
    assert second == [p.FaultReport(2010, p.FAULT_WATCHDOG_RESET, 2)]
