"""Recording on the simulator: demonstrations and correction runs, written as frame logs.

What ``trackd sim record`` runs, and what the reproduction (``trackd reproduce``) calls for each of
its demos: a lockstep run of the daemon's controller (:mod:`trackd.sim.session`) with a simulated
operator as its teleop source, written through the frame log's
:class:`~trackd.log.writer.LogWriter`.

- :func:`record_demo`: the operator drives the whole run (``demonstrator``, the default, or the
  stock scripted ``expert``); the config's policies only propose, and are logged.
- :func:`record_corrections`: the config's policies drive, and the demonstrator takes the sticks
  where they go wrong; the ticks it drove are the corrections ``trackd learn correct`` trains on.
- :func:`record_by_hand`: a person drives, with the keyboard or a PS4 pad, through the teleop
  plugin the robot's daemon uses, in real time (:mod:`trackd.sim.real_time`): a demonstration, or
  with ``correct`` a correction run where the policies drive until the person holds the dead-man.
  The log is the same as the scripted drivers': the header names the course, the seed and the
  recorder, and the ticks the person drove have ``source == "teleop"``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from trackd.config import Config, TeleopSection
from trackd.sim.course import Course
from trackd.sim.demonstrator import DEFAULT_WINDOWS, BracedExpert, CorrectingTeleop, DemoTeleop, demonstrator_options
from trackd.sim.lockstep import CourseResult

#: ``trackd sim record --driver``: who holds the sticks. The scripted ones drive in lockstep; a
#: person (:data:`PEOPLE`) drives in real time through the teleop plugin of that name.
SCRIPTED = ("demonstrator", "expert")
PEOPLE = ("keyboard", "ps4")
DRIVERS = SCRIPTED + PEOPLE
#: How a person takes the sticks with each plugin (its dead-man), and gives them back.
TAKE_THE_STICKS = {"keyboard": "press Enter", "ps4": "hold L1"}
GIVE_THEM_BACK = {"keyboard": "Enter or Escape gives them back", "ps4": "let go of L1 to give them back"}
#: With --correct the policies start driving this long after the key map is shown.
COUNTDOWN_S = 3.0
#: The outcome of a run its driver stopped (Ctrl-C) before the course ended it.
STOPPED = "stopped"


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
    from trackd.sim.session import assemble, world_for

    host = host or get_host()
    config = replace(config, teleop=TeleopSection(""))
    world = world_for(course, seed, config, host)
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

    if driver not in SCRIPTED:
        raise UsageError(f"driver {driver!r}: expected one of {', '.join(SCRIPTED)} (a person drives with "
                         "record_by_hand)")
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
    from trackd.sim.session import assemble, world_for

    host = host or get_host()
    config = replace(config, teleop=TeleopSection(""))
    world = world_for(course, seed, config, host)
    run = assemble(world, config, emit=emit, host=host)
    if policies is not None:
        run.controller.policies = dict(policies)
    try:
        return run.run(trace=trace)
    finally:
        run.close()


def record_by_hand(course: Course, seed: int, config: Config, path: str | Path, *, driver: str,
                   correct: bool = False, teleop_options: Mapping[str, Any] | None = None, host: Any = None,
                   say: Any = None, screen: Any = None, countdown_s: float = COUNTDOWN_S) -> Recorded | None:
    """A person drives ``course`` through the ``driver`` teleop plugin in real time, written to
    ``path``. The course starts when they take the sticks (a demonstration) or ``countdown_s``
    after the key map (``correct``: the policies drive, the person takes over with the dead-man).
    ``say(line)``: lines for the person; ``screen``: a terminal to redraw the driving line on.
    Ctrl-C ends the run (outcome ``stopped``); before the start it records nothing: the file is
    removed and None returned."""
    import signal

    from trackd.log.header import make_header
    from trackd.log.writer import LogWriter
    from trackd.model.records import SOURCE_POLICY, SOURCE_TELEOP, Tick
    from trackd.plugins import get_host
    from trackd.sim.real_time import RealTimeLoop, drive_line, pace, show
    from trackd.sim.session import assemble, sim_config, world_for

    host = host or get_host()
    say = say or (lambda line: None)
    config = sim_config(config, teleop=driver, teleop_options=dict(teleop_options or {}))
    world = world_for(course, seed, config, host)
    expert = {"seed": seed, "driver": driver, "person": True, "corrections": correct}
    recorder = f"trackd sim record --driver {driver}" + (" --correct" if correct else "")
    header = make_header(config, course=course.to_dict(), seed=seed, recorder=recorder, expert=expert)
    path = Path(path)
    counts = {"takeovers": 0, "teleop": 0}
    last = [""]
    stopped = [False]
    loop = RealTimeLoop()
    try:
        with LogWriter(path, header) as writer:
            def emit(record: Any) -> None:
                writer.write(record)
                if isinstance(record, Tick):
                    if record.source == SOURCE_TELEOP:
                        counts["teleop"] += 1
                        counts["takeovers"] += last[0] == SOURCE_POLICY
                    last[0] = record.source

            run = assemble(world, config, emit=emit, host=host, loop=loop)
            try:
                def stop(number: int) -> None:
                    stopped[0] = True
                    if world.outcome is None and loop.started:
                        why = "Ctrl-C" if number == signal.SIGINT else signal.Signals(number).name
                        world._end(STOPPED, f"stopped by the driver ({why})")

                # Ctrl-C, a closed terminal or a kill end the run as the course would: the log
                # closed whole, a run that never started removed.
                for number in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                    try:
                        loop.add_signal_handler(number, stop, number)
                    except (ValueError, RuntimeError):
                        break  # not the main thread: the signals stay Python's
                teleop = run.parts.teleop
                assert teleop is not None
                reading = loop.spawn("teleop", teleop.run())
                run.parts.teleop = None  # its run() is started here, before the clock: not a second one
                _wait_for_the_start(loop, teleop, reading, lambda: stopped[0], driver=driver, correct=correct,
                                    say=say, countdown_s=countdown_s)
                if stopped[0]:
                    return None
                loop.start_clock()
                loop.spawn("pace", pace(loop, config.tick.rate_hz))
                if screen is not None:
                    loop.spawn("view", show(screen, lambda: drive_line(world, run.controller, host.primitives())))
                result = run.run()
            finally:
                run.close()
                if screen is not None:
                    screen.write("\r\x1b[2K")
                    screen.flush()
    except BaseException:
        if not loop.is_closed():
            loop.close()
        raise
    finally:
        if not loop.started:  # stopped or failed before the course started: nothing was driven
            path.unlink(missing_ok=True)
    return Recorded(path, result, takeovers=counts["takeovers"], corrected_ticks=counts["teleop"])


def _wait_for_the_start(loop: Any, teleop: Any, reading: Any, stopped: Any, *, driver: str, correct: bool,
                        say: Any, countdown_s: float) -> None:
    """Serve the teleop source, the run's clock at 0, until the run may start: the person holds
    the dead-man (a demonstration), or ``countdown_s`` has passed (corrections), or ``stopped()``.
    A source that ends first (no terminal, no evdev) is one line."""
    import time

    from trackd.errors import TrackdError

    loop.serve_until(lambda: getattr(teleop, "started", True) or reading.done())  # the key map first
    if correct:
        say(f"the policies drive in {countdown_s:g} s; {TAKE_THE_STICKS[driver]} to take over, "
            f"{GIVE_THEM_BACK[driver]}; Ctrl-C stops")
        deadline = time.monotonic() + countdown_s
        loop.serve_until(lambda: stopped() or reading.done() or time.monotonic() >= deadline)
    else:
        say(f"{TAKE_THE_STICKS[driver]} to start: the course starts when you take the sticks; Ctrl-C stops")

        def engaged() -> bool:
            command = teleop.poll(0.0)
            return command is not None and command.deadman

        loop.serve_until(lambda: stopped() or reading.done() or engaged())
    if reading.done() and not stopped():
        problem = reading.exception() if not reading.cancelled() else None
        why = f": {type(problem).__name__}: {problem}" if problem is not None else ""
        raise TrackdError(f"sim record --driver {driver}: the {driver} teleop ended before the start{why} "
                          "(the keyboard reads a terminal; the ps4 pad needs python-evdev and the pad)")
