"""The daemon: the parts and the tick driver on the wall clock, and a staged shutdown.

A run goes through one lifecycle, :class:`Lifecycle`: starting → running (the link is up and the
first tick has acted: READY=1) → stopping → stopped. Each part registers its undo step in
:class:`~trackd.runtime.shutdown.Cleanups` as it starts, so a start-up that fails half-way
undoes exactly what it did. The control socket drives :class:`DaemonControl`, which sees the
daemon only through its public surface.

The parts come from :func:`~trackd.runtime.assembly.build_parts` and meet the controller in a
:class:`~trackd.runtime.tick_driver.TickDriver`, as in the lockstep simulator; the daemon differs
only in its clock and in what it waits on (the wire, the timer, the policy thread).

Tasks (all owned by :class:`~trackd.runtime.tasks.TaskSupervisor`): ``link`` (the transport
streams samples through the driver's routed sink into the controller's filters as they arrive),
``sensor:<channel>`` for each channel ``[channels]`` takes from a sensor plugin (likewise; the
link's samples for that channel are dropped and counted), ``tick`` 10 Hz (one policy tick,
inference on the policy thread), ``watchdog`` (the tick's heartbeat, systemd's WATCHDOG=1,
STATUS= lines), plus whatever the plugins spawn.

SIGTERM/SIGINT start the shutdown once; a second signal is logged and ignored, so shutdown cannot
re-enter. SIGHUP is ignored (logged): the config is read at start only; restart to reload.
"""

from __future__ import annotations

import asyncio
import enum
import functools
import gc
import os
import signal
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from trackd.config import Config
from trackd.core.controller import Controller
from trackd.core.plugin_errors import PluginErrors
from trackd.core.ratekeeper import RateKeeper
from trackd.core.tick import CommandGate, PolicyCall
from trackd.errors import TrackdError
from trackd.interfaces import CourseOutcome, LinkState, PluginContext
from trackd.logsetup import get_logger
from trackd.model.records import Event, Record
from trackd.plugins import PluginHost, get_host
from trackd.runtime.assembly import Parts, build_parts, make_controller
from trackd.runtime.control_target import DaemonControl
from trackd.runtime.frame_sinks import FrameSinks
from trackd.runtime.heartbeat import SystemdHeartbeat, stalled_loops, status_text
from trackd.runtime.lock import RuntimeLock
from trackd.runtime.loop_errors import LoopErrors
from trackd.runtime.notify import Notifier
from trackd.runtime.policy_worker import PolicyWorker
from trackd.runtime.shutdown import Cleanups, StageRunner, note_log_paths, push_policy_closes
from trackd.runtime.summary import RunResult, finish_result
from trackd.runtime.tasks import TaskSupervisor
from trackd.runtime.tick_driver import TickDriver
from trackd.runtime.timer import run_every

log = get_logger("trackd.daemon")

#: The daemon's own fixed-rate loops. Samples have none: they reach the controller on arrival.
LOOP_TASKS = ("tick", "watchdog")
#: Events also written to the daemon's own log (the journal), besides the run's log.
JOURNALED_EVENTS = frozenset({"safe-stop", "estop", "resume", "auto-resume"})


class Lifecycle(enum.Enum):
    STARTING = "starting"
    RUNNING = "running"
    STOPPING = "stopping"
    STOPPED = "stopped"


