"""The held safe stop (Link.stop_now / release_stop) and the link's health, on virtual time."""

from __future__ import annotations

from trackd.interfaces import LinkState
from trackd.mcu import wire as p
from trackd.mcu.session import HOLD_ACK_BOUND_S, HOLD_RESEND_S

from .test_session import Bench


def up_and_driving() -> Bench:
    bench = Bench()
    bench.run(0.5, every_tick=lambda h: h.motors(0.6, 0.6))
    assert bench.host.state is LinkState.UP and bench.world.motors == (0.6, 0.6)
    return bench


def sent(data: bytes) -> list[p.Message]:
    return [m for _, m in p.MessageStream().feed(data)]


def safe_stops_over(bench: Bench, seconds: float, every_tick=None) -> int:
    """Run, counting the SafeStop frames the host writes."""
    count = 0
    poll = bench.host.poll

    def counting(now: float) -> bytes:
        nonlocal count
        out = poll(now)
        count += sum(isinstance(m, p.SafeStop) for m in sent(out))
        return out

    bench.host.poll = counting  # type: ignore[method-assign]
    try:
        bench.run(seconds, every_tick=every_tick)
    finally:
        bench.host.poll = poll  # type: ignore[method-assign]
    return count


def test_stop_now_puts_motors_zero_and_safe_stop_on_the_wire_at_once():
    bench = up_and_driving()
    out = bench.host.stop_now(bench.t)
    assert [type(m) for m in sent(out)] == [p.MotorCommand, p.SafeStop]
    assert sent(out)[0] == p.MotorCommand(0, 0)
    bench.to_mcu += out
    bench.run(0.001)
    assert bench.world.motors == (0.0, 0.0) and bench.fw.state == p.MCU_SAFE_STOPPED


def test_the_hold_keeps_the_mcu_safe_stopped_while_the_daemon_keeps_sending_stop_commands():
    bench = up_and_driving()
    bench.to_mcu += bench.host.stop_now(bench.t)
    # Today's daemon sends MotorCommand(0, 0) every tick; by the spec that would resume RUNNING.
    resends = safe_stops_over(bench, 5.0, every_tick=lambda h: h.motors(0, 0) + h.arm(1))
    assert bench.fw.state == p.MCU_SAFE_STOPPED and bench.world.motors == (0.0, 0.0)
    assert bench.host.counters["commands_held"] == 2 * 50
    # Acknowledged at once, then repeated at the slow rate for as long as the hold lasts.
    assert abs(resends - 5.0 / HOLD_RESEND_S) <= 2
    assert bench.host.health(bench.t) == [] and bench.host.counters["safe_stops_unacked"] == 0


def test_stop_now_is_idempotent():
    bench = up_and_driving()
    bench.to_mcu += bench.host.stop_now(bench.t)
    bench.run(0.05)
    bench.to_mcu += bench.host.stop_now(bench.t)
    [first, again] = [m for m in sent(bench.host.stop_now(bench.t)) if isinstance(m, p.SafeStop)] * 2
    assert first.token == again.token and bench.host.counters["safe_stops_held"] == 1


def test_an_unacknowledged_hold_is_reported_once_and_retried_for_as_long_as_it_lasts():
    bench = up_and_driving()
    bench.cut = True  # the MCU hears nothing, says nothing
    started = bench.t
    bench.host.stop_now(bench.t)
    bench.run(HOLD_ACK_BOUND_S - 0.01)
    assert bench.host.events == [] and bench.host.health(bench.t) == []
    bench.run(0.02)
    [(t, kind, message, data)] = bench.host.events
    assert kind == "safe-stop-unacked" and "not acknowledged" in message
    assert t - started <= HOLD_ACK_BOUND_S + 0.011
    assert bench.host.counters["safe_stops_unacked"] == 1
    assert any("safe stop not acknowledged" in r for r in bench.host.health(bench.t))
    resends = safe_stops_over(bench, 0.3)  # still silent, port still open: still trying
    assert resends >= 5 and len(bench.host.events) == 1
    # The MCU hears again: the next resend is acknowledged and health clears.
    bench.cut = False
    bench.run(0.2)
    assert bench.fw.state == p.MCU_SAFE_STOPPED and bench.host.health(bench.t) == []


def test_after_release_no_safe_stop_is_sent_and_the_next_command_resumes():
    bench = up_and_driving()
    bench.to_mcu += bench.host.stop_now(bench.t)
    bench.run(0.5)
    bench.host.release_stop()
    bench.host.release_stop()  # idempotent
    assert safe_stops_over(bench, 2.0, every_tick=lambda h: h.motors(0.3, 0.3)) == 0
    assert bench.fw.state == p.MCU_RUNNING and bench.world.motors == (0.3, 0.3)


def test_a_new_session_during_a_hold_is_stopped_again_at_once():
    bench = up_and_driving()
    bench.to_mcu += bench.host.stop_now(bench.t)
    bench.run(0.3)
    # The MCU drops the session (it rebooted): it says so with a Heartbeat of state 0.
    bench.fw.state = p.MCU_AWAITING_HELLO
    bench.samples += bench.host.receive(bench.fw.encoder.encode(p.Heartbeat(0, 0, 0, 0)), bench.t)
    assert bench.host.state is LinkState.HANDSHAKING
    while bench.host.state is not LinkState.UP:
        bench.run(0.001)
    accepted = bench.t
    bench.run(0.01, every_tick=lambda h: h.motors(1, 1))
    assert bench.fw.state == p.MCU_SAFE_STOPPED and bench.world.motors == (0.0, 0.0)
    assert bench.fw.sessions == 2 and bench.t - accepted <= 0.011


def test_an_mcu_that_leaves_safe_stopped_during_a_hold_is_stopped_again():
    bench = up_and_driving()
    bench.to_mcu += bench.host.stop_now(bench.t)
    bench.run(0.3)
    stray = bench.fw.receive(p.encode_messages([p.MotorCommand(500, 500)], first_seq=200), bench.t)
    bench.samples += bench.host.receive(b"".join(stray), bench.t)
    assert bench.world.motors == (0.5, 0.5)
    bench.run(0.1)  # its Heartbeat (sent at once on the state change) brings the SafeStop back
    assert bench.world.motors == (0.0, 0.0) and bench.fw.state == p.MCU_SAFE_STOPPED


def test_health_shows_what_the_mcu_reports():
    bench = up_and_driving()
    assert bench.host.health(bench.t) == []
    bench.run(0.6)  # no commands: the MCU's dead-man trips
    assert bench.fw.state == p.MCU_DEADMAN_STOPPED
    assert any("dead-man" in r for r in bench.host.health(bench.t))
    bench.world.imu_silent = True
    bench.run(0.6, every_tick=lambda h: h.motors(0, 0))
    assert bench.host.health(bench.t) == ["MCU fault active: imu"]
    bench.world.imu_silent = False
    bench.run(0.1, every_tick=lambda h: h.motors(0, 0))
    assert bench.host.health(bench.t) == []
