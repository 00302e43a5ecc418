"""What every step works with: the link, the builder, the run's findings and its settings."""

from __future__ import annotations

import statistics
from dataclasses import dataclass

from trackd.bringup.builder import Builder, Question
from trackd.bringup.link import RobotLink
from trackd.bringup.results import Findings, StepResult
from trackd.mcu import wire as p


@dataclass
class Bench:
    link: RobotLink
    builder: Builder
    findings: Findings
    #: Where the builder holds a hand in front of the sonar.
    hand_cm: float = 20.0
    #: The tracks' speed while tested on the stand, as a fraction of full speed.
    duty: float = 0.25
    track_s: float = 1.0
    ack: p.HelloAck | None = None
    on_stand: bool = False

    def record(self, result: StepResult) -> StepResult:
        self.findings.steps.append(result)
        self.builder.say(result.line())
        return result

    def say(self, text: str) -> None:
        self.builder.say(text)

    def ask(self, question: Question) -> str:
        return self.builder.ask(question, self.link.pump)

    @property
    def firmware_id(self) -> str:
        return self.ack.firmware_id.decode("ascii", "replace") if self.ack is not None else ""

    def imu_window(self, seconds: float) -> list[p.ImuReport]:
        """The ImuReports of the next ``seconds``."""
        start = self.link.now()
        self.link.pump(seconds)
        return [h.message for h in self.link.of(p.ImuReport, start)]  # type: ignore[misc]

    def faults_since(self, t: float) -> set[int]:
        """Fault codes reported (FaultReport) or active (a Heartbeat's bits) since ``t``."""
        codes = {h.message.code for h in self.link.of(p.FaultReport, t)}  # type: ignore[attr-defined]
        for h in self.link.of(p.Heartbeat, t):
            bits = h.message.faults  # type: ignore[attr-defined]
            codes |= {code for code in p.FAULT_NAMES if bits & (1 << (code - 1))}
        return codes


def median_angle(reports: list[p.ImuReport], axis: str) -> float | None:
    """The median of one axis, in degrees (yaw unwrapped around its first value)."""
    if not reports:
        return None
    values = [getattr(r, axis) / 100 for r in reports]
    if axis != "pitch":
        first = values[0]
        values = [first + wrap_deg(v - first) for v in values]
    return float(statistics.median(values))


def wrap_deg(angle: float) -> float:
    return (angle + 180.0) % 360.0 - 180.0
