"""A robot for the bring-up to meet: its MCU (the firmware in the rig, the simulated MCU on a
pty, or the simulated MCU's firmware model on virtual time), its wiring, and a scripted builder
who does what each question asks to the robot's world and answers from what the world did.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from trackd.bringup.builder import Question
from trackd.model.actions import PrimitiveTable
from trackd.sim.mcu.firmware import FirmwareModel
from trackd.sim.mcu.world import StationaryWorld


class Wiring:
    """The robot as built: the world as it is (what the builder sees and moves), and the MCU's
    view of it through the builder's wiring. ``left=-1`` is a left motor with its leads the other
    way round; ``yaw=-1`` an IMU whose yaw axis is mounted reversed."""

    def __init__(self, world: StationaryWorld, *, left: int = 1, right: int = 1, yaw: int = 1, pitch: int = 1) -> None:
        self.world = world
        self.signs = {"left": left, "right": right, "yaw": yaw, "pitch": pitch}

    # What the IMU measures (the rig's MPU-6050 reads these; the Python MCU read_imu()).
    @property
    def yaw_deg(self) -> float:
        return self.signs["yaw"] * self.world.yaw_deg

    @property
    def pitch_deg(self) -> float:
        return self.signs["pitch"] * self.world.pitch_deg

    @property
    def roll_deg(self) -> float:
        return self.world.roll_deg

    @property
    def time_s(self) -> float:
        return self.world.time_s

    def advance(self, dt: float) -> None:
        self.world.advance(dt)

    def set_motors(self, v_left: float, v_right: float) -> None:
        self.world.set_motors(self.signs["left"] * v_left, self.signs["right"] * v_right)

    def set_arm(self, primitive_index: int) -> None:
        self.world.set_arm(primitive_index)

    def read_imu(self) -> tuple[float, float, float] | None:
        if self.world.imu_silent:
            return None
        return (self.yaw_deg, self.pitch_deg, self.roll_deg)

    def read_sonar(self) -> float | None:
        return self.world.read_sonar()

    def __getattr__(self, name: str) -> Any:  # imu_silent, arm_fault, arm: the world's own
        if name == "robot":
            raise AttributeError(name)
        return getattr(self.world, name)


@dataclass
class ScriptedBuilder:
    """Answers every question from the world: turns and tilts it when asked, holds a hand at the
    distance asked, and says what the tracks and the arm did since the last question."""

    world: StationaryWorld
    on_stand: bool = True
    hand_cm: float = 20.0
    primitives: PrimitiveTable = field(default_factory=PrimitiveTable.default)
    said: list[str] = field(default_factory=list)
    asked: list[str] = field(default_factory=list)
    answers: dict[str, str] = field(default_factory=dict)
    #: Called with each question before it is answered (a test's hook: raise, disconnect, ...).
    before_answer: Callable[[Question], None] | None = None
    _seen_motor_changes: int = 0

    def say(self, text: str) -> None:
        self.said.append(text)

    def ask(self, question: Question, wait: Callable[[float], None]) -> str:
        self.asked.append(question.id)
        if self.before_answer is not None:
            self.before_answer(question)
        world = self.world
        answer = ""
        if question.id == "turn-left":
            self._move(wait, "yaw_deg", 90.0, 1.0)
        elif question.id == "level":
            self._move(wait, "yaw_deg", -world.yaw_deg, 1.0)
        elif question.id == "nose-up":
            self._move(wait, "pitch_deg", 25.0, 0.5)
        elif question.id == "hand":
            self._move(wait, "pitch_deg", -world.pitch_deg, 0.5)
            world.distance_cm = self.hand_cm
        elif question.id == "stand":
            answer = "y" if self.on_stand else "n"
        elif question.id.endswith("-track"):
            answer = self._track(question.id.split("-")[0])
        elif question.id.startswith("arm-"):
            name = question.id[4:]
            answer = "y" if world.arm == self.primitives.names.index(name) else "n"
        elif question.id in ("deadman-stopped", "estop-stopped"):
            answer = "y" if world.motors == (0.0, 0.0) else "n"
        answer = self.answers.get(question.id, answer)
        self._seen_motor_changes = len(world.motor_log)
        return answer

    def _move(self, wait: Callable[[float], None], attr: str, by: float, seconds: float) -> None:
        steps = 20
        for _ in range(steps):
            setattr(self.world, attr, getattr(self.world, attr) + by / steps)
            wait(seconds / steps)

    def _track(self, side: str) -> str:
        changes = self.world.motor_log[self._seen_motor_changes:]
        left = [v for _, v, _ in changes if v != 0]
        right = [v for _, _, v in changes if v != 0]
        mine, other = (left, right) if side == "left" else (right, left)
        if mine:
            return "f" if mine[0] > 0 else "b"
        return "o" if other else "n"


class RigPipe:
    """The firmware in the emulation rig, its UART on the control channel: emulated time."""

    def __init__(self, bridge: Any, *, on_step: Callable[[], None] | None = None) -> None:
        self.bridge = bridge
        self.on_step = on_step
        self.closed = False
        #: Every byte the firmware sent.
        self.received = bytearray()

    def now(self) -> float:
        return float(self.bridge.time_s)

    def exchange(self, data: bytes, wait_s: float) -> bytes:
        end = self.bridge.time_s + wait_s
        out = bytearray(self.bridge.step(data))
        # Back as soon as the firmware said something, as select() returns on a port: the
        # times the steps measure are the emulated ones, not the pump's slices.
        while self.bridge.time_s < end - 1e-9 and not out:
            out += self.bridge.step()
        self.received += out
        if self.on_step is not None:
            self.on_step()
        return bytes(out)

    def close(self) -> None:
        self.closed = True  # the test closes the rig, after it has looked at the world


class ModelPipe:
    """The simulated MCU's firmware (trackd.sim.mcu.firmware), stepped every 5 ms on virtual time."""

    STEP_S = 0.005

    def __init__(self, model: FirmwareModel) -> None:
        self.model = model
        self.t = 0.0
        self.closed = False
        self.written = bytearray()

    def now(self) -> float:
        return self.t

    def exchange(self, data: bytes, wait_s: float) -> bytes:
        self.written += data
        frames = self.model.receive(data, self.t) if data else []
        end = self.t + wait_s
        while True:
            frames += self.model.step(self.t)
            if self.t >= end - 1e-9:
                break
            self.t = min(end, self.t + self.STEP_S)
        if wait_s <= 1e-6:
            self.t += 0.0005  # a write takes a little time: a loop of them still advances
        return b"".join(frames)

    def close(self) -> None:
        self.closed = True


@contextlib.contextmanager
def simulated_mcu_on_pty(world: Any, link_path: str) -> Iterator[Any]:
    """``trackd sim-mcu``'s SimulatedMcu on a pty, served in a thread of its own; yields it."""
    from trackd.sim.mcu.sim import SimulatedMcu

    mcu = SimulatedMcu(world, link_path=link_path)
    stop = threading.Event()
    failure: list[BaseException] = []

    async def serve() -> None:
        task = asyncio.create_task(mcu.serve())
        while not stop.is_set() and not task.done():
            await asyncio.sleep(0.02)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task

    def main() -> None:
        try:
            asyncio.run(serve())
        except BaseException as exc:  # surfaced by the test, never lost in the thread
            failure.append(exc)

    thread = threading.Thread(target=main, name="sim-mcu", daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not os.path.exists(link_path):
        if time.monotonic() > deadline or failure:
            raise AssertionError(f"the simulated MCU did not open {link_path}: {failure}")
        time.sleep(0.01)
    try:
        yield mcu
    finally:
        stop.set()
        thread.join(10)
        mcu.close()
    if failure:
        raise failure[0]
