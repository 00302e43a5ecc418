"""Recording on the simulator: demonstrations and correction runs, written as frame logs.

What ``trackd sim record`` runs, and what the reproduction (``trackd reproduce``) calls for each of
its demos: a lockstep run of the daemon's controller (:mod:`trackd.sim.session`) with a simulated
operator as its teleop source, written through the frame log's
:class:`~trackd.log.writer.LogWriter`.

- :func:`record_demo`: the operator drives the whole run (``demonstrator``, the default, or the
  stock scripted ``expert``); the config's policies only propose, and are logged.
- :func:`record_corrections`: the config's policies drive, and the demonstrator takes the sticks
  where they go wrong; the ticks it drove are the corrections ``trackd learn correct`` trains on.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from trackd.config import Config, TeleopSection
from trackd.sim.course import Course
from trackd.sim.demonstrator import (DEFAULT_WINDOWS, BracedExpert, CorrectingTeleop, DemoTeleop,
                                     demonstrator_options)
from trackd.sim.lockstep import CourseResult

#: ``trackd sim record --driver``: who holds the sticks.
DRIVERS = ("demonstrator", "expert")


@dataclass
class Recorded:
    path: Path
    result: CourseResult
    #: Over-steered corrections, (start, end) in seconds on the run's clock, idle at both ends.
    mistake_spans: list[tuple[float, float]] = field(default_factory=list)
    #: Correction runs: how often the operator took over, and how many ticks it drove.
    takeovers: int = 0
    corrected_ticks: int = 0


def _logged_run(course: Course, seed: int, config: Config, path: Path, expert: dict[str, Any], host: Any,
                make_teleop: Any, recorder: str) -> tuple[CourseResult, Any]:
    """A lockstep run of ``config`` on ``course`` written to ``path``, the teleop source built by
    ``make_teleop(world, controller, emit)``; its policies are closed afterwards."""
    from trackd.log.header import make_header
    from trackd.log.writer import LogWriter
    from trackd.plugins import get_host
    from trackd.sim import build_world
    from trackd.sim.session import assemble

    host = host or get_host()
    config = replace(config, teleop=TeleopSection(""))
    world = build_world(course, seed, primitives=host.primitives())
    header = make_header(config, course=course.to_dict(), seed=seed, recorder=recorder, expert=expert)
    with LogWriter(path, header) as writer:
        run = assemble(world, config, emit=writer.write, host=host)
        controller = run.controller
        teleop = controller.teleop = make_teleop(world, controller, writer.write)
        controller.names["teleop"] = expert.get("driver", "demonstrator")
        try:
            result = run.run()
        finally:
            run.close()
    return result, teleop


def record_demo(course: Course, seed: int, config: Config, path: str | Path, *, driver: str = "demonstrator",
                mistakes: float = 0.0, windows: Mapping[str, int] | None = None, host: Any = None,
                recorder: str = "trackd sim record") -> Recorded:
    """One demonstration of ``course`` (sensor noise and the operator's draws from ``seed``) by
    ``driver``, written to ``path``. Either operator holds idle for m − 1 ticks after each mode
    switch (``windows``: each mode's m), as a fresh policy window fills in the deployed controller."""
    from trackd.errors import UsageError
    from trackd.sim.expert import ExpertOptions, ScriptedExpert

    if driver not in DRIVERS:
        raise UsageError(f"driver {driver!r}: expected one of {', '.join(DRIVERS)}")
    windows = dict(windows or DEFAULT_WINDOWS)
    stock = driver == "expert"
    options = ExpertOptions(seed=seed, mistakes=mistakes) if stock else demonstrator_options(seed, mistakes)
    expert = {"seed": seed, "mistakes": mistakes, "driver": driver, "demonstrator": "stock" if stock else "braced",
              "windows": windows}

    def teleop(world: Any, controller: Any, emit: Any) -> DemoTeleop:
        return DemoTeleop((ScriptedExpert if stock else BracedExpert)(world, options), controller.mission, windows,
                          emit=emit)

    path = Path(path)
    result, made = _logged_run(course, seed, config, path, expert, host, teleop, recorder)
    return Recorded(path, result, list(made.mistake_spans))


def record_corrections(course: Course, seed: int, config: Config, path: str | Path, *,
                       windows: Mapping[str, int] | None = None, host: Any = None, agree_ticks: int = 3,
                       recorder: str = "trackd sim record --correct") -> Recorded:
    """One correction run: ``config``'s policies drive ``course``; the demonstrator (no mistakes)
    watches and takes the sticks where the mobility policy goes wrong (see
    :class:`~trackd.sim.demonstrator.CorrectingTeleop`). Whatever the outcome, every tick it drove
    is a label."""
    windows = dict(windows or DEFAULT_WINDOWS)
    expert = {"seed": seed, "mistakes": 0.0, "driver": "demonstrator", "demonstrator": "braced", "corrections": True,
              "windows": windows}

    def teleop(world: Any, controller: Any, emit: Any) -> CorrectingTeleop:
        return CorrectingTeleop(BracedExpert(world, demonstrator_options(seed, 0.0)), controller, windows,
                                agree_ticks=agree_ticks)

    path = Path(path)
    result, made = _logged_run(course, seed, config, path, expert, host, teleop, recorder)
    return Recorded(path, result, takeovers=made.takeovers, corrected_ticks=made.corrected_ticks)


def run_policies(course: Course, seed: int, config: Config, policies: Mapping[str, Any] | None = None, *,
                 host: Any = None, trace: bool = False, emit: Any = None) -> CourseResult:
    """A lockstep run of ``config`` with no teleop; ``policies`` replaces the config's (by mode).

    Policies built in code (the ablations' stateful LSTM) run under the same controller, mission
    controller and arbiter as the plugins the config names.
    """
    from trackd.plugins import get_host
    from trackd.sim import build_world
    from trackd.sim.session import assemble

    host = host or get_host()
    config = replace(config, teleop=TeleopSection(""))
    world = build_world(course, seed, primitives=host.primitives())
    run = assemble(world, config, emit=emit, host=host)
    if policies is not None:
        run.controller.policies = dict(policies)
    try:
        return run.run(trace=trace)
    finally:
        run.close()
