"""Sensor "i2c-imu": an MPU-6050 on the companion computer's I2C bus, as the ``imu`` channel.

For a robot that wires its IMU to the companion computer instead of the MCU:
``[channels] imu = "i2c-imu"`` takes the IMU from here and the link's IMU samples are dropped;
the sonar, tracks and arm stay on the link. It needs the ``i2c`` extra (``pip install
'trackd[i2c]'``, smbus2), imported only when the plugin is built.

The MPU-6050 (the paper's IMU) gives accelerations and angular rates; a complementary filter
turns them into yaw, pitch and roll at ``[imu] rate_hz``: pitch and roll follow the gyro over
short times and the accelerometer's gravity vector over ``tau_s`` and longer, which cancels the
gyro's drift; yaw is the gyro's z rate integrated (the chip has no magnetometer, so yaw drifts
slowly — o_t uses yaw relative to its start, and a run is minutes long). Mount the chip with X
forward, Y left and Z up; the angles then follow docs/protocol.md's ImuReport: yaw positive
counter-clockwise seen from above, pitch positive nose up, roll positive right side down.

Reads run on a thread of their own, so a slow or hung bus never holds the event loop; a read
that fails (``OSError``: a loose wire, a NACK) is counted, its first occurrence logged with its
traceback and reported in ``health()``, and that period has no sample. A bus that stays silent
makes the channel stale, and the watchdog stops the motors as for the link's IMU.
"""

from __future__ import annotations

import asyncio
import math
import os
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from trackd import hookimpl
from trackd.config.settings import setting
from trackd.errors import TrackdError
from trackd.logsetup import get_logger
from trackd.model.records import Event, ImuSample
from trackd.registry import OptionError

if TYPE_CHECKING:
    from trackd.interfaces import PluginContext, SampleSink

WHO_AM_I = 0x75
PWR_MGMT_1 = 0x6B
SMPLRT_DIV = 0x19
CONFIG = 0x1A
GYRO_CONFIG = 0x1B
ACCEL_CONFIG = 0x1C
ACCEL_XOUT_H = 0x3B
#: WHO_AM_I of an MPU-6050 (an MPU-6500/9250 answers 0x70/0x71 and has the same registers here).
KNOWN_IDS = {0x68: "MPU-6050", 0x70: "MPU-6500", 0x71: "MPU-9250"}
#: ±250 °/s full scale: 131 LSB per °/s; ±2 g: 16384 LSB per g.
GYRO_LSB_PER_DPS = 131.0
ACCEL_LSB_PER_G = 16384.0


class Bus(Protocol):
    """What the driver uses of ``smbus2.SMBus``; tests pass a scripted fake."""

    def read_byte_data(self, i2c_addr: int, register: int) -> int: ...
    def write_byte_data(self, i2c_addr: int, register: int, value: int) -> None: ...
    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int) -> list[int]: ...
    def close(self) -> None: ...


@dataclass
class I2cImuOptions:
    #: /dev/i2c-<bus> (1 on a Raspberry Pi's header pins).
    bus: int = setting(1, ge=0, le=255)
    #: 0x68 (AD0 low) or 0x69 (AD0 high).
    address: int = setting(0x68, choices=(0x68, 0x69))
    #: The complementary filter's time constant: the accelerometer corrects pitch and roll over
    #: about this long, the gyro rules below it (0.5 s: a stair edge's 0.5–2 s tilt follows the
    #: gyro, the tracks' vibration does not shake the angles).
    tau_s: float = setting(0.5, gt=0, le=10)
    #: Still samples averaged at start for the gyro's bias (0: none; the robot must stand still).
    calibrate_samples: int = setting(30, ge=0, le=1000)


def open_bus(number: int) -> Bus:
    """``smbus2.SMBus(number)``, each problem one line saying what to do."""
    try:
        import smbus2
    except ImportError:
        raise TrackdError("sensor 'i2c-imu' needs smbus2: pip install 'trackd[i2c]'") from None
    path = f"/dev/i2c-{number}"
    try:
        return smbus2.SMBus(number)
    except FileNotFoundError:
        raise TrackdError(
            f"{path}: no such I2C bus; enable I2C (Raspberry Pi: dtparam=i2c_arm=on) or set "
            "[channels.options.imu] bus"
        ) from None
    except PermissionError:
        raise TrackdError(f"{path}: permission denied; add the daemon's user to group i2c") from None
    except OSError as exc:
        raise TrackdError(f"{path}: cannot open: {exc.strerror or exc}") from None


