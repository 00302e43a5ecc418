"""Recording demonstrations and running policies in lockstep, assembled as the daemon assembles them.

A demonstration is a lockstep run of the daemon's controller (``trackd.sim.session``) with the
demonstrator of :mod:`trackd_reproduction.demonstrator` as its teleop source, written through the
frame log's :class:`~trackd.log.writer.LogWriter`: exactly what ``trackd sim record`` writes, plus
the spans of the demonstrator's over-steers, which :func:`trim` cuts with ``trackd learn edit``'s
functions.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trackd.config import Config
from trackd.sim.course import Course
from trackd.sim.lockstep import LockstepRunner, RunResult
from trackd_reproduction.demonstrator import BracedExpert, CorrectingTeleop, DemoTeleop, demonstrator_options


@dataclass
class Demo:
    kind: str
    seed: int
    path: Path
    result: RunResult
    mistakes: float
    #: Over-steered corrections, (start, end) in seconds from the run's start, idle at both ends.
    mistake_spans: list[tuple[float, float]] = field(default_factory=list)
    #: The nominal seed of the demo set it belongs to (a redone demo runs on another seed).
    group: int = 0

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, "seed": self.seed, "file": self.path.name, "mistakes": self.mistakes,
                "outcome": self.result.outcome, "time_s": round(self.result.time_s, 1), "ticks": self.result.ticks,
                "mistake_spans": [[round(a, 2), round(b, 2)] for a, b in self.mistake_spans]}


def _runner(world: Any, controller: Any, config: Config, trace: bool = False) -> LockstepRunner:
    return LockstepRunner(world, controller, imu_hz=config.imu.rate_hz, sonar_hz=config.sonar.rate_hz,
                          tick_hz=config.tick.rate_hz, trace=trace)


def _logged_run(course: Course, seed: int, config: Config, path: Path, expert: dict[str, Any], host: Any,
                make_teleop: Any) -> tuple[RunResult, Any]:
    """A lockstep run of ``config`` on ``course`` written to ``path``, the teleop source built by
    ``make_teleop(world, controller)``; its policies are closed afterwards."""
    from trackd.log.header import make_header
    from trackd.log.writer import LogWriter
    from trackd.sim import build_world
    from trackd.sim.session import build_controller

    world = build_world(course, seed, primitives=host.primitives())
    header = make_header(config, course=course.to_dict(), seed=seed, recorder="trackd reproduce", expert=expert)
    with LogWriter(path, header) as writer:
        controller = build_controller(world, config, emit=writer.write, host=host)
        teleop = controller.teleop = make_teleop(world, controller)
        try:
            result = _runner(world, controller, config).run()
        finally:
            _close(controller)
    return result, teleop


def record_demo(kind: str, course: Course, seed: int, config: Config, windows: Mapping[str, int], out: Path, *,
                mistakes: float, host: Any, stock: bool = False) -> Demo:
    """One demonstration of ``course`` by the demonstrator (``stock``: the simulator's own scripted
    expert, for the ablation that shows why the demonstrator differs), written to
    ``out``/demo-KIND-sSEED.tdlog."""
    from trackd.sim.expert import ExpertOptions, ScriptedExpert
    from trackd.sim.session import sim_config

    path = out / f"demo-{kind}-s{seed}.tdlog"
    expert_options = ExpertOptions(seed=seed, mistakes=mistakes) if stock else demonstrator_options(seed, mistakes)
    expert = {"seed": seed, "mistakes": mistakes, "demonstrator": "stock" if stock else "braced", "windows": dict(windows)}
    result, teleop = _logged_run(course, seed, sim_config(config, policy="idle"), path, expert, host, lambda world, c: DemoTeleop(
        (ScriptedExpert if stock else BracedExpert)(world, expert_options), c.mission, dict(windows)))
    return Demo(kind, seed, path, result, mistakes, list(teleop.mistake_spans))


def record_corrections(course: Course, seed: int, config: Config, windows: Mapping[str, int], out: Path, *,
                       host: Any) -> tuple[Demo, CorrectingTeleop]:
    """One correction run: ``config``'s learned controllers drive ``course``, the demonstrator
    (no mistakes) takes over where they go wrong; written to ``out``/corrections-sSEED.tdlog.
    The run counts whatever its outcome: every tick the demonstrator drove is a label."""
    from dataclasses import replace

    from trackd.config import TeleopSection

    path = out / f"corrections-s{seed}.tdlog"
    expert = {"seed": seed, "mistakes": 0.0, "demonstrator": "braced", "corrections": True, "windows": dict(windows)}
    result, teleop = _logged_run(course, seed, replace(config, teleop=TeleopSection("")), path, expert, host,
                                 lambda world, c: CorrectingTeleop(BracedExpert(world, demonstrator_options(seed, 0.0)),
                                                                   c, dict(windows)))
    return Demo("corrections", seed, path, result, 0.0), teleop


def _close(controller: Any) -> None:
    for policy in {id(p): p for p in controller.policies.values()}.values():
        close = getattr(policy, "close", None)
        if close is not None:
            close()


def run_policies(course: Course, seed: int, config: Config, policies: Mapping[str, Any] | None = None, *,
                 host: Any, trace: bool = False, emit: Any = None) -> RunResult:
    """A lockstep run of ``config`` with no teleop; ``policies`` replaces the config's (by mode).

    Policies built in code (the ablations' stateful LSTM) run under the same controller, mission
    controller and arbiter as the plugins the config names.
    """
    from dataclasses import replace

    from trackd.config import TeleopSection
    from trackd.sim import build_world
    from trackd.sim.session import build_controller

    config = replace(config, teleop=TeleopSection(""))
    world = build_world(course, seed, primitives=host.primitives())
    controller = build_controller(world, config, emit=emit, host=host)
    if policies is not None:
        controller.policies = dict(policies)
    try:
        return _runner(world, controller, config, trace).run()
    finally:
        _close(controller)


def relative_spans(run: Any, spans: list[tuple[float, float]]) -> list[tuple[float, float]]:
    origin = min(r.t for r in run.records)
    return [(a - origin, b - origin) for a, b in spans]


def last_idle_time(run: Any) -> float:
    """Seconds from the run's start to its last idle tick (where a merged demo may end)."""
    from trackd.actions import IDLE_ID

    origin = min(r.t for r in run.records)
    idle = [t.t for t in run.ticks if t.applied == IDLE_ID]
    return (idle[-1] if idle else origin) - origin