class Daemon:
    """One run of trackd: ``await Daemon(config).run()``; ``daemon.control`` is the control
    socket's target."""

    def __init__(
        self,
        config: Config,
        host: PluginHost | None = None,
        *,
        duration_s: float | None = None,
        stop_when_done: bool = False,
        notifier: Notifier | None = None,
        clock: Callable[[], float] = time.monotonic,
        control: bool = True,
        install_signals: bool = True,
        on_ready: Callable[[Daemon], None] | None = None,
        policy_worker: Callable[[], Any] = PolicyWorker,
    ) -> None:
        """``on_ready`` is called once, when the link is up and the first tick has acted.
        ``policy_worker`` makes the thread inference runs in: on an emulated clock (the firmware
        rig's) a worker that runs inline and charges its wall time as emulated time."""
        self.config = config
        self.host = host or get_host(config.plugins.allow, config.plugins.deny)
        self.duration_s = duration_s
        self.stop_when_done = stop_when_done
        self.notifier = notifier or Notifier()
        self.clock = clock
        self.control_enabled = control and bool(config.control.socket)
        self.install_signals = install_signals
        self.on_ready = on_ready
        self._policy_worker = policy_worker
        self.lock = RuntimeLock(config.daemon.runtime_dir)
        self.plugin_errors = PluginErrors()
        self.tasks = TaskSupervisor(on_crash=self._on_task_crash)
        self.result = RunResult()
        self.controller: Controller | None = None
        self.parts: Parts | None = None
        self.context: PluginContext | None = None
        self.keepers: dict[str, RateKeeper] = {}
        self.worker: PolicyWorker | None = None
        self.state = Lifecycle.STARTING
        #: Set on entering RUNNING, for whoever waits for it (tests, benches).
        self.ready = asyncio.Event()
        self._stop_requested = asyncio.Event()
        self.cleanups = Cleanups()
        self.control = DaemonControl(self)
        self.gate: CommandGate | None = None
        self.driver: TickDriver | None = None
        self.sinks: FrameSinks | None = None
        self.loop_errors = LoopErrors()
        self.policy_latency_ms: deque[float] = deque(maxlen=600)
        self.heartbeat = SystemdHeartbeat(self.notifier)
        self._trips_at_ready: dict[str, int] = {}
        self.control_server: Any = None
        self.events: deque[Event] = deque(maxlen=50)

    # -- the run -----------------------------------------------------------------------------

    async def run(self) -> RunResult:
        loop = asyncio.get_running_loop()
        previous_handler = self.loop_errors.install(loop)
        self.result.started = self.clock()
        if self.install_signals:
            for signum in (signal.SIGTERM, signal.SIGINT):
                loop.add_signal_handler(signum, self._on_signal, signum)
            loop.add_signal_handler(signal.SIGHUP, self._on_sighup)
        try:
            await self._start()
            if self.duration_s is not None:
                loop.call_later(self.duration_s, self.request_stop, f"duration {self.duration_s:g} s reached")
            await self._stop_requested.wait()
        finally:
            await self._shutdown()
            if self.install_signals:
                for signum in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
                    loop.remove_signal_handler(signum)
            loop.set_exception_handler(previous_handler)
        return self.result

    @property
    def is_ready(self) -> bool:
        return self.state is Lifecycle.RUNNING

    @property
    def _looping(self) -> bool:
        return self.state in (Lifecycle.STARTING, Lifecycle.RUNNING)

    def request_stop(self, reason: str) -> None:
        if not self._stop_requested.is_set():
            self.result.reason = reason
            log.info("stopping", reason=reason)
            self._stop_requested.set()

    def _on_signal(self, signum: int) -> None:
        name = signal.Signals(signum).name
        if self._stop_requested.is_set():
            log.warning("already stopping; signal ignored", signal=name)
            return
        self.request_stop(f"{name} received")

    def _on_sighup(self) -> None:
        log.info("SIGHUP ignored: the config is read at start; restart trackd to reload it")

    async def _start(self) -> None:
        config = self.config
        # Before any device is opened: a second daemon on this config must not touch the port.
        self.lock.acquire()
        self.cleanups.push("release lock", self.lock.release, stage=False)
        self.context = PluginContext(
            config, self.host.primitives(), spawn=self.tasks.spawn, emit=self._emit, estop=self.estop_now,
            clock=self.clock, control=self.control,
        )
        self.notifier.status("starting")
        try:
            self.parts = await build_parts(config, self.host, self.context)
        except BaseException:
            # What the parts built so far spawned (the sim MCU's server) goes with them, before
            # it runs against a link that is already closed: the error is the one line raised here.
            self.tasks.closing = True
            await self.tasks.cancel(None, config.daemon.shutdown_stage_s)
            raise
        # Undone in reverse: the link closes before the policies, so no policy call can follow.
        push_policy_closes(self.cleanups, self.parts.policies)
        self.cleanups.push("close link", self.parts.link.close)
        for channel, plugin in self.parts.channel_plugins():
            self.cleanups.push(f"close {channel} {config.channels.chosen()[channel]}", plugin.close)
        self.gate = self.parts.command_gate(self.plugin_errors.record)
        self._open_sinks()
        self.controller = make_controller(
            config, self.parts, self.context, event_clock=self.clock, plugin_errors=self.plugin_errors
        )
        self.driver = TickDriver(self.controller, self.gate, config.channels.chosen(), health=self.link_health,
                                 acting=lambda: self._looping)
        self.driver.sources = self.result.sources
        import numpy  # noqa: F401  (o_t becomes an array each tick: import it now, not in the first tick)

        self.worker = self._policy_worker()
        self.cleanups.push("stop the policy thread", self.worker.close, stage=False)
        now = self.clock()
        rates = {"tick": config.tick.rate_hz, "watchdog": config.watchdog.rate_hz}
        self.keepers = {name: RateKeeper(name, hz, now) for name, hz in rates.items()}
        self.tasks.spawn("link", self.parts.link.run(self.driver.for_link()))
        for channel, sensor in self.parts.sensors.items():
            self.tasks.spawn(f"sensor:{channel}", sensor.run(self.driver.for_sensor(channel)))
        if self.parts.teleop is not None:
            self.tasks.spawn("teleop", self.parts.teleop.run())
        for name, sink in self.parts.sinks:
            self.tasks.spawn(f"sink:{name}", sink.run())
        self.tasks.spawn("tick", self._every(self.keepers["tick"], self._policy_tick))
        self.tasks.spawn("watchdog", self._every(self.keepers["watchdog"], self._watchdog))
        self.cleanups.push("cancel tasks", self._cancel_tasks, timeout_s=config.daemon.shutdown_stage_s + 0.5)
        if self.control_enabled:
            await self._start_control_server()
        from trackd.runtime.runtime_watch import watch_runtime  # lock and sockets restored if removed

        watch_runtime(self)
        # Everything long-lived exists now: keep the collector from ever walking it (a full
        # collection over torch-sized heaps took 64–214 ms here, longer than a tick).
        gc.collect()
        gc.freeze()

    async def _start_control_server(self) -> None:
        from trackd.runtime.control_server import ControlServer

        os.makedirs(os.path.dirname(os.path.abspath(self.config.control.socket)), exist_ok=True)
        server = ControlServer(self.control, self.config.control)
        try:
            await server.start()
        except OSError as exc:
            raise TrackdError(
                f"control socket {self.config.control.socket}: {exc.strerror or exc}; "
                "check [control] socket and the runtime directory"
            ) from None
        self.control_server = server
        self.cleanups.push("control socket", server.close)

    def _open_sinks(self) -> None:
        from trackd.log.header import make_header

        assert self.parts is not None
        self.sinks = FrameSinks(self.parts.sinks, self.plugin_errors)
        # Closed at the end, those that opened: pushed first, so a sink that cannot open (the
        # start is refused) still leaves the ones before it closed.
        self.cleanups.push("close sinks", self._close_sinks, stage=False)
        self.sinks.open(make_header(self.config, primitives=self.host.primitives().fingerprint()))

    # -- fixed-rate tasks ----------------------------------------------------------------------

    async def _every(self, keeper: RateKeeper, work: Callable[[float], Any]) -> None:
        spin_s = self.config.daemon.wake_spin_ms / 1000.0
        await run_every(keeper, work, clock=self.clock, running=lambda: self._looping, spin_s=spin_s)

    async def _policy_tick(self, now: float) -> None:
        driver, worker = self.driver, self.worker
        assert driver is not None and worker is not None
        request = driver.begin(now)
        call: PolicyCall | None = None
        hung_ms: float | None = None
        if request.policy is not None or worker.busy_since is not None:
            budget_s = self.config.watchdog.tick_budget / self.config.tick.rate_hz
            call, hung_ms = await worker.call_within(request.policy, request.array(), budget_s)
            self.policy_latency_ms.append(call.latency_ms if call is not None else (hung_ms or 0.0))
        driver.complete(now, request, call, hung_ms=hung_ms)
        self._after_tick()

    def link_health(self) -> list[str]:
        """What the link, and each channel plugin ("imu i2c-imu: ..."), says is wrong (never raises)."""
        return [] if self.parts is None else self.parts.health(self.plugin_errors.record)

    # -- stopping: the one path every stop takes -----------------------------------------------

    def estop_now(self, reason: str) -> None:
        """Latch the e-stop and stop the motors before returning (trackctl, a pad's button).
        Never raises: whatever else fails, the e-stop is latched and the stop is attempted."""
        try:
            if self.controller is not None:
                self.controller.estop(reason or "e-stop")
            else:
                self.request_stop(f"e-stop during start-up: {reason}")
        finally:
            self.hold_stop()

    def hold_stop(self) -> None:
        """Motors 0 and the MCU's SafeStop now, held until a tick decides to drive again."""
        if self.gate is None:
            return
        try:
            self.gate.hold()
        except Exception as exc:
            self.plugin_errors.record("transport", self.config.link.transport, exc)
            try:
                if self.parts is not None:
                    self.parts.link.send_motors(0.0, 0.0)
            except Exception:
                pass  # counted above; the MCU's dead-man stops the tracks within 300 ms

    def _after_tick(self) -> None:
        """READY once the link is up and the first tick has acted."""
        assert self.controller is not None
        if self.state is Lifecycle.STARTING and self.controller.link_state == LinkState.UP:
            self.result.ready_after_s = self.clock() - self.result.started
            self._trips_at_ready = dict(self.controller.watchdog.trips)
            self.state = Lifecycle.RUNNING
            self.ready.set()
            self.notifier.ready(status_text(self.controller))
            log.info("ready", after_s=round(self.result.ready_after_s, 3))
            if self.on_ready is not None:
                try:
                    self.on_ready(self)
                except Exception:  # a report of READY must not cost the tick task
                    log.exception("on_ready callback failed")

    def _watchdog(self, now: float) -> None:
        """Heartbeats of the loops themselves: the tick task stalled means no safe stop could
        come from it, so this task stops the motors directly."""
        stalled = stalled_loops(self.keepers, now)
        if "tick" in stalled and self.gate is not None and not self.gate.holding:
            self.hold_stop()
        worker = self.worker
        worker_hung = worker is not None and worker.busy_since is not None and (
            time.perf_counter() - worker.busy_since > self.config.watchdog.hang_timeout_s
        )
        working = self.is_ready and not stalled and not worker_hung
        self.heartbeat.beat(now, working=working, status=status_text(self.controller))
        if self.stop_when_done and self.parts is not None:
            outcome = self.course_outcome()
            if outcome is not None:
                self.result.outcome = outcome
                self.request_stop(f"course ended: {outcome}")

    def course_outcome(self) -> str | None:
        """The run's :class:`CourseOutcome`, where a plugin offers one (the simulator's link):
        None while the course goes on, and always on a real robot, where nothing offers one."""
        course = self.context.capability(CourseOutcome) if self.context is not None else None
        return None if course is None else course.outcome

    # -- records -------------------------------------------------------------------------------

    def _emit(self, record: Record) -> None:
        if isinstance(record, Event):
            self.events.append(record)
            # Once per stop, not per tick: what an operator reading the journal must see (the
            # start-up wait for the link and the first samples is not news).
            if record.kind in JOURNALED_EVENTS and not (record.kind == "safe-stop" and self.state is Lifecycle.STARTING):
                level = log.warning if record.kind in ("safe-stop", "estop") else log.info
                level(record.kind, reason=record.message)
            elif record.kind == "link":
                log.debug("link", state=(record.data or {}).get("state"), reason=record.message)
        if self.sinks is not None:
            self.sinks.write(record)

    @property
    def sink_errors(self) -> int:
        return 0 if self.sinks is None else self.sinks.errors

    def _on_task_crash(self, name: str, exc: BaseException) -> None:
        self.hold_stop()
        self._emit(Event(self.clock(), "task-crash", f"{name}: {type(exc).__name__}: {exc}", {"task": name}))
        self.request_stop(f"task {name} crashed: {type(exc).__name__}: {exc}")


    # -- shutdown ------------------------------------------------------------------------------

    async def _shutdown(self) -> None:
        if self.state in (Lifecycle.STOPPING, Lifecycle.STOPPED):
            return
        self.state = Lifecycle.STOPPING
        stage_s = self.config.daemon.shutdown_stage_s
        stages = StageRunner(self.result.stages, stage_s)
        self.notifier.stopping(f"stopping: {self.result.reason or 'start-up failed'}")
        # 1. No more decisions, then the MCU's acknowledged safe stop (the link must still run).
        if self.keepers:
            await stages.run("halt loops", lambda: self.tasks.cancel(set(LOOP_TASKS), stage_s), stage_s + 0.5)
        if self.gate is not None and self.parts is not None:
            link = self.parts.link
            self.hold_stop()
            timeout = self.config.daemon.safe_stop_timeout_s
            acked = await stages.run("safe stop", lambda: link.safe_stop(timeout), max(stage_s, timeout + 0.5))
            self.result.safe_stop_acked = bool(acked)
        # 2. Whatever started, undone in reverse.
        await self.cleanups.unwind(stages)
        self._finish_result()
        self.notifier.close()
        gc.unfreeze()
        self.state = Lifecycle.STOPPED

    async def _cancel_tasks(self) -> list[str]:
        self.tasks.closing = True
        still = await self.tasks.cancel(None, self.config.daemon.shutdown_stage_s)
        self._finish_result()  # the shutdown event the sinks get next carries the tick count
        return still

    def _close_sinks(self) -> None:
        """Schedules each sink's close as a stage of its own, after the one shutdown event."""
        assert self.parts is not None
        if self.parts.channel_names:
            dropped = {} if self.driver is None else dict(self.driver.dropped)
            self._emit(Event(self.clock(), "channels", "samples dropped per source", {
                "providers": dict(self.parts.channel_names), "dropped": dropped}))
        # The outcome too (a simulated course's, None on the robot): `log info` names how it ended.
        self._emit(Event(self.clock(), "shutdown", self.result.reason,
                         {"ticks": self.result.ticks, "outcome": self.result.outcome}))
        # Pushed in reverse, so they run in config order: each sink's close, then its paths.
        assert self.sinks is not None
        for name, sink in reversed(self.sinks.opened):
            self.sinks.closing(sink)
            self.cleanups.push("log path", functools.partial(note_log_paths, self.result, sink), stage=False)
            self.cleanups.push(f"sink {name}", sink.close)

    def _finish_result(self) -> None:
        finish_result(self.result, self.clock(), self.keepers, self.tasks.crashes, self.controller, self._trips_at_ready)
        if self.result.outcome is None and self.parts is not None:
            self.result.outcome = self.course_outcome()