def _s16(high: int, low: int) -> int:
    value = (high << 8) | low
    return value - 0x10000 if value & 0x8000 else value


class ComplementaryFilter:
    """yaw, pitch, roll in degrees from accelerations (g) and rates (°/s), X fwd, Y left, Z up."""

    def __init__(self, tau_s: float) -> None:
        self.tau_s = tau_s
        self.angles: tuple[float, float, float] | None = None

    def update(self, accel: tuple[float, float, float], gyro: tuple[float, float, float], dt: float) -> tuple[float, float, float]:
        ax, ay, az = accel
        gx, gy, gz = gyro
        acc_pitch = math.degrees(math.atan2(ax, math.hypot(ay, az)))
        acc_roll = math.degrees(math.atan2(ay, az))
        if self.angles is None or dt <= 0:
            yaw = 0.0 if self.angles is None else self.angles[0]
            self.angles = (yaw, acc_pitch, acc_roll)
            return self.angles
        yaw, pitch, roll = self.angles
        alpha = self.tau_s / (self.tau_s + dt)
        # A positive rate about Y (left) tips the nose down, hence −gy for nose-up pitch.
        pitch = alpha * (pitch - gy * dt) + (1 - alpha) * acc_pitch
        roll = alpha * (_near(roll, acc_roll) + gx * dt) + (1 - alpha) * acc_roll
        yaw = _wrap(yaw + gz * dt)
        self.angles = (yaw, pitch, _wrap(roll))
        return self.angles


def _near(angle: float, reference: float) -> float:
    """``angle`` moved by whole turns to within 180° of ``reference`` (roll passes ±180°)."""
    return reference + _wrap(angle - reference)


