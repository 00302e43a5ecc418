"""Recording demonstrations and running policies in lockstep: :mod:`trackd.sim.record`'s functions.

A demonstration is exactly what ``trackd sim record`` writes (the same function,
:func:`trackd.sim.record.record_demo`, with the demonstrator of :mod:`trackd.sim.demonstrator`),
named by the reproduction's demo kind; its over-steers are marked in the log and also returned as
spans, which :func:`~trackd_reproduction.demos.trimmed` cuts with ``trackd learn edit``'s functions.
A correction run is ``trackd sim record --correct``'s :func:`trackd.sim.record.record_corrections`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trackd.config import Config
from trackd.sim.course import Course
from trackd.sim.lockstep import CourseResult
from trackd.sim.record import run_policies  # noqa: F401  (the reproduction's closed-loop runs)


@dataclass
class Demo:
    kind: str
    seed: int
    path: Path
    result: CourseResult
    mistakes: float
    #: Over-steered corrections, (start, end) in seconds from the run's start, idle at both ends.
    mistake_spans: list[tuple[float, float]] = field(default_factory=list)
    #: The nominal seed of the demo set it belongs to (a redone demo runs on another seed).
    group: int = 0

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, "seed": self.seed, "file": self.path.name, "mistakes": self.mistakes,
                "outcome": self.result.outcome, "time_s": round(self.result.time_s, 1), "ticks": self.result.ticks,
                "mistake_spans": [[round(a, 2), round(b, 2)] for a, b in self.mistake_spans]}


def record_demo(kind: str, course: Course, seed: int, config: Config, windows: Mapping[str, int], out: Path, *,
                mistakes: float, host: Any, stock: bool = False) -> Demo:
    """One demonstration of ``course`` by the demonstrator (``stock``: the simulator's own scripted
    expert, for the ablation that shows why the demonstrator differs), written to
    ``out``/demo-KIND-sSEED.tdlog, as ``trackd sim record --driver demonstrator|expert`` does."""
    from trackd.sim.record import record_demo as record
    from trackd.sim.session import sim_config

    made = record(course, seed, sim_config(config, policy="idle"), out / f"demo-{kind}-s{seed}.tdlog",
                  driver="expert" if stock else "demonstrator", mistakes=mistakes, windows=windows, host=host,
                  recorder="trackd reproduce")
    return Demo(kind, seed, made.path, made.result, mistakes, made.mistake_spans)


def record_corrections(course: Course, seed: int, config: Config, windows: Mapping[str, int], out: Path, *,
                       host: Any) -> tuple[Demo, Any]:
    """One correction run (``trackd sim record --correct``): ``config``'s learned controllers drive
    ``course``, the demonstrator takes over where they go wrong; written to
    ``out``/corrections-sSEED.tdlog. The second value has the run's ``takeovers`` and
    ``corrected_ticks``."""
    from trackd.sim.record import record_corrections as record

    made = record(course, seed, config, out / f"corrections-s{seed}.tdlog", windows=windows, host=host,
                  recorder="trackd reproduce")
    return Demo("corrections", seed, made.path, made.result, 0.0), made


def relative_spans(run: Any, spans: list[tuple[float, float]]) -> list[tuple[float, float]]:
    origin = min(r.t for r in run.records)
    return [(a - origin, b - origin) for a, b in spans]


def last_idle_time(run: Any) -> float:
    """Seconds from the run's start to its last idle tick (where a merged demo may end)."""
    from trackd.model.actions import IDLE_ID

    origin = min(r.t for r in run.records)
    idle = [t.t for t in run.ticks if t.applied == IDLE_ID]
    return (idle[-1] if idle else origin) - origin
