"""Points of docs/protocol.md that a firmware author reading it alone could take two ways, each
pinned on the firmware model (the C peer in tests/protocol/peer reads them the same way)."""

from __future__ import annotations

from trackd.mcu import wire as p
from trackd.sim.mcu.firmware import FirmwareModel
from trackd.sim.mcu.world import StationaryWorld

from .test_firmware import decoded, frames, linked, run

HELLO = p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)
DEADMAN_BIT = 1 << (p.FAULT_DEADMAN - 1)


def beats(messages: list[p.Message]) -> list[p.Heartbeat]:
    return [m for m in messages if isinstance(m, p.Heartbeat)]


def test_a_hello_that_starts_a_new_session_clears_the_dead_man_bit():
    # Within a session a Hello leaves a tripped dead-man tripped; a new session starts as if a
    # stop command had arrived, so it does not begin RUNNING with the dead-man bit still set.
    fw = linked()
    run(fw, 1.1)  # dead-man at 0.3 s, session timeout at 1.0 s
    assert fw.state == p.MCU_AWAITING_HELLO and fw.faults & DEADMAN_BIT
    out = decoded(fw.receive(frames(HELLO), 1.2))
    assert isinstance(out[0], p.HelloAck) and out[0].result == p.HELLO_ACCEPTED
    assert beats(out)[-1].state == p.MCU_RUNNING and beats(out)[-1].faults == 0


def test_a_hello_within_a_session_keeps_the_dead_man_bit():
    fw = linked()
    run(fw, 0.4)
    out = decoded(fw.receive(frames(HELLO), 0.45))
    assert fw.state == p.MCU_DEADMAN_STOPPED and fw.faults & DEADMAN_BIT
    assert not [m for m in out if isinstance(m, p.FaultReport)]


def test_a_safe_stop_while_dead_man_stopped_enters_safe_stopped_and_clears_the_bit():
    fw = linked()
    run(fw, 0.4)
    out = decoded(fw.receive(frames(p.SafeStop(3)), 0.45))
    assert p.SafeStopAck(3, 450) in out
    assert beats(out)[-1].state == p.MCU_SAFE_STOPPED and beats(out)[-1].faults == 0


def test_commands_ignored_before_the_handshake_are_not_discarded_frames():
    # Valid frames that AWAITING_HELLO ignores are not errors: rx_errors counts discards only,
    # and an out-of-range command there is no fault report either (faults live in a session).
    fw = FirmwareModel(StationaryWorld())
    out = decoded(fw.receive(frames(p.MotorCommand(5000, 0), p.MotorCommand(100, 100), p.SafeStop(1)), 0.1))
    assert out == [] and fw.motors == (0, 0)
    out = decoded(fw.receive(frames(HELLO), 0.2))
    assert beats(out)[-1].rx_errors == 0 and beats(out)[-1].faults == 0


def test_the_receive_buffer_holds_55_bytes_and_only_a_56th_is_an_overflow():
    fw = linked()
    out = decoded(fw.receive(b"\x37" * 55 + b"\x00", 0.1))  # fits: a bad frame, not an overflow
    assert not [m for m in out if isinstance(m, p.FaultReport)] and fw.stream.discarded() == 1
    out = decoded(fw.receive(b"\x37" * 56 + b"\x00", 0.12))
    assert [m.code for m in out if isinstance(m, p.FaultReport)] == [p.FAULT_RX_OVERFLOW]
    assert fw.stream.discarded() == 2


def test_a_hello_ends_safe_stopped_with_the_motors_still_stopped():
    world = StationaryWorld()
    fw = linked(world)
    fw.receive(frames(p.MotorCommand(400, 400)), 0.05)
    fw.receive(frames(p.SafeStop(1)), 0.1)
    out = decoded(fw.receive(frames(HELLO), 0.15))
    assert beats(out)[-1].state == p.MCU_RUNNING and world.motors == (0.0, 0.0)


def test_heartbeats_are_never_more_than_200_ms_apart_and_an_at_once_one_restarts_the_period():
    fw = linked()
    fw.receive(frames(p.MotorCommand(0, 0)), 0.05)
    out = decoded(fw.receive(frames(p.MotorCommand(5000, 0)), 0.1))  # bit 2 sets: a Heartbeat now
    assert beats(out)[-1].t_ms == 100
    times = [b.t_ms for b in beats(run(fw, 0.34, start=0.1))]
    assert times == [300]  # not at 200: the period restarted at 100 ms