def _wrap(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


class Mpu6050:
    """The chip's registers: set up once, then one 14-byte burst per sample."""

    def __init__(self, bus: Bus, address: int) -> None:
        self.bus = bus
        self.address = address

    def setup(self, rate_hz: float) -> str:
        ident = self.bus.read_byte_data(self.address, WHO_AM_I)
        if ident not in KNOWN_IDS:
            raise TrackdError(
                f"I2C address {self.address:#04x}: WHO_AM_I is {ident:#04x}, not an MPU-6050 (0x68); "
                "check [channels.options.imu] address and the wiring"
            )
        self.bus.write_byte_data(self.address, PWR_MGMT_1, 0x01)  # awake, clocked by the X gyro's PLL
        self.bus.write_byte_data(self.address, CONFIG, 0x03)  # 44 Hz DLPF: above 15 Hz, below the 30 Hz rate's aliasing
        # 1 kHz internal rate with the DLPF on; sample at a multiple of the read rate.
        self.bus.write_byte_data(self.address, SMPLRT_DIV, max(0, min(255, int(1000 / (4 * rate_hz)) - 1)))
        self.bus.write_byte_data(self.address, GYRO_CONFIG, 0x00)
        self.bus.write_byte_data(self.address, ACCEL_CONFIG, 0x00)
        return KNOWN_IDS[ident]

    def read(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        raw = self.bus.read_i2c_block_data(self.address, ACCEL_XOUT_H, 14)
        if len(raw) != 14:
            raise OSError(f"short read: {len(raw)} of 14 bytes")
        words = [_s16(raw[i], raw[i + 1]) for i in range(0, 14, 2)]
        accel = tuple(w / ACCEL_LSB_PER_G for w in words[0:3])
        gyro = tuple(w / GYRO_LSB_PER_DPS for w in words[4:7])  # words[3] is the temperature
        return accel, gyro  # type: ignore[return-value]


class I2cImu:
    """Implements :class:`trackd.interfaces.Sensor` for the ``imu`` channel."""

    def __init__(self, options: I2cImuOptions, bus: Bus, rate_hz: float, *, emit: Callable[[Any], None] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.options = options
        self.bus = bus
        self.chip = Mpu6050(bus, options.address)
        self.period_s = 1.0 / rate_hz
        self.rate_hz = rate_hz
        self.filter = ComplementaryFilter(options.tau_s)
        self._emit = emit
        self._clock = clock
        self._counters = {"samples": 0, "read_errors": 0}
        self._bias = (0.0, 0.0, 0.0)
        self._last_error: str | None = None
        self._failing = False
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="i2c-imu")

    def counters(self) -> Mapping[str, int]:
        return dict(self._counters)

    def health(self) -> list[str]:
        if not self._failing:
            return []
        return [f"reads failing ({self._counters['read_errors']} so far, last: {self._last_error})"]

    async def run(self, sink: SampleSink) -> None:
        loop = asyncio.get_running_loop()
        if self.options.calibrate_samples:
            await self._calibrate(loop)
        last_t: float | None = None
        deadline = self._clock()
        while True:
            deadline += self.period_s
            now = self._clock()
            if deadline < now:  # a stall (a slow bus): skip the missed periods, keep the phase
                deadline += math.ceil((now - deadline) / self.period_s) * self.period_s
            await asyncio.sleep(deadline - now)
            try:
                accel, gyro = await loop.run_in_executor(self._executor, self.chip.read)
            except OSError as exc:
                self._read_failed(exc)
                continue
            t = self._clock()
            self._failing = False
            gyro = (gyro[0] - self._bias[0], gyro[1] - self._bias[1], gyro[2] - self._bias[2])
            yaw, pitch, roll = self.filter.update(accel, gyro, 0.0 if last_t is None else t - last_t)
            last_t = t
            self._counters["samples"] += 1
            sink.on_imu(ImuSample(t, int(t * 1000), yaw, pitch, roll))

    async def _calibrate(self, loop: asyncio.AbstractEventLoop) -> None:
        sums = [0.0, 0.0, 0.0]
        got = 0
        for _ in range(self.options.calibrate_samples):
            try:
                _, gyro = await loop.run_in_executor(self._executor, self.chip.read)
            except OSError as exc:
                self._read_failed(exc)
            else:
                sums = [s + g for s, g in zip(sums, gyro)]
                got += 1
            await asyncio.sleep(self.period_s)
        if got:
            self._bias = (sums[0] / got, sums[1] / got, sums[2] / got)

    def _read_failed(self, exc: OSError) -> None:
        self._counters["read_errors"] += 1
        self._failing = True
        self._last_error = f"{type(exc).__name__}: {exc}"
        if self._counters["read_errors"] == 1:
            get_logger("trackd.i2c_imu").warning("I2C read failed; counted from now on", error=self._last_error, exc_info=exc)
            if self._emit is not None:
                self._emit(Event(self._clock(), "sensor-error", f"i2c-imu: {self._last_error}", {"channel": "imu"}))

    async def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)
        try:
            self.bus.close()
        except OSError:
            pass  # the bus is going away with the process; nothing left to tell


def make_i2c_imu(options: I2cImuOptions | None, context: PluginContext) -> I2cImu:
    """Opens the bus and sets the chip up now, so a wiring fault is a one-line start-up error."""
    options = options or I2cImuOptions()
    bus = open_bus(options.bus)
    imu = I2cImu(options, bus, context.config.imu.rate_hz, emit=context.emit)
    try:
        imu.chip.setup(imu.rate_hz)
    except OSError as exc:
        bus.close()
        raise TrackdError(
            f"/dev/i2c-{options.bus} address {options.address:#04x}: no answer from the IMU "
            f"({type(exc).__name__}: {exc}); check the wiring and [channels.options.imu] address"
        ) from None
    except BaseException:
        bus.close()
        raise
    return imu


def check_i2c_imu(options: I2cImuOptions | None, context: PluginContext) -> None:
    """For ``trackd config check``: smbus2 importable and the bus device present, nothing opened."""
    options = options or I2cImuOptions()
    try:
        import smbus2  # noqa: F401
    except ImportError:
        raise TrackdError("sensor 'i2c-imu' needs smbus2: pip install 'trackd[i2c]'") from None
    if not os.path.exists(f"/dev/i2c-{options.bus}"):
        raise OptionError("bus", f"/dev/i2c-{options.bus}: no such I2C bus; enable I2C (Raspberry Pi: dtparam=i2c_arm=on)")


@hookimpl
def trackd_register_sensors(register: Callable[..., None]) -> None:
    register("i2c-imu", make_i2c_imu, provides=("imu",), options=I2cImuOptions, check=check_i2c_imu,
             description="MPU-6050 on the companion computer's I2C bus, complementary filter (needs trackd[i2c])")
