"""The host's session against the firmware model, wired back to back on virtual time."""

from __future__ import annotations

import math

import pytest

from trackd.interfaces import LinkState
from trackd.mcu import wire as p
from trackd.mcu.session import REOPEN_AFTER_S, LinkSession
from trackd.model.records import ImuSample, SonarSample
from trackd.sim.mcu.faults import FaultInjector, FaultSettings
from trackd.sim.mcu.firmware import FirmwareModel
from trackd.sim.mcu.world import StationaryWorld


class Bench:
    """Host session ↔ firmware, 1 ms steps; ``cut`` stops bytes both ways (a pulled link)."""

    def __init__(self, faults: FaultSettings | None = None, **firmware) -> None:
        self.world = StationaryWorld(yaw_deg=12.5, distance_cm=87.3)
        self.fw = FirmwareModel(self.world, **firmware)
        self.host = LinkSession()
        self.faults = FaultInjector(faults)
        self.t = 0.0
        self.cut = False
        self.samples: list[ImuSample | SonarSample] = []
        self.to_mcu = self.host.connected(0.0)

    def run(self, seconds: float, every_tick=None) -> None:
        for _ in range(int(round(seconds / 0.001))):
            self.t = round(self.t + 0.001, 6)
            if every_tick and int(round(self.t * 1000)) % 100 == 0:
                self.to_mcu += every_tick(self.host)
            out = self.fw.receive(self.to_mcu, self.t) if not self.cut else []
            self.to_mcu = b""
            out += self.fw.step(self.t)
            wire = b"".join(self.faults.outgoing(f) for f in out) + self.faults.garbage(self.t)
            if not self.cut:
                self.samples += self.host.receive(wire, self.t)
            self.to_mcu += self.host.poll(self.t)

    def states(self) -> list[LinkState]:
        return [s for s, _ in self.host.transitions]


def test_handshake_then_samples_in_physical_units():
    bench = Bench()
    bench.run(0.5, every_tick=lambda h: h.motors(0, 0))
    assert bench.host.state is LinkState.UP
    assert bench.states() == [LinkState.HANDSHAKING, LinkState.UP]
    imu = [s for s in bench.samples if isinstance(s, ImuSample)]
    sonar = [s for s in bench.samples if isinstance(s, SonarSample)]
    assert imu and sonar
    assert imu[0].yaw_deg == 12.5 and sonar[0].distance_cm == pytest.approx(87.3)
    assert all(0 < s.t <= 0.5 for s in bench.samples)
    assert bench.host.mcu["firmware_id"] == "trackd-sim 1"


def test_commands_are_dropped_while_the_link_is_not_up():
    host = LinkSession()
    assert host.motors(1, 1) == b"" and host.counters["commands_dropped"] == 1


def test_motor_command_reaches_the_world():
    bench = Bench()
    bench.run(0.1)
    bench.to_mcu += bench.host.motors(0.5, -0.25)
    bench.run(0.01)
    assert bench.world.motors == (0.5, -0.25)


def test_pulled_link_is_silent_within_three_sample_periods_and_reopens_only_after_the_mcus_timeout():
    bench = Bench()
    tick = lambda h: h.motors(0.2, 0.2)  # noqa: E731
    bench.run(0.5, every_tick=tick)
    assert bench.host.state is LinkState.UP
    bench.cut = True
    pulled_at = bench.t
    while bench.host.state is LinkState.UP:
        bench.run(0.001, every_tick=tick)
    assert bench.t - pulled_at <= 3 * bench.host.imu_period_s + 0.001
    assert bench.host.reason.startswith("silent") and bench.host.port_open
    bench.run(0.5)
    assert bench.world.motors == (0.0, 0.0)  # meanwhile the MCU's dead-man stopped the tracks
    assert bench.host.port_open  # 1 s: the MCU may still hold our session
    while bench.host.port_open:
        bench.run(0.001)
    assert REOPEN_AFTER_S - bench.host.imu_period_s <= bench.t - pulled_at <= REOPEN_AFTER_S + 0.001
    assert "session has timed out" in bench.host.reason
    # The transport reopens the port and shakes hands again.
    bench.cut = False
    bench.to_mcu = bench.host.connected(bench.t)
    bench.run(0.3, every_tick=tick)
    assert bench.host.state is LinkState.UP
    assert bench.host.counters["handshakes"] == 2 and bench.host.counters["reconnects"] == 1
    assert bench.fw.sessions == 2


