"""A fake MCU link (samples from a still robot, commands recorded) and a plugin registering it."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Mapping

from trackd import hookimpl
from trackd.config import Config, parse_config
from trackd.interfaces import LinkState, SampleSink
from trackd.records import ImuSample, SonarSample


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

    def ended(self) -> str | None:
        return None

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
