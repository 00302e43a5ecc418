"""One SafeStop per stop: the shutdown's safe stop during a hold is the hold's SafeStop, on virtual time.

The daemon's shutdown holds the stop (LinkSession.stop_now) and then waits for an acknowledged
safe stop (begin_safe_stop); each used to write a SafeStop of its own token, two frames 0.3 ms
apart for one stop. The second is a no-op only because the first is on the wire or is re-sent
until acknowledged: every path below still gets a SafeStop to the MCU and its acknowledgement.
"""

from __future__ import annotations

from trackd.interfaces import LinkState
from trackd.mcu import wire as p
from trackd.mcu.session import HOLD_RESEND_S

from .test_link_hold import safe_stops_over, sent, up_and_driving
from .test_session import Bench


def safe_stops(data: bytes) -> list[p.SafeStop]:
    return [m for m in sent(data) if isinstance(m, p.SafeStop)]


def test_a_shutdown_during_a_hold_writes_one_safe_stop_and_waits_for_its_acknowledgement():
    bench = up_and_driving()
    out = bench.host.stop_now(bench.t)  # the daemon's hold_stop()
    token, more = bench.host.begin_safe_stop(bench.t)  # then link.safe_stop()
    assert [m.token for m in safe_stops(out + more)] == [token] and more == b""
    assert not bench.host.safe_stop_acked(token)
    bench.to_mcu += out + more
    bench.run(0.005)
    assert bench.host.safe_stop_acked(token) and bench.fw.state == p.MCU_SAFE_STOPPED
    # Acknowledged: nothing more until the hold's slow repeat.
    assert safe_stops_over(bench, HOLD_RESEND_S - 0.01) == 0
    assert bench.host.counters["safe_stops_acked"] == 1


def test_without_a_hold_the_safe_stop_writes_its_own_safe_stop():
    bench = up_and_driving()
    token, out = bench.host.begin_safe_stop(bench.t)
    assert [m.token for m in safe_stops(out)] == [token]
    bench.to_mcu += out
    bench.run(0.005)
    assert bench.host.safe_stop_acked(token) and bench.world.motors == (0.0, 0.0)


def test_an_acknowledgement_from_before_the_shutdowns_stop_does_not_count():
    bench = up_and_driving()
    bench.to_mcu += bench.host.stop_now(bench.t)  # an e-stop, acknowledged
    bench.run(0.05)
    assert bench.fw.state == p.MCU_SAFE_STOPPED
    bench.cut = True  # then the MCU hears nothing more
    bench.host.stop_now(bench.t)
    token, _ = bench.host.begin_safe_stop(bench.t)
    bench.run(0.2)
    assert not bench.host.safe_stop_acked(token)
    bench.cut = False  # the hold's next resend reaches the MCU and is answered
    bench.run(0.1)
    assert bench.host.safe_stop_acked(token)


def test_a_stop_asked_before_the_session_goes_out_right_after_the_helloack():
    bench = Bench()  # port open, Hello not yet answered: nobody to tell
    assert bench.host.stop_now(bench.t) == b""
    token, out = bench.host.begin_safe_stop(bench.t)
    assert out == b""
    bench.run(0.05)
    assert bench.host.state is LinkState.UP
    assert bench.host.safe_stop_acked(token) and bench.fw.state == p.MCU_SAFE_STOPPED


def test_a_dropped_safe_stop_is_resent_until_the_shutdown_has_its_acknowledgement():
    bench = up_and_driving()
    bench.host.stop_now(bench.t)  # its bytes never reach the MCU (a full radio buffer)
    token, out = bench.host.begin_safe_stop(bench.t)
    assert out == b""
    resent = safe_stops_over(bench, 0.06)
    assert resent == 1 and bench.host.safe_stop_acked(token) and bench.world.motors == (0.0, 0.0)
