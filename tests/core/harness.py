"""A controller fed on virtual time: samples at their rates, a tick every 0.1 s."""

from __future__ import annotations

from dataclasses import dataclass, field

from trackd.config import Config
from trackd.core.controller import Controller
from trackd.interfaces import LinkState, TeleopCommand
from trackd.model.actions import PrimitiveTable
from trackd.model.records import Event, ImuSample, SonarSample, Tick
from trackd_plugins.delivery import DeliveryMission

FORWARD = 5  # arm middle, no steer, forward


class ScriptedPolicy:
    window = 1

    def __init__(self, action=FORWARD):
        self.action = action
        self.resets = 0
        self.steps = 0

    def reset(self):
        self.resets += 1

    def step(self, observation):
        self.steps += 1
        if isinstance(self.action, BaseException):
            raise self.action
        return self.action


class ScriptedTeleop:
    def __init__(self):
        self.command: TeleopCommand | None = None

    async def run(self):
        pass

    def poll(self, now):
        return self.command


@dataclass
class Rig:
    controller: Controller
    policies: dict
    records: list = field(default_factory=list)
    t: float = 0.0
    distance: float = 100.0
    yaw: float = 0.0
    imu_on: bool = True
    sonar_on: bool = True
    _imu_next: float = 0.0
    _sonar_next: float = 0.0

    def run_until(self, t_end: float) -> list[Tick]:
        """Feed samples up to t_end, ticking at every 0.1 s boundary; returns the ticks."""
        ticks = []
        while self.t < t_end - 1e-9:
            next_tick = round(self.t * 10 + 1) / 10
            while self._imu_next <= next_tick + 1e-9:
                if self.imu_on:
                    self.controller.on_imu(ImuSample(self._imu_next, 0, self.yaw, 0.0, 0.0))
                self._imu_next += 1 / 30
            while self._sonar_next <= next_tick + 1e-9:
                if self.sonar_on:
                    self.controller.on_sonar(SonarSample(self._sonar_next, 0, self.distance))
                self._sonar_next += 1 / 20
            self.t = next_tick
            ticks.append(self.controller.tick(self.t))
        return ticks

    def events(self, kind: str) -> list[Event]:
        return [r for r in self.records if isinstance(r, Event) and r.kind == kind]


def make_rig(policy=None, manipulation=None, teleop=None, mission=None, config=None) -> Rig:
    config = config or Config()
    policies = {"mobility": policy or ScriptedPolicy(), "manipulation": manipulation or ScriptedPolicy(4 + 36)}
    records: list = []
    controller = Controller(
        config, PrimitiveTable.default(), mission or DeliveryMission(), policies, teleop, emit=records.append
    )
    controller.on_link_state(LinkState.UP, "test link")
    return Rig(controller, policies, records)