@pytest.mark.parametrize("gap_s", [0.15, 0.2, 0.25])
def test_after_a_short_gap_driving_resumes_within_one_tick_of_the_samples(gap_s):
    bench = Bench()
    last_sample = [0.0]

    def daemon(host: LinkSession) -> bytes:
        # The daemon's rule, idealised: stale IMU (3 periods) → held stop; fresh → drive.
        imu = [s for s in bench.samples if isinstance(s, ImuSample)]
        fresh = bool(imu) and bench.t - imu[-1].t <= 0.1 and host.state is LinkState.UP
        last_sample[0] = imu[-1].t if imu else 0.0
        if not fresh:
            return host.stop_now(bench.t)
        host.release_stop()
        return host.motors(0.5, 0.5)

    bench.run(1.0, every_tick=daemon)
    assert bench.world.motors == (0.5, 0.5)
    bench.cut = True
    bench.run(gap_s, every_tick=daemon)
    bench.cut = False
    ended = bench.t
    assert bench.host.state is LinkState.DOWN and bench.host.port_open
    bench.run(1.0, every_tick=daemon)
    first_sample = min(s.t for s in bench.samples if isinstance(s, ImuSample) and s.t > ended)
    assert bench.world.motors == (0.5, 0.5)
    # The MCU heard the held stop once the gap ended, then drove again at the first fresh tick.
    changes = [(t, left) for t, left, _ in bench.world.motor_log if t > ended - gap_s]
    assert [left for _, left in changes] == [0.0, 0.5]
    assert changes[-1][0] - first_sample <= 0.1 + 0.002
    assert bench.host.counters["reconnects"] == 0 and bench.fw.sessions == 1
    assert bench.host.counters["silences"] == 1


def test_handshake_times_out_against_a_silent_mcu():
    host = LinkSession(handshake_timeout_s=2.0)
    host.connected(0.0)
    sent = b"".join(host.poll(t / 100) for t in range(1, 199))
    hellos = [m for _, m in p.MessageStream().feed(sent) if isinstance(m, p.Hello)]
    assert len(hellos) >= 6 and host.state is LinkState.HANDSHAKING
    host.poll(2.0)
    assert host.state is LinkState.DOWN and "handshake timeout" in host.reason


def test_a_schema_mismatch_is_reported_with_both_hashes():
    bench = Bench(schema_hash=0x11111111)
    bench.run(0.1)
    assert bench.host.state is LinkState.DOWN
    assert "schema mismatch: MCU 0x11111111" in bench.host.reason
    assert not bench.host.port_open  # the transport closes it and retries after a backoff
    assert bench.world.motors == (0.0, 0.0)


def test_safe_stop_is_resent_until_acknowledged_over_a_lossy_link():
    bench = Bench(FaultSettings(drop_rate=0.5, seed=3))
    while bench.host.state is not LinkState.UP:
        bench.run(0.01, every_tick=lambda h: h.motors(1, 1))
    bench.run(0.05, every_tick=lambda h: h.motors(1, 1))
    token, data = bench.host.begin_safe_stop(bench.t)
    bench.to_mcu += data
    for _ in range(100):
        if bench.host.safe_stop_acked(token):
            break
        bench.run(0.01)
    assert bench.host.safe_stop_acked(token)
    assert bench.world.motors == (0.0, 0.0)


def test_noisy_link_still_delivers_samples_and_counts_the_damage():
    bench = Bench(FaultSettings(flip_rate=0.002, drop_rate=0.05, garbage_per_s=5, seed=11))
    bench.host.silence_periods = 10  # this test is about counting, not about going down
    bench.run(3.0, every_tick=lambda h: h.motors(0, 0))
    counters = bench.host.all_counters()
    assert counters["imu_samples"] > 50
    assert counters["crc_errors"] + counters["cobs_errors"] + counters["length_errors"] > 0
    assert counters["seq_gaps"] > 0 and counters["resyncs"] > 0
    assert all(not math.isnan(s.yaw_deg) for s in bench.samples if isinstance(s, ImuSample))
    assert all(s.yaw_deg == 12.5 for s in bench.samples if isinstance(s, ImuSample))


def test_an_abandoned_safe_stop_is_not_sent_once_the_link_returns():
    bench = Bench()
    bench.cut = True
    token, data = bench.host.begin_safe_stop(0.0)
    assert data == b""  # not up yet: nothing to send
    bench.host.cancel_safe_stop(token)
    bench.cut = False
    bench.run(0.5, every_tick=lambda h: h.motors(0.4, 0.4))
    assert bench.host.state is LinkState.UP and not bench.host.safe_stop_acked(token)
    assert bench.world.motors == (0.4, 0.4) and bench.fw.state == p.MCU_RUNNING


def test_a_watchdog_reset_reported_by_the_mcu_is_a_named_fault_and_shows_in_health():
    host = LinkSession()
    host.connected(0.0)
    enc = p.FrameEncoder()
    ack = p.HelloAck(p.PROTOCOL_VERSION, p.SCHEMA_HASH, p.HELLO_ACCEPTED, 33, 50, b"trackd-fw 1.0 mpu6050")
    wdt_bit = 1 << (p.FAULT_WATCHDOG_RESET - 1)
    host.receive(enc.encode(ack) + enc.encode(p.FaultReport(52, p.FAULT_WATCHDOG_RESET, 3))
                 + enc.encode(p.Heartbeat(52, p.MCU_RUNNING, wdt_bit, 0)), 0.05)
    assert host.state is LinkState.UP
    fault = host.faults[-1]
    assert (fault.code, fault.name, fault.detail) == (p.FAULT_WATCHDOG_RESET, "watchdog-reset", 3)
    assert "MCU fault active: watchdog-reset" in host.health(0.06)
    host.receive(enc.encode(p.Heartbeat(60, p.MCU_RUNNING, 0, 0)), 0.07)  # cleared by a command
    assert host.health(0.08) == []
