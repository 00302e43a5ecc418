"""The host's side of an MCU session, sans-IO: handshake, silence, samples, commands, safe stop.

The serial transport (plugins/serial_link.py) owns the port and the clock and feeds this object;
every decision — when the link is up, when it is silent, what to resend — is made here, on the
times it is given, so tests run it on virtual time. The transport keeps the port open for as
long as :attr:`LinkSession.port_open` says so.

A short silence is not a lost session: after ``silence_periods`` IMU periods without a valid
frame the link reports DOWN ("silent") and drops commands, but keeps the port and the session,
and is UP again at the next valid frame. Only once the MCU's own 1 s session timeout has surely
passed (:data:`REOPEN_AFTER_S` without a valid frame), a Heartbeat says state 0, or the device
goes away, is the port reopened and a new Hello sent (a Hello stops the motors).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from trackd.interfaces import LinkState
from trackd.mcu import wire as p
from trackd.model.records import ImuSample, SonarSample

HELLO_INTERVAL_S = 0.25
HEARTBEAT_INTERVAL_S = 0.25
SAFE_STOP_RESEND_S = 0.05
#: A held, acknowledged SafeStop is repeated this often: it keeps an MCU that left SAFE_STOPPED
#: (a reboot, a stray command) stopped, and it feeds the MCU's dead-man and session timers.
HOLD_RESEND_S = 0.25
#: A held SafeStop not acknowledged within this is reported (event, counter, health).
HOLD_ACK_BOUND_S = 0.5
#: The MCU ends a session after 1 s without a valid frame; this long without one from it, ours
#: is surely gone, so the port is reopened and a new handshake made.
REOPEN_AFTER_S = 1.25

SESSION_COUNTERS = (
    "handshakes", "handshake_refusals", "handshake_timeouts", "silences", "session_timeouts", "device_losses",
    "reconnects", "imu_samples", "sonar_samples", "commands_sent", "commands_dropped", "commands_held",
    "mcu_faults", "safe_stops_acked", "safe_stops_held", "safe_stops_unacked", "mcu_session_losses",
)


@dataclass(frozen=True, slots=True)
class McuFault:
    t: float
    code: int
    name: str
    detail: int


class LinkSession:
    def __init__(
        self,
        *,
        silence_periods: float = 3.0,
        handshake_timeout_s: float = 2.0,
        imu_period_s: float = 1 / 30,
        protocol_version: int = p.PROTOCOL_VERSION,
        schema_hash: int = p.SCHEMA_HASH,
    ) -> None:
        self.silence_periods = silence_periods
        self.handshake_timeout_s = handshake_timeout_s
        self.imu_period_s = imu_period_s
        self.protocol_version = protocol_version
        self.schema_hash = schema_hash
        self.state = LinkState.DOWN
        self.reason = "not started"
        self.stream = p.MessageStream(to_mcu=False)
        self.encoder = p.FrameEncoder()
        self.counters: dict[str, int] = dict.fromkeys(SESSION_COUNTERS, 0)
        #: What the MCU said about itself in its HelloAck and Heartbeats.
        self.mcu: dict[str, object] = {}
        #: (state, reason) changes and MCU faults since the transport last drained them.
        self.transitions: list[tuple[LinkState, str]] = []
        self.faults: list[McuFault] = []
        #: (t, kind, message, data) events for the transport to emit, e.g. "safe-stop-unacked".
        self.events: list[tuple[float, str, str, dict[str, object]]] = []
        #: The transport keeps the port open while this is True.
        self.port_open = False
        #: A handshake was accepted and the MCU has not been seen to drop it.
        self.in_session = False
        self._silent_since: float | None = None
        self._was_up = False
        self._handshake_started = 0.0
        self._last_rx = 0.0
        self._next_hello = 0.0
        self._next_heartbeat = 0.0
        self._safe_stop_token = 0
        self._pending_safe_stop: int | None = None
        self._next_safe_stop = 0.0
        self._acked: set[int] = set()
        self._hold: int | None = None
        self._hold_acked = False
        self._hold_since = 0.0
        self._hold_reported = False
        self._next_hold = 0.0

    @property
    def silence_s(self) -> float:
        """No valid frame for this long: reported silent (never longer than :data:`REOPEN_AFTER_S`)."""
        return min(self.silence_periods * self.imu_period_s, REOPEN_AFTER_S)

    @property
    def holding(self) -> bool:
        return self._hold is not None

    # -- the port --------------------------------------------------------------------------------

    def connecting(self, what: str) -> None:
        self._set(LinkState.CONNECTING, what)

    def connected(self, now: float) -> bytes:
        """The port is open: start a fresh handshake. Returns the bytes to write."""
        self.stream.restart()
        self.port_open = True
        self._end_session()
        self._set(LinkState.HANDSHAKING, "port open, waiting for HelloAck")
        self._handshake_started = now
        # The leading 0x00 ends whatever half-frame the MCU may be holding from before.
        return b"\x00" + self._hello(now)

    def lost(self, reason: str) -> None:
        """The device went away (read error, port closed under us)."""
        if self.port_open:
            self.counters["device_losses"] += 1
        self.port_open = False
        self._end_session()
        self._set(LinkState.DOWN, reason)

    def closed(self) -> None:
        """We closed the link on purpose (shutdown): down, but not a loss."""
        self.port_open = False
        self._end_session()
        self._set(LinkState.DOWN, "link closed")

    # -- time and bytes --------------------------------------------------------------------------

    def poll(self, now: float) -> bytes:
        """Time passed: resends, heartbeats and the silence and handshake timeouts."""
        out = b""
        if not self.port_open:
            return out
        if self.state is LinkState.HANDSHAKING:
            if now - self._handshake_started >= self.handshake_timeout_s:
                self.counters["handshake_timeouts"] += 1
                self.port_open = False
                self._set(LinkState.DOWN, f"handshake timeout: no HelloAck within {self.handshake_timeout_s:g} s")
            elif now >= self._next_hello:
                out += self._hello(now)
        elif self.in_session:
            quiet = now - self._last_rx
            if quiet >= REOPEN_AFTER_S:
                self.counters["session_timeouts"] += 1
                self.port_open = False
                self._end_session()
                self._set(LinkState.DOWN, f"no valid frame for {quiet * 1000:.0f} ms: the MCU's session has "
                          "timed out; reopening the port")
                return out
            if self.state is LinkState.UP and quiet >= self.silence_s:
                self.counters["silences"] += 1
                self._silent_since = self._last_rx
                self._set(LinkState.DOWN, f"silent: no valid frame for {quiet * 1000:.0f} ms; port and session kept")
            # Silent or not, the MCU may still hear us: keep its session and any held stop alive.
            if now >= self._next_heartbeat:
                out += self.encoder.encode(p.HostHeartbeat(int(now * 1000) & 0xFFFFFFFF))
                self._next_heartbeat = now + HEARTBEAT_INTERVAL_S
            if self._pending_safe_stop is not None and now >= self._next_safe_stop and self.state is LinkState.UP:
                out += self._safe_stop_frame(now)
            out += self._hold_poll(now)
        return out

    def receive(self, data: bytes, now: float) -> list[ImuSample | SonarSample]:
        samples: list[ImuSample | SonarSample] = []
        if not self.port_open:
            return samples
        for _, message in self.stream.feed(data):
            if isinstance(message, p.HelloAck):
                self._on_hello_ack(message, now)
                continue
            if not self.in_session:
                continue  # leftovers of an earlier session: not ours to trust
            self._last_rx = now
            if self._silent_since is not None:
                gap_ms = (now - self._silent_since) * 1000
                self._silent_since = None
                self._set(LinkState.UP, f"frames again after {gap_ms:.0f} ms; same session")
            if isinstance(message, p.ImuReport):
                self.counters["imu_samples"] += 1
                samples.append(ImuSample(now, message.t_ms, message.yaw / 100, message.pitch / 100, message.roll / 100))
            elif isinstance(message, p.SonarReport):
                self.counters["sonar_samples"] += 1
                distance = math.nan if message.distance_mm == p.NO_ECHO else message.distance_mm / 10
                samples.append(SonarSample(now, message.t_ms, distance))
            elif isinstance(message, p.Heartbeat):
                self._on_heartbeat(message, now)
            elif isinstance(message, p.FaultReport):
                self.counters["mcu_faults"] += 1
                self.faults.append(McuFault(now, message.code, p.FAULT_NAMES.get(message.code, f"fault-{message.code}"), message.detail))
            elif isinstance(message, p.SafeStopAck):
                if message.token == self._pending_safe_stop:
                    self._pending_safe_stop = None
                    self.counters["safe_stops_acked"] += 1
                if message.token == self._hold and not self._hold_acked:
                    self._hold_acked = True
                    self._next_hold = now + HOLD_RESEND_S
                    self.counters["safe_stops_acked"] += 1
                self._acked.add(message.token)
        return samples

    # -- commands --------------------------------------------------------------------------------

    def stop_now(self, now: float) -> bytes:
        """Motors 0 and SafeStop now, then held (see :meth:`poll`) until :meth:`release_stop`."""
        if self._hold is None:
            self._safe_stop_token = (self._safe_stop_token + 1) & 0xFF
            self._hold = self._safe_stop_token
            self._hold_acked = False
            self._hold_since = now
            self._hold_reported = False
            self.counters["safe_stops_held"] += 1
        # Only an acknowledgement of this stop's SafeStop counts for a safe stop that waits on it.
        self._acked.discard(self._hold)
        if not self.in_session:
            return b""  # nobody to tell: a new session starts stopped, and the hold is re-asserted
        self.counters["commands_sent"] += 1
        return self.encoder.encode(p.MotorCommand(0, 0)) + self._hold_frame(now)

    def release_stop(self) -> None:
        """End the hold: no SafeStop goes out any more, and motor and arm commands pass again."""
        self._hold = None
        self._hold_acked = False

    def health(self, now: float) -> list[str]:
        """Why the link is degraded (what the MCU reports, an unacknowledged held stop)."""
        reasons = []
        if self.in_session:
            if self.mcu.get("state_code") == p.MCU_DEADMAN_STOPPED:
                reasons.append("MCU dead-man stopped: no command reached it for 300 ms")
            faults = int(self.mcu.get("faults", 0))  # type: ignore[call-overload]
            for code, name in p.FAULT_NAMES.items():
                if code != p.FAULT_DEADMAN and faults & (1 << (code - 1)):
                    reasons.append(f"MCU fault active: {name}")
        if self._hold is not None and not self._hold_acked and now - self._hold_since >= HOLD_ACK_BOUND_S:
            reasons.append(f"safe stop not acknowledged for {(now - self._hold_since) * 1000:.0f} ms")
        return reasons

    def motors(self, v_left: float, v_right: float) -> bytes:
        return self._command(p.MotorCommand.from_unit(v_left, v_right))

    def arm(self, primitive_index: int) -> bytes:
        if not 0 <= primitive_index <= 0xFF:
            raise ValueError(f"arm primitive index {primitive_index} outside 0..255")
        return self._command(p.ArmPrimitiveCommand(primitive_index))

    def begin_safe_stop(self, now: float) -> tuple[int, bytes]:
        """Start a safe stop; resent by :meth:`poll` until acknowledged. Returns (token, bytes).

        During a hold the held stop is this one: :meth:`stop_now` wrote its SafeStop (or writes it
        right after the next HelloAck) and :meth:`poll` resends it until acknowledged, so its token
        is returned and nothing more is written; a token of its own would put a second SafeStop
        on the wire for the same stop."""
        if self._hold is not None:
            return self._hold, b""
        self._safe_stop_token = (self._safe_stop_token + 1) & 0xFF
        self._pending_safe_stop = self._safe_stop_token
        self._acked.discard(self._safe_stop_token)
        out = self._safe_stop_frame(now) if self.state is LinkState.UP else b""
        return self._safe_stop_token, out

    def safe_stop_acked(self, token: int) -> bool:
        return token in self._acked

    def cancel_safe_stop(self, token: int) -> None:
        """Stop resending (the caller gave up): a late SafeStop must not stop a resumed robot."""
        if self._pending_safe_stop == token:
            self._pending_safe_stop = None

    def all_counters(self) -> dict[str, int]:
        return {**self.stream.all_counters(), **self.counters}

    # -- internals -------------------------------------------------------------------------------

    def _command(self, message: p.Message) -> bytes:
        if self._hold is not None:
            self.counters["commands_held"] += 1  # by the spec they would resume the MCU
            return b""
        if self.state is not LinkState.UP:
            self.counters["commands_dropped"] += 1
            return b""
        self.counters["commands_sent"] += 1
        return self.encoder.encode(message)

    def _hello(self, now: float) -> bytes:
        self._next_hello = now + HELLO_INTERVAL_S
        return self.encoder.encode(p.Hello(self.protocol_version, self.schema_hash))

    def _safe_stop_frame(self, now: float) -> bytes:
        self._next_safe_stop = now + SAFE_STOP_RESEND_S
        assert self._pending_safe_stop is not None
        return self.encoder.encode(p.SafeStop(self._pending_safe_stop))

    def _hold_frame(self, now: float) -> bytes:
        assert self._hold is not None
        self._next_hold = now + (HOLD_RESEND_S if self._hold_acked else SAFE_STOP_RESEND_S)
        return self.encoder.encode(p.SafeStop(self._hold))

    def _hold_poll(self, now: float) -> bytes:
        if self._hold is None:
            return b""
        if not self._hold_acked and not self._hold_reported and now - self._hold_since >= HOLD_ACK_BOUND_S:
            self._hold_reported = True
            self.counters["safe_stops_unacked"] += 1
            waited = (now - self._hold_since) * 1000
            self.events.append((now, "safe-stop-unacked", f"SafeStop not acknowledged after {waited:.0f} ms; "
                                f"still resent every {HOLD_RESEND_S * 1000:.0f} ms", {"token": self._hold}))
        return self._hold_frame(now) if now >= self._next_hold else b""

    def _end_session(self) -> None:
        self.in_session = False
        self._silent_since = None
        self.mcu.pop("state", None)
        self.mcu.pop("state_code", None)
        self.mcu.pop("faults", None)

    def _on_hello_ack(self, ack: p.HelloAck, now: float) -> None:
        if self.state is not LinkState.HANDSHAKING:
            return  # an answer to a Hello resent just before the first answer arrived
        firmware = ack.firmware_id.decode("ascii", "replace")
        if ack.result != p.HELLO_ACCEPTED:
            self.counters["handshake_refusals"] += 1
            self.port_open = False  # reopened after a backoff: the MCU may be re-flashed meanwhile
            why = {p.HELLO_BAD_VERSION: f"protocol version mismatch: MCU {ack.protocol_version}, host {self.protocol_version}",
                   p.HELLO_BAD_SCHEMA: f"schema mismatch: MCU 0x{ack.schema_hash:08X}, host 0x{self.schema_hash:08X}"}
            self._set(LinkState.DOWN, f"MCU {firmware!r} refused the handshake: {why.get(ack.result, f'result {ack.result}')}")
            return
        if ack.imu_period_ms > 0:
            self.imu_period_s = ack.imu_period_ms / 1000
        self.mcu.update(firmware_id=firmware, imu_period_ms=ack.imu_period_ms, sonar_period_ms=ack.sonar_period_ms)
        self.counters["handshakes"] += 1
        if self._was_up:
            self.counters["reconnects"] += 1
        self._was_up = True
        self.in_session = True
        self._last_rx = now
        self._next_heartbeat = now
        if self._hold is not None:
            # A new session starts RUNNING (motors 0): re-assert the held stop at the next poll.
            self._hold_acked = False
            self._hold_since = now
            self._next_hold = now
        self._set(LinkState.UP, f"handshake complete with {firmware!r}")

    def _on_heartbeat(self, beat: p.Heartbeat, now: float) -> None:
        self.mcu.update(state=p.MCU_STATE_NAMES.get(beat.state, str(beat.state)), state_code=beat.state,
                        faults=beat.faults, rx_errors=beat.rx_errors)
        if beat.state == p.MCU_AWAITING_HELLO:
            # The MCU dropped our session (it timed out, or refused another Hello): shake hands again.
            self.counters["mcu_session_losses"] += 1
            self._end_session()
            self._set(LinkState.HANDSHAKING, "MCU lost the session; handshaking again")
            self._handshake_started = now
            self._next_hello = now
        elif self._hold is not None and beat.state != p.MCU_SAFE_STOPPED and self._hold_acked:
            # Something took the MCU out of SAFE_STOPPED while we hold it there: stop it again now.
            self._hold_acked = False
            self._hold_since = now
            self._next_hold = now

    def _set(self, state: LinkState, reason: str) -> None:
        if state is self.state and reason == self.reason:
            return
        self.state, self.reason = state, reason
        self.transitions.append((state, reason))
