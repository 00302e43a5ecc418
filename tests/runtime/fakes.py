"""A fake MCU link (samples from a still robot, commands recorded) and a plugin registering it."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Mapping

from trackd import hookimpl
from trackd.config import Config, parse_config
from trackd.interfaces import LinkState, SampleSink
from trackd.model.records import ImuSample, SonarSample


class FakeLink:
    def __init__(self, distance_cm: float = 100.0, ack_safe_stop: bool = True) -> None:
        self.distance_cm = distance_cm
        self.ack_safe_stop = ack_safe_stop
        self._state = LinkState.DOWN
        self.motors: list[tuple[float, float]] = []
        self.arm: list[int] = []
        self.safe_stops = 0
        #: (what, time.monotonic()) of each stop_now/release_stop, in order
        self.stops: list[tuple[str, float]] = []
        self.held = False
        self.health_reasons: list[str] = []
        self.closed = False
        self.sending = True
        self.sink: SampleSink | None = None
        self.up = asyncio.Event()

    @property
    def state(self) -> LinkState:
        return self._state

    @property
    def moving(self) -> bool:
        """What the MCU is doing now: the last motor command."""
        return bool(self.motors) and self.motors[-1] != (0.0, 0.0)

    def counters(self) -> Mapping[str, int]:
        return {"motor_commands": len(self.motors), "safe_stops": self.safe_stops}

    def set_state(self, state: LinkState, reason: str) -> None:
        self._state = state
        if self.sink is not None:
            self.sink.on_link_state(state, reason)

    async def run(self, sink: SampleSink) -> None:
        self.sink = sink
        self.set_state(LinkState.UP, "fake link up")
        self.up.set()
        n = 0
        while True:
            await asyncio.sleep(1 / 60)
            now = time.monotonic()
            if self.sending:
                if n % 2 == 0:
                    sink.on_imu(ImuSample(now, n, 10.0, 0.0, 0.0))
                if n % 3 == 0:
                    sink.on_sonar(SonarSample(now, n, self.distance_cm))
            n += 1

    def send_motors(self, v_left: float, v_right: float) -> None:
        if self._state == LinkState.UP and not self.held:
            self.motors.append((v_left, v_right))

    def send_arm(self, primitive_index: int) -> None:
        if self._state == LinkState.UP and not self.held:
            self.arm.append(primitive_index)

    def stop_now(self) -> None:
        if not self.held:
            self.stops.append(("stop", time.monotonic()))
            if self._state == LinkState.UP:
                self.motors.append((0.0, 0.0))
        self.held = True

    def release_stop(self) -> None:
        if self.held:
            self.stops.append(("release", time.monotonic()))
        self.held = False

    def health(self) -> list[str]:
        return list(self.health_reasons)

    async def safe_stop(self, timeout_s: float) -> bool:
        self.safe_stops += 1
        self.motors.append((0.0, 0.0))
        await asyncio.sleep(0)
        return self.ack_safe_stop and self._state == LinkState.UP

    async def close(self) -> None:
        self.closed = True
        self._state = LinkState.DOWN


class ForwardPolicy:
    window = 1

    def __init__(self) -> None:
        self.action: object = 5
        self.delay_s = 0.0

    def reset(self) -> None:
        pass

    def step(self, observation):
        if self.delay_s:
            time.sleep(self.delay_s)
        if isinstance(self.action, BaseException):
            raise self.action
        return self.action


class FakePlugin:
    """Registers transport ``fake`` and policy ``forward``; the test reads ``.link``/``.policy``."""

    def __init__(self) -> None:
        self.link = FakeLink()
        self.policy = ForwardPolicy()

    @hookimpl
    def trackd_register_transports(self, register):
        register("fake", lambda options, context: self.link, description="test link")

    @hookimpl
    def trackd_register_policies(self, register):
        register("forward", lambda options, context: self.policy, description="test policy")


def make_config(tmp_path, **extra) -> Config:
    """A config on the fake link and the forward policy, no socket, no log; ``extra`` merges sections."""
    data = {
        "daemon": {"runtime_dir": str(tmp_path), "state_dir": str(tmp_path), "shutdown_stage_s": 1.0},
        "link": {"transport": "fake"},
        "mission": {"controller": "delivery"},
        "policies": {"mobility": {"plugin": "forward"}, "manipulation": {"plugin": "idle"}},
        "control": {"socket": ""},
        "log": {"sinks": []},
    }
    for key, value in extra.items():
        data[key] = {**data.get(key, {}), **value}
    return parse_config(data)


class FakeI2cBus:
    """An MPU-6050 on a scripted bus: WHO_AM_I answers, each 14-byte burst reads ``accel`` (g)
    and ``gyro`` (°/s). ``fail`` makes reads raise the kernel's NACK error; ``hang()`` blocks
    them (a silent device) until ``resume()``."""

    def __init__(self, accel=(0.0, 0.0, 1.0), gyro=(0.0, 0.0, 0.0), who_am_i: int = 0x68) -> None:
        import threading

        self.accel = accel
        self.gyro = gyro
        self.who_am_i = who_am_i
        self.fail = False
        self.writes: list[tuple[int, int, int]] = []
        self.reads = 0
        self.closed = False
        self._flowing = threading.Event()
        self._flowing.set()

    def hang(self) -> None:
        self._flowing.clear()

    def resume(self) -> None:
        self._flowing.set()

    def read_byte_data(self, i2c_addr: int, register: int) -> int:
        assert register == 0x75, f"unexpected byte read of register {register:#x}"
        return self.who_am_i

    def write_byte_data(self, i2c_addr: int, register: int, value: int) -> None:
        self.writes.append((i2c_addr, register, value))

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int) -> list[int]:
        assert (register, length) == (0x3B, 14)
        self._flowing.wait()
        self.reads += 1
        if self.fail:
            raise OSError(121, "Remote I/O error")
        words = [round(a * 16384) for a in self.accel] + [0] + [round(g * 131) for g in self.gyro]
        out: list[int] = []
        for w in words:
            w &= 0xFFFF
            out += [w >> 8, w & 0xFF]
        return out

    def close(self) -> None:
        self.closed = True
        self._flowing.set()
