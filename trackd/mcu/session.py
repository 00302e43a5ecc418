"""The host's side of an MCU session, sans-IO: handshake, silence, samples, commands, safe stop.

The serial transport (plugins/serial_link.py) owns the port and the clock and feeds this object;
every decision — when the link is up, when it is silent, what to resend — is made here, on the
times it is given, so tests run it on virtual time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from trackd import protocol as p
from trackd.interfaces import LinkState
from trackd.records import ImuSample, SonarSample

HELLO_INTERVAL_S = 0.25
HEARTBEAT_INTERVAL_S = 0.25
SAFE_STOP_RESEND_S = 0.05

SESSION_COUNTERS = (
    "handshakes", "handshake_refusals", "handshake_timeouts", "silences", "device_losses", "reconnects",
    "imu_samples", "sonar_samples", "commands_sent", "commands_dropped", "mcu_faults", "safe_stops_acked",
    "mcu_session_losses",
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
        self.stream = p.MessageStream()
        self.encoder = p.FrameEncoder()
        self.counters: dict[str, int] = dict.fromkeys(SESSION_COUNTERS, 0)
        #: What the MCU said about itself in its HelloAck and Heartbeats.
        self.mcu: dict[str, object] = {}
        #: (state, reason) changes and MCU faults since the transport last drained them.
        self.transitions: list[tuple[LinkState, str]] = []
        self.faults: list[McuFault] = []
        self._was_up = False
        self._handshake_started = 0.0
        self._last_rx = 0.0
        self._next_hello = 0.0
        self._next_heartbeat = 0.0
        self._safe_stop_token = 0
        self._pending_safe_stop: int | None = None
        self._next_safe_stop = 0.0
        self._acked: set[int] = set()

    @property
    def silence_s(self) -> float:
        return self.silence_periods * self.imu_period_s

    # -- the port --------------------------------------------------------------------------------

    def connecting(self, what: str) -> None:
        self._set(LinkState.CONNECTING, what)

    def connected(self, now: float) -> bytes:
        """The port is open: start a fresh handshake. Returns the bytes to write."""
        self.stream.restart()
        self._set(LinkState.HANDSHAKING, "port open, waiting for HelloAck")
        self._handshake_started = now
        # The leading 0x00 ends whatever half-frame the MCU may be holding from before.
        return b"\x00" + self._hello(now)

    def lost(self, reason: str) -> None:
        """The device went away (read error, port closed under us)."""
        if self.state in (LinkState.HANDSHAKING, LinkState.UP):
            self.counters["device_losses"] += 1
        self._set(LinkState.DOWN, reason)

    def closed(self) -> None:
        """We closed the link on purpose (shutdown): down, but not a loss."""
        self._set(LinkState.DOWN, "link closed")

    # -- time and bytes --------------------------------------------------------------------------

    def poll(self, now: float) -> bytes:
        """Time passed: resends, heartbeats and the silence and handshake timeouts."""
        out = b""
        if self.state is LinkState.HANDSHAKING:
            if now - self._handshake_started >= self.handshake_timeout_s:
                self.counters["handshake_timeouts"] += 1
                self._set(LinkState.DOWN, f"handshake timeout: no HelloAck within {self.handshake_timeout_s:g} s")
            elif now >= self._next_hello:
                out += self._hello(now)
        elif self.state is LinkState.UP:
            if now - self._last_rx >= self.silence_s:
                self.counters["silences"] += 1
                self._set(LinkState.DOWN, f"silence: no valid frame for {(now - self._last_rx) * 1000:.0f} ms")
                return out
            if now >= self._next_heartbeat:
                out += self.encoder.encode(p.HostHeartbeat(int(now * 1000) & 0xFFFFFFFF))
                self._next_heartbeat = now + HEARTBEAT_INTERVAL_S
            if self._pending_safe_stop is not None and now >= self._next_safe_stop:
                out += self._safe_stop_frame(now)
        return out

    def receive(self, data: bytes, now: float) -> list[ImuSample | SonarSample]:
        samples: list[ImuSample | SonarSample] = []
        if self.state not in (LinkState.HANDSHAKING, LinkState.UP):
            return samples
        for _, message in self.stream.feed(data):
            if isinstance(message, p.HelloAck):
                self._on_hello_ack(message, now)
                continue
            if self.state is not LinkState.UP:
                continue  # leftovers of an earlier session: not ours to trust
            self._last_rx = now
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
                self._acked.add(message.token)
        return samples

    # -- commands --------------------------------------------------------------------------------

    def motors(self, v_left: float, v_right: float) -> bytes:
        return self._command(p.MotorCommand.from_unit(v_left, v_right))

    def arm(self, primitive_index: int) -> bytes:
        if not 0 <= primitive_index <= 0xFF:
            raise ValueError(f"arm primitive index {primitive_index} outside 0..255")
        return self._command(p.ArmPrimitiveCommand(primitive_index))

    def begin_safe_stop(self, now: float) -> tuple[int, bytes]:
        """Start a safe stop; resent by :meth:`poll` until acknowledged. Returns (token, bytes)."""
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

    def _on_hello_ack(self, ack: p.HelloAck, now: float) -> None:
        if self.state is not LinkState.HANDSHAKING:
            return  # an answer to a Hello resent just before the first answer arrived
        firmware = ack.firmware_id.decode("ascii", "replace")
        if ack.result != p.HELLO_ACCEPTED:
            self.counters["handshake_refusals"] += 1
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
        self._last_rx = now
        self._next_heartbeat = now
        self._set(LinkState.UP, f"handshake complete with {firmware!r}")

    def _on_heartbeat(self, beat: p.Heartbeat, now: float) -> None:
        self.mcu.update(state=p.MCU_STATE_NAMES.get(beat.state, str(beat.state)), faults=beat.faults, rx_errors=beat.rx_errors)
        if beat.state == p.MCU_AWAITING_HELLO:
            # The MCU dropped our session (it rebooted or timed out): shake hands again.
            self.counters["mcu_session_losses"] += 1
            self._set(LinkState.HANDSHAKING, "MCU lost the session; handshaking again")
            self._handshake_started = now
            self._next_hello = now

    def _set(self, state: LinkState, reason: str) -> None:
        if state is self.state and reason == self.reason:
            return
        self.state, self.reason = state, reason
        self.transitions.append((state, reason))
