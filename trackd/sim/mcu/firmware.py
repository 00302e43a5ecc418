"""What the MCU firmware does, as docs/protocol.md specifies it, sans-IO.

:class:`FirmwareModel` takes received bytes and the MCU's time and returns the frames to send;
it applies commands to a :class:`~trackd.sim.mcu.world.WorldPort`, enforces the handshake, the
300 ms dead-man rule and the 1 s session timeout, and schedules the periodic reports. The pty
server (:mod:`trackd.sim.mcu.sim`) drives it on the wall clock; tests drive it on virtual time.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from trackd.mcu import wire as p

if TYPE_CHECKING:
    from trackd.sim.mcu.world import WorldPort

DEADMAN_S = 0.300
SESSION_TIMEOUT_S = 1.000
#: Heartbeats are never more than this apart in a session (docs/protocol.md, "Rates", N5); a
#: driver that checks only every few ms passes ``heartbeat_margin_s`` to schedule them earlier.
HEARTBEAT_S = 0.200
#: Periods in a row without a reading before FaultReport code 4 (IMU) or 5 (sonar).
IMU_SILENT_PERIODS = 10
SONAR_SILENT_PERIODS = 10


def pwm_duty(value: int) -> int:
    """An 8-bit PWM duty from a MotorCommand value (−1000..1000), as C computes it with a 32-bit
    intermediate: ``(int32_t)value * 255 / 1000`` truncates toward zero; the sign is direction."""
    product = value * 255
    return abs(product) // 1000 * (1 if product >= 0 else -1)


class FirmwareModel:
    def __init__(
        self,
        world: WorldPort,
        *,
        imu_period_ms: int = 33,
        sonar_period_ms: int = 50,
        primitive_count: int = 5,
        firmware_id: bytes = b"trackd-sim 1",
        protocol_version: int = p.PROTOCOL_VERSION,
        schema_hash: int = p.SCHEMA_HASH,
        now: float = 0.0,
        heartbeat_margin_s: float = 0.0,
    ) -> None:
        self.world = world
        self.heartbeat_margin_s = heartbeat_margin_s
        self.imu_period_s = imu_period_ms / 1000
        self.sonar_period_s = sonar_period_ms / 1000
        self.primitive_count = primitive_count
        self.firmware_id = firmware_id
        self.protocol_version = protocol_version
        self.schema_hash = schema_hash
        self.state = p.MCU_AWAITING_HELLO
        self.faults = 0
        self.stream = p.MessageStream(to_mcu=True)
        self.encoder = p.FrameEncoder()
        self.motors = (0, 0)
        self.arm = -1
        self.sessions = 0
        #: Bytes lost on receive (the UART overran while the MCU was hung): fault code 3.
        self.rx_overflows = 0
        self._world_now = now
        self._last_command = now
        self._last_rx = now
        self._safe_stopped_at = now
        self._next_imu = self._next_sonar = self._next_heartbeat = now
        self._imu_misses = 0
        self._sonar_misses = 0
        self._oversize_seen = 0
        self._overflows_seen = 0
        #: What the last Heartbeat said: a change of either is reported at once.
        self._beat = (p.MCU_AWAITING_HELLO, 0)
        self._pending: list[bytes] = []

    # -- inputs ----------------------------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> list[bytes]:
        """Bytes from the host; returns the frames to send in answer.

        A read may hold several frames: each is handled in turn, with the changes it made said
        at once after it, as the firmware does byte by byte (a valid frame clears fault 3, the
        oversize one after it raises it again, and each change is its own Heartbeat).
        """
        self._advance_world(now)
        start = 0
        while start < len(data):
            end = data.find(0, start)
            end = len(data) if end < 0 else end + 1
            self._receive_frame(data[start:end], now)
            start = end
        self._check_overflow(now)
        return self._take(now)

    def _receive_frame(self, piece: bytes, now: float) -> None:
        # Only well-formed messages for the MCU come out of the stream (docs/protocol.md §2);
        # everything else is discarded, counted in rx_errors, and keeps no session open.
        for _, message in self.stream.feed(piece):
            self._last_rx = now
            if self.faults & _bit(p.FAULT_RX_OVERFLOW):
                self._clear_fault(p.FAULT_RX_OVERFLOW)
            if isinstance(message, p.Hello):
                self._on_hello(message, now)
            elif self.state != p.MCU_AWAITING_HELLO:
                self._on_command(message, now)
        self._check_overflow(now)
        self._report_changes(now)

    def step(self, now: float) -> list[bytes]:
        """Time passed: the dead-man and session rules, then whatever reports are due."""
        self._advance_world(now)
        self._check_overflow(now)
        if self.state != p.MCU_AWAITING_HELLO and now - self._last_rx >= SESSION_TIMEOUT_S:
            self._stop_motors()
            self.state = p.MCU_AWAITING_HELLO
            return self._take(now)
        if self.state == p.MCU_RUNNING and now - self._last_command >= DEADMAN_S:
            self._stop_motors()
            self.state = p.MCU_DEADMAN_STOPPED
            self._raise_fault(p.FAULT_DEADMAN, int((now - self._last_command) * 1000), now)
        if self.state != p.MCU_AWAITING_HELLO:
            self._arm_check(now)
            self._reports(now)
        return self._take(now)

    # -- handshake and commands ------------------------------------------------------------------

    def _on_hello(self, hello: p.Hello, now: float) -> None:
        if hello.protocol_version != self.protocol_version:
            result = p.HELLO_BAD_VERSION
        elif hello.schema_hash != self.schema_hash:
            result = p.HELLO_BAD_SCHEMA
        else:
            result = p.HELLO_ACCEPTED
        # A Hello always starts over from standstill, whatever the previous session left running;
        # a refused one ends the session (its Heartbeat of state 0 tells the old host at once).
        in_session = self.state != p.MCU_AWAITING_HELLO
        tripped = self.state == p.MCU_DEADMAN_STOPPED
        self._stop_motors()
        self.state = p.MCU_AWAITING_HELLO
        self._send(p.HelloAck(self.protocol_version, self.schema_hash, result,
                              round(self.imu_period_s * 1000), round(self.sonar_period_s * 1000), self.firmware_id))
        if result == p.HELLO_ACCEPTED:
            self.sessions += 1
            self._clear_fault(p.FAULT_BAD_COMMAND)
            if not in_session:
                # A Hello never feeds the dead-man: the timer starts with the session, and a
                # Hello within a session leaves it (and a tripped dead-man) as it was.
                self._last_command = now
                self._clear_fault(p.FAULT_DEADMAN)
                tripped = False
            self.state = p.MCU_DEADMAN_STOPPED if tripped else p.MCU_RUNNING
            self._next_imu = now + self.imu_period_s
            self._next_sonar = now + self.sonar_period_s
            self._next_heartbeat = now

    def _on_command(self, message: p.Message, now: float) -> None:
        if not self._valid(message):
            self._raise_fault(p.FAULT_BAD_COMMAND, message.ID, now)
            return
        if isinstance(message, p.HostHeartbeat):
            return  # keeps the session open (via _last_rx), never the motors running
        self._last_command = now
        self._clear_fault(p.FAULT_DEADMAN)
        self._clear_fault(p.FAULT_BAD_COMMAND)
        was_safe_stopped = self.state == p.MCU_SAFE_STOPPED
        self.state = p.MCU_RUNNING
        if isinstance(message, p.MotorCommand):
            self.motors = (message.left, message.right)
            self.world.set_motors(message.left / 1000, message.right / 1000)
        elif isinstance(message, p.ArmPrimitiveCommand):
            # The primitive running or last completed is not restarted (the host repeats it
            # every tick); one interrupted by a stop, or moved away from by joints, is.
            if message.primitive != self.arm:
                self.arm = message.primitive
                self.world.set_arm(message.primitive)
        elif isinstance(message, p.ArmJointsCommand):
            set_joints = getattr(self.world, "set_arm_joints", None)
            if set_joints is not None:
                joints = (message.j1, message.j2, message.j3, message.j4, message.j5, message.j6)
                set_joints(tuple(j / 10 for j in joints), message.moving_time_ms / 1000)
            self.arm = -1
        elif isinstance(message, p.SafeStop):
            self._stop_motors()
            self.state = p.MCU_SAFE_STOPPED
            if not was_safe_stopped:
                self._safe_stopped_at = now
            # Every SafeStop is answered; t_ms says when the motors stopped, not when it was repeated.
            self._send(p.SafeStopAck(message.token, _ms(self._safe_stopped_at)))

    def _valid(self, message: p.Message) -> bool:
        if isinstance(message, p.MotorCommand):
            return -1000 <= message.left <= 1000 and -1000 <= message.right <= 1000
        if isinstance(message, p.ArmPrimitiveCommand):
            return message.primitive < self.primitive_count
        if isinstance(message, p.ArmJointsCommand):
            joints = (message.j1, message.j2, message.j3, message.j4, message.j5, message.j6)
            return all(j <= 1800 for j in joints) and 1 <= message.moving_time_ms <= 60000
        return True

    # -- outputs ---------------------------------------------------------------------------------

    def _reports(self, now: float) -> None:
        if now >= self._next_imu:
            reading = self.world.read_imu()
            if reading is None:
                self._imu_misses += 1
                if self._imu_misses == IMU_SILENT_PERIODS:
                    self._raise_fault(p.FAULT_IMU, 0, now)
            else:
                self._clear_fault(p.FAULT_IMU)
                self._imu_misses = 0
                yaw, pitch, roll = reading
                self._send(p.ImuReport(_ms(now), _wrapped_cdeg(yaw), _clamped_cdeg(pitch, 9000), _wrapped_cdeg(roll)))
            self._next_imu = _next_deadline(self._next_imu, self.imu_period_s, now)
        if now >= self._next_sonar:
            distance = self.world.read_sonar()
            if distance is None:  # the sensor never answered (not the same as "no echo")
                self._sonar_misses += 1
                if self._sonar_misses == SONAR_SILENT_PERIODS:
                    self._raise_fault(p.FAULT_SONAR, 0, now)
            else:
                self._clear_fault(p.FAULT_SONAR)
                self._sonar_misses = 0
                self._send(p.SonarReport(_ms(now), _distance_mm(distance)))
            self._next_sonar = _next_deadline(self._next_sonar, self.sonar_period_s, now)
        if now >= self._next_heartbeat:
            self._heartbeat(now)

    def _heartbeat(self, now: float) -> None:
        errors = self.stream.discarded()
        self._send(p.Heartbeat(_ms(now), self.state, self.faults, min(errors, 0xFFFF)))
        self._beat = (self.state, self.faults)
        self._next_heartbeat = now + HEARTBEAT_S - self.heartbeat_margin_s

    def _raise_fault(self, code: int, detail: int, now: float) -> None:
        """FaultReport for code 2 on every rejected command; for the others when the bit sets."""
        if code != p.FAULT_BAD_COMMAND and self.faults & _bit(code):
            return
        self.faults |= _bit(code)
        self._send(p.FaultReport(_ms(now), code, min(max(detail, 0), 0xFFFF)))

    def _clear_fault(self, code: int) -> None:
        self.faults &= ~_bit(code)

    def _check_overflow(self, now: float) -> None:
        oversize = self.stream.decoder.counters["oversize"]
        if oversize != self._oversize_seen or self.rx_overflows != self._overflows_seen:
            self._oversize_seen, self._overflows_seen = oversize, self.rx_overflows
            if self.state != p.MCU_AWAITING_HELLO:
                self._raise_fault(p.FAULT_RX_OVERFLOW, 0, now)

    def _arm_check(self, now: float) -> None:
        # The arm's servo driver stopped answering (the world says so; a real MCU sees a NACK).
        if getattr(self.world, "arm_fault", False):
            self._raise_fault(p.FAULT_ARM, 0, now)
        else:
            self._clear_fault(p.FAULT_ARM)

    def _stop_motors(self) -> None:
        # "Arm hold": the arm stays where it is (the world has no finer notion of it), and the
        # interrupted primitive is forgotten so that the next command for it starts it again.
        self.motors = (0, 0)
        self.arm = -1
        self.world.set_motors(0.0, 0.0)

    def _advance_world(self, now: float) -> None:
        if now > self._world_now:
            self.world.advance(now - self._world_now)
            self._world_now = now

    def _send(self, message: p.Message) -> None:
        self._pending.append(self.encoder.encode(message))

    def _report_changes(self, now: float) -> None:
        # A change of state or faults is reported at once — including the end of a session (the
        # one Heartbeat of state 0), but nothing while no session is open.
        if (self.state, self.faults) != self._beat and not (
            self.state == p.MCU_AWAITING_HELLO and self._beat[0] == p.MCU_AWAITING_HELLO
        ):
            self._heartbeat(now)

    def _take(self, now: float) -> list[bytes]:
        self._report_changes(now)
        out, self._pending = self._pending, []
        return out


def _bit(code: int) -> int:
    return 1 << (code - 1)


def _ms(now: float) -> int:
    return int(now * 1000) & 0xFFFFFFFF


def _next_deadline(deadline: float, period: float, now: float) -> float:
    # Absolute deadlines keep the rate exact; after a long pause, skip the missed samples.
    deadline += period
    return deadline if deadline > now else now + period


def _wrapped_cdeg(angle: float) -> int:
    if not math.isfinite(angle):
        return 0
    wrapped = (angle + 180.0) % 360.0 - 180.0
    cdeg = int(round(wrapped * 100))
    return -18000 if cdeg >= 18000 else cdeg


def _clamped_cdeg(angle: float, limit: int) -> int:
    if not math.isfinite(angle):
        return 0
    return max(-limit, min(limit, int(round(angle * 100))))


def _distance_mm(cm: float) -> int:
    if not math.isfinite(cm) or cm < 0:
        return p.NO_ECHO
    return min(int(round(cm * 10)), p.NO_ECHO - 1)
