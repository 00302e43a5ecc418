"""The simulator's world on the far side of the emulation rig.

:class:`FirmwareRig` steps a :class:`~trackd.sim.mcu.rig.Rig` in small fixed steps of emulated
time and, after each, does what the board's parts would: the TB6612FNG's PWM and direction pins
become the world's track speeds, the PCA9685's six pulse widths become an arm primitive, a
falling TRIG is answered with the echo of the world's distance, the BNO055's Euler registers
follow the world's attitude, and the MPU-6050's accelerometer and gyro measure it
(:mod:`trackd.sim.mcu.rig_mpu`: gravity and body rates, with bias and noise). The world advances by exactly the emulated time of each step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from trackd.sim.mcu.elfsym import data_address, read_symbols
from trackd.sim.mcu.rig import RAMEND, Pins, Rig, RigError
from trackd.sim.mcu.rig_mpu import Mpu6050Model, MpuNoise, true_attitude

if TYPE_CHECKING:
    from trackd.sim.mcu.world import WorldPort

#: The firmware's sonar converts at 343 m/s (firmware/avr/sonar.c): 10 mm every 1/0.1715 us.
ECHO_US_PER_CM = 10 / 0.1715
#: An HC-SR04 that hears no echo drops ECHO after about 38 ms.
NO_ECHO_US = 38_000
#: The firmware's stack paint (firmware/avr/main.c, section .init1).
PAINT = 0xA5
#: Joint angle 0..180 degrees = servo pulse 500..2500 us (firmware/avr/servo.c).
SERVO_MIN_US, SERVO_SPAN_US = 500, 2000


def euler_registers(yaw: float, pitch: float, roll: float) -> tuple[int, int, int]:
    """The BNO055's registers 0x1A, 0x1C, 0x1E (1/16 degree) for a world attitude in degrees.

    The chip's heading grows clockwise in 0..360 (the protocol's yaw counter-clockwise); with its
    Windows orientation register 0x1C is the ±90° angle (the protocol's pitch) and 0x1E the ±180°
    one (roll), as firmware/avr/imu.c reads them.
    """
    heading = (-yaw) % 360.0
    return (_q16(heading), _q16(max(-90.0, min(90.0, pitch))), _q16((roll + 180.0) % 360.0 - 180.0))


def _q16(deg: float) -> int:
    return max(-32768, min(32767, int(round(deg * 16)))) if math.isfinite(deg) else 0


def echo_us(distance_cm: float | None) -> int:
    """The echo pulse for a sonar reading: None (the part does not answer) is no pulse at all."""
    if distance_cm is None:
        return 0
    if not math.isfinite(distance_cm) or distance_cm < 0:
        return NO_ECHO_US
    return max(1, min(NO_ECHO_US, int(round(distance_cm * ECHO_US_PER_CM))))


class ArmDecoder:
    """Recognises the arm primitive from the six servo pulses, at the start of its trajectory.

    The firmware moves every joint linearly from the pose it was in to the primitive's target,
    so the first step of a move already points at one target: the primitive whose target lies
    along the direction of motion is the one started (the world times it from then on). A move
    that ends exactly on a target confirms it.
    """

    def __init__(self, targets: Sequence[Sequence[float]], settle_s: float = 0.1) -> None:
        self.targets = [tuple(float(j) for j in t) for t in targets]
        #: Unchanged this long, the arm is at rest (the firmware writes a moving pose every few ms).
        self.settle_s = settle_s
        self.start: tuple[float, ...] | None = None
        self.last: tuple[float, ...] | None = None
        self.changed_at = 0.0
        self.current: int | None = None
        self._last_us: tuple[int, ...] | None = None

    def feed(self, servo_us: Sequence[int], now: float) -> int | None:
        """The primitive now running or reached, once recognised; None while unknown."""
        pulses = tuple(servo_us[:6])
        if pulses == self._last_us and self.start is not None and self.start == self.last:
            return self.current  # at rest and settled: nothing can change (most steps)
        self._last_us = pulses
        if any(us == 0 for us in servo_us[:6]):
            return self.current  # not driven yet (nothing is written before the first command)
        pose = tuple((us - SERVO_MIN_US) * 180.0 / SERVO_SPAN_US for us in servo_us[:6])
        if self.last is None or _dist(pose, self.last) >= 0.05:
            self.last, self.changed_at = pose, now
            if self.start is None:
                self.start = pose
        elif now - self.changed_at >= self.settle_s:
            self.start = pose
        start = self.start or pose
        if start == pose:
            at = [k for k, t in enumerate(self.targets) if _dist(pose, t) < 1.5]
            if at:
                self.current = at[0]
            return self.current
        move = [p - s for p, s in zip(pose, start)]
        moved = math.hypot(*move)
        if moved < 1.0:
            return self.current  # too little yet to tell the direction from the pulses' steps
        best, best_cos = None, 0.99
        for k, t in enumerate(self.targets):
            want = [a - s for a, s in zip(t, start)]
            norm = math.hypot(*want)
            if norm < 1.5:
                continue
            cos = sum(m * w for m, w in zip(move, want)) / (norm * moved)
            if cos > best_cos:
                best, best_cos = k, cos
        if best is not None:
            self.current = best
        return self.current


def _dist(a: Sequence[float], b: Sequence[float]) -> float:
    return max(abs(x - y) for x, y in zip(a, b))


class FirmwareRig:
    """A world and the firmware's rig, stepped together in emulated time."""

    def __init__(self, world: WorldPort, elf: str, *, uart: str = "ctl", speed: str = "max",
                 link: str | None = None, step_us: int = 1000, imu_period_ms: int = 33,
                 rig: str | None = None, mpu_seed: int = 0, mpu_noise: MpuNoise | None = None) -> None:
        self.world = world
        self.elf = elf
        self.symbols = read_symbols(elf)
        self.rig = Rig(elf, uart=uart, speed=speed, link=link, rig=rig)
        self.step_us = step_us
        self.imu_period_s = imu_period_ms / 1000
        primitives = getattr(world, "primitives", None)
        if primitives is None:
            from trackd.model.actions import PrimitiveTable

            primitives = PrimitiveTable.default()
        self.arm = ArmDecoder([p.joints for p in primitives])
        self.time_s = 0.0
        self._echo = 0
        self._next_imu = 0.0
        self._euler = (0, 0, 0)
        self._imu_ok = True
        self.mpu = Mpu6050Model(mpu_seed, mpu_noise if mpu_noise is not None else MpuNoise())
        self.pins: Pins | None = None
        self.motors = (0, 0)
        #: (emulated time, left duty, right duty) at each change of the tracks' drive.
        self.motor_log: list[tuple[float, int, int]] = []

    @property
    def pty(self) -> str | None:
        return self.rig.pty

    def step(self, uart: bytes = b"", step_us: int | None = None) -> bytes:
        """One step (``step_us``, by default the rig's, or less when TRIG fell); returns the
        UART's output (ctl mode)."""
        if self.time_s >= self._next_imu:
            reading = self.world.read_imu()
            # A dropped sample is a chip that does not answer this period.
            self._imu_ok = reading is not None and not getattr(self.world, "imu_silent", False)
            if reading is not None:
                self._euler = euler_registers(*reading)
            self._next_imu += self.imu_period_s
            if self._next_imu <= self.time_s:
                self._next_imu = self.time_s + self.imu_period_s
        arm_ok = not getattr(self.world, "arm_fault", False)
        mpu = self.mpu
        mpu.update(self.time_s, true_attitude(self.world))
        pins, out = self.rig.step(self.step_us if step_us is None else step_us, uart=uart, echo_us=self._echo, euler=self._euler,
                                  imu_ok=self._imu_ok, arm_ok=arm_ok, mpu=(*mpu.accel_g, *mpu.gyro_dps, mpu.temp_c))
        if pins.crashed:
            raise RigError(f"{self.elf}: the emulated core stopped at {pins.time_s:.6f} s "
                           "(an invalid instruction, or sleep with interrupts off)")
        self._echo = echo_us(self.world.read_sonar()) if pins.triggered else 0
        dt = pins.time_s - self.time_s
        self.time_s = pins.time_s
        self._apply(pins)
        self.world.advance(dt)
        self.pins = pins
        return out

    def _apply(self, pins: Pins) -> None:
        duty = pins.motor_duty()
        if duty != self.motors:
            self.motors = duty
            self.motor_log.append((pins.time_s, *duty))
            self.world.set_motors(duty[0] / 255, duty[1] / 255)
        primitive = self.arm.feed(pins.servo_us, pins.time_s)
        if primitive is not None and primitive != getattr(self.world, "arm_index", getattr(self.world, "arm", None)):
            self.world.set_arm(primitive)

    def run_for(self, seconds: float, uart: bytes = b"") -> bytes:
        """Steps until ``seconds`` more of emulated time have passed; the UART's output."""
        end = self.time_s + seconds
        out = bytearray(self.step(uart))
        while self.time_s < end - 1e-9:
            out += self.step()
        return bytes(out)

    # -- the firmware's memory -------------------------------------------------------------------

    def read_symbol(self, name: str) -> bytes:
        sym = self.symbols.get(name)
        if sym is None:
            raise RigError(f"{self.elf}: no symbol {name!r}; is it the trackd firmware (firmware/src/stats.h)?")
        return self.rig.read(data_address(sym), sym.size)

    def fw_stats(self, fields: Sequence[str]) -> dict[str, int]:
        """The firmware's ``fw_stats`` counters, named in their struct order (uint32 each)."""
        raw = self.read_symbol("fw_stats")
        return {name: int.from_bytes(raw[4 * i:4 * i + 4], "little") for i, name in enumerate(fields)}

    def stack_high_water(self) -> int:
        """Bytes of stack ever used: RAMEND+1 minus the lowest address no longer painted 0xA5."""
        start = data_address(self.symbols["__heap_start"]) if "__heap_start" in self.symbols else 0x100
        ram = self.rig.read(start, RAMEND + 1 - start)
        for i, b in enumerate(ram):
            if b != PAINT:
                return RAMEND + 1 - (start + i)
        return 0

    def close(self) -> None:
        self.rig.close()

    def __enter__(self) -> FirmwareRig:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def still_yaw(elf: str, seconds: float, *, seed: int = 0, noise: MpuNoise | None = None,
              step_us: int = 10_000, rig: str | None = None) -> list[tuple[float, int]]:
    """(emulated time, yaw in hundredths of a degree) of every ImuReport of a robot standing still.

    The firmware runs in a session (a Hello, then a HostHeartbeat every 250 ms, no command: the
    dead-man holds the tracks) for ``seconds`` of emulated time from power-up, so the MPU-6050
    build's yaw drift is what its bias calibration and the gyro's noise leave.
    """
    from trackd.mcu import wire
    from trackd.sim.mcu.world import StationaryWorld

    encoder, stream = wire.FrameEncoder(), wire.MessageStream(to_mcu=False)
    yaw: list[tuple[float, int]] = []
    world = StationaryWorld()
    with FirmwareRig(world, elf, step_us=step_us, rig=rig, mpu_seed=seed, mpu_noise=noise) as fr:
        fr.run_for(0.05)  # boot
        frame = encoder.encode(wire.Hello(wire.PROTOCOL_VERSION, wire.SCHEMA_HASH))
        next_beat = 0.3
        while fr.time_s < seconds:
            for _, m in stream.feed(fr.step(frame)):
                if isinstance(m, wire.ImuReport):
                    yaw.append((fr.time_s, m.yaw))
            frame = b""
            if fr.time_s >= next_beat:
                frame = encoder.encode(wire.HostHeartbeat(int(fr.time_s * 1000)))
                next_beat += 0.25
    return yaw
