"""The daemon: the controller fed by fixed-rate tasks on the wall clock, and a staged shutdown.

Tasks (all owned by :class:`~trackd.runtime.tasks.TaskSupervisor`): ``link`` (the transport
streams samples into inboxes), ``imu`` 30 Hz and ``sonar`` 20 Hz (drain the inboxes through the
filters), ``tick`` 10 Hz (one policy tick, inference on the policy thread), ``watchdog`` (task
heartbeats, systemd's WATCHDOG=1, STATUS= lines), plus whatever the plugins spawn.

SIGTERM/SIGINT start the shutdown once; a second signal is logged and ignored, so shutdown cannot
re-enter. SIGHUP is ignored (logged): the config is read at start only; restart to reload.
"""

from __future__ import annotations

import asyncio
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
from trackd.core.tick import CommandGate, PolicyCall, call_policy
from trackd.errors import TrackdError
from trackd.interfaces import LinkState, PluginContext
from trackd.logsetup import get_logger
from trackd.plugins import PluginHost
from trackd.records import Event, ImuSample, Record, SonarSample, Tick
from trackd.runtime.assembly import Parts, build_parts
from trackd.runtime.control_target import DaemonControl
from trackd.runtime.lock import RuntimeLock
from trackd.runtime.notify import Notifier
from trackd.runtime.policy_worker import PolicyWorker
from trackd.runtime.shutdown import StagedShutdown
from trackd.runtime.summary import RunResult
from trackd.runtime.tasks import TaskSupervisor
from trackd.runtime.timer import run_every

log = get_logger("trackd.daemon")


class Daemon(DaemonControl, StagedShutdown):
    """One run of trackd: ``await Daemon(config).run()``. Also the control socket's target."""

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
    ) -> None:
        """``on_ready`` is called once, when the link is up and the first tick has acted."""
        from trackd.plugins import get_host

        self.config = config
        self.host = host or get_host(config.plugins.allow, config.plugins.deny)
        self.duration_s = duration_s
        self.stop_when_done = stop_when_done
        self.notifier = notifier or Notifier()
        self.clock = clock
        self.control_enabled = control and bool(config.control.socket)
        self.install_signals = install_signals
        self.on_ready = on_ready
        self.lock = RuntimeLock(config.daemon.runtime_dir)
        self.plugin_errors = PluginErrors()
        self.tasks = TaskSupervisor(on_crash=self._on_task_crash)
        self.result = RunResult()
        self.controller: Controller | None = None
        self.parts: Parts | None = None
        self.context: PluginContext | None = None
        self.keepers: dict[str, RateKeeper] = {}
        self.worker: PolicyWorker | None = None
        self.ready = asyncio.Event()
        self._stop = asyncio.Event()
        self._stopping = False
        self._imu_inbox: deque[ImuSample] = deque(maxlen=256)
        self._sonar_inbox: deque[SonarSample] = deque(maxlen=256)
        self.gate: CommandGate | None = None
        self._sink_errors = 0
        self._closed_sinks: set[int] = set()
        self._latency = deque(maxlen=600)
        self._status_line = ""
        self._last_ping = -float("inf")
        self._trips_at_ready: dict[str, int] = {}
        self._control_server: Any = None
        self.events: deque[Event] = deque(maxlen=50)

    # -- the run -----------------------------------------------------------------------------

    async def run(self) -> RunResult:
        loop = asyncio.get_running_loop()
        self.result.started = self.clock()
        if self.install_signals:
            for signum in (signal.SIGTERM, signal.SIGINT):
                loop.add_signal_handler(signum, self._on_signal, signum)
            loop.add_signal_handler(signal.SIGHUP, self._on_sighup)
        try:
            await self._start()
            if self.duration_s is not None:
                loop.call_later(self.duration_s, self.request_stop, f"duration {self.duration_s:g} s reached")
            await self._stop.wait()
        finally:
            await self._shutdown()
            if self.install_signals:
                for signum in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
                    loop.remove_signal_handler(signum)
        return self.result

    def request_stop(self, reason: str) -> None:
        if not self._stop.is_set():
            self.result.reason = reason
            log.info("stopping", reason=reason)
            self._stop.set()

    def _on_signal(self, signum: int) -> None:
        name = signal.Signals(signum).name
        if self._stop.is_set():
            log.warning("already stopping; signal ignored", signal=name)
            return
        self.request_stop(f"{name} received")

    def _on_sighup(self) -> None:
        log.info("SIGHUP ignored: the config is read at start; restart trackd to reload it")

    async def _start(self) -> None:
        config = self.config
        # Before any device is opened: a second daemon on this config must not touch the port.
        self.lock.acquire()
        self.context = PluginContext(
            config, self.host.primitives(), spawn=self.tasks.spawn, emit=self._emit, estop=self.estop_now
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
        self.gate = CommandGate(self.parts.link)
        self._open_sinks()
        names = {"mission": config.mission.controller, "teleop": config.teleop.source, **self.parts.policy_names}
        self.controller = Controller(
            config, self.context.primitives, self.parts.mission, self.parts.policies, self.parts.teleop,
            emit=self._emit, event_clock=self.clock, names=names, plugin_errors=self.plugin_errors,
        )
        import numpy  # noqa: F401  (o_t becomes an array each tick: import it now, not in the first tick)

        self.worker = PolicyWorker()
        now = self.clock()
        rates = {"imu": config.imu.rate_hz, "sonar": config.sonar.rate_hz, "tick": config.tick.rate_hz, "watchdog": config.watchdog.rate_hz}
        self.keepers = {name: RateKeeper(name, hz, now) for name, hz in rates.items()}
        self.tasks.spawn("link", self.parts.link.run(self))
        if self.parts.teleop is not None:
            self.tasks.spawn("teleop", self.parts.teleop.run())
        for name, sink in self.parts.sinks:
            self.tasks.spawn(f"sink:{name}", sink.run())
        self.tasks.spawn("imu", self._every(self.keepers["imu"], self._drain_imu))
        self.tasks.spawn("sonar", self._every(self.keepers["sonar"], self._drain_sonar))
        self.tasks.spawn("tick", self._every(self.keepers["tick"], self._policy_tick))
        self.tasks.spawn("watchdog", self._every(self.keepers["watchdog"], self._watchdog))
        if self.control_enabled:
            await self._start_control_server()
        # Everything long-lived exists now: keep the collector from ever walking it (a full
        # collection over torch-sized heaps took 64–214 ms here, longer than a tick).
        gc.collect()
        gc.freeze()

    async def _start_control_server(self) -> None:
        try:
            from trackd.runtime.control_server import ControlServer
        except ImportError:  # pragma: no cover - the control server ships with the package
            log.warning("no control server in this build; trackctl cannot reach this daemon")
            return
        os.makedirs(os.path.dirname(os.path.abspath(self.config.control.socket)), exist_ok=True)
        server = ControlServer(self, self.config.control)
        try:
            await server.start()
        except OSError as exc:
            raise TrackdError(
                f"control socket {self.config.control.socket}: {exc.strerror or exc}; "
                "check [control] socket and the runtime directory"
            ) from None
        self._control_server = server

    def _open_sinks(self) -> None:
        assert self.parts is not None
        try:
            from trackd.log.header import make_header

            header = make_header(self.config, primitives=self.host.primitives().fingerprint())
        except ImportError:  # pragma: no cover
            header = {"config": self.config.to_dict()}
        for name, sink in self.parts.sinks:
            sink.open(header)

    # -- the link's sample sink (called on the loop by the link's reader) ---------------------

    def on_imu(self, sample: ImuSample) -> None:
        self._imu_inbox.append(sample)

    def on_sonar(self, sample: SonarSample) -> None:
        self._sonar_inbox.append(sample)

    def on_link_state(self, state: LinkState, reason: str) -> None:
        if self.controller is not None:
            self.controller.on_link_state(state, reason)
        log.debug("link", state=state.value, reason=reason)

    # -- fixed-rate tasks ----------------------------------------------------------------------

    async def _every(self, keeper: RateKeeper, work: Callable[[float], Any]) -> None:
        await run_every(keeper, work, clock=self.clock, running=lambda: not self._stopping)

    def _drain_imu(self, now: float) -> None:
        assert self.controller is not None
        inbox, on_imu = self._imu_inbox, self.controller.on_imu
        while inbox:
            on_imu(inbox.popleft())

    def _drain_sonar(self, now: float) -> None:
        assert self.controller is not None
        inbox, on_sonar = self._sonar_inbox, self.controller.on_sonar
        while inbox:
            on_sonar(inbox.popleft())

    async def _policy_tick(self, now: float) -> None:
        controller, worker = self.controller, self.worker
        assert controller is not None and worker is not None and self.parts is not None
        budget_s = self.config.watchdog.tick_budget / self.config.tick.rate_hz
        request = controller.begin_tick(now)
        call: PolicyCall | None = None
        hung_ms: float | None = None
        if worker.busy_since is not None:
            # The previous call never returned: no new call (policies are not re-entrant).
            hung_ms = (time.perf_counter() - worker.busy_since) * 1000.0
        elif request.policy is not None:
            start = time.perf_counter()
            future = worker.submit(call_policy, request.policy, request.array(), time.perf_counter)
            future.add_done_callback(_consume)
            # asyncio.wait, not wait_for: it never cancels the call, and never swallows our own
            # cancellation when the call completes at the same moment (Python 3.11's wait_for can).
            await asyncio.wait({future}, timeout=budget_s)
            if future.done():
                call = future.result()
                self._latency.append(call.latency_ms)
            else:
                # still running past the budget: an overrun (hung once it lasts)
                hung_ms = (time.perf_counter() - start) * 1000.0
                self._latency.append(hung_ms)
        controller.link_health = self._link_health()
        tick = controller.complete_tick(now, request, call, hung_ms=hung_ms)
        self._apply(tick)

    def _link_health(self) -> list[str]:
        assert self.parts is not None
        try:
            return [str(why) for why in self.parts.link.health()]
        except Exception as exc:
            self.plugin_errors.record("transport", self.config.link.transport, exc)
            return [f"health() raised {type(exc).__name__}"]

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
                self.parts.link.send_motors(0.0, 0.0)
            except Exception:
                pass  # counted above; the MCU's dead-man stops the tracks within 300 ms

    def _apply(self, tick: Tick) -> None:
        assert self.controller is not None and self.gate is not None
        if self._stopping:
            return  # shutting down: the safe stop is the last command the MCU gets
        self.gate.apply(self.controller.actuation(tick))
        self.result.sources[tick.source] = self.result.sources.get(tick.source, 0) + 1
        if not self.ready.is_set() and self.controller.link_state == LinkState.UP:
            self.result.ready_after_s = self.clock() - self.result.started
            self._trips_at_ready = dict(self.controller.watchdog.trips)
            self.ready.set()
            self.notifier.ready(self._status_text())
            log.info("ready", after_s=round(self.result.ready_after_s, 3))
            if self.on_ready is not None:
                self.on_ready(self)

    def _watchdog(self, now: float) -> None:
        """Heartbeats of the loops themselves: the tick task stalled means no safe stop could
        come from it, so this task stops the motors directly."""
        assert self.controller is not None and self.parts is not None
        stalled = [
            name
            for name in ("imu", "sonar", "tick")
            if now - max(self.keepers[name].last_wake, self.keepers[name].start) > 3 * self.keepers[name].period
        ]
        if "tick" in stalled and self.gate is not None and not self.gate.holding:
            self.hold_stop()
        worker_hung = self.worker is not None and self.worker.busy_since is not None and (
            time.perf_counter() - self.worker.busy_since > self.config.watchdog.hang_timeout_s
        )
        # WATCHDOG=1 says "this process works": faults the daemon handles itself (a stale
        # sensor, the link down) keep it; stalled loops or a hung plugin call end it, so
        # systemd restarts a daemon that can no longer act.
        interval = self.notifier.watchdog_interval_s()
        if (
            interval is not None
            and self.ready.is_set()
            and not stalled
            and not worker_hung
            and now - self._last_ping >= min(interval, 1.0)
        ):
            self.notifier.watchdog()
            self._last_ping = now
        text = self._status_text()
        if text != self._status_line:
            self._status_line = text
            self.notifier.status(text)
        if self.stop_when_done:
            world = self.context.shared.get("sim.world") if self.context else None
            outcome = getattr(world, "outcome", None)
            if outcome is not None:
                self.result.outcome = outcome
                self.request_stop(f"course ended: {outcome}")

    def _status_text(self) -> str:
        c = self.controller
        if c is None:
            return "starting"
        faults = ",".join([*c.watchdog.active, *(["link-degraded"] if c.link_health else [])]) or "healthy"
        estop = " E-STOP" if c.arbiter.estopped else ""
        return f"{c.mode} link={c.link_state.value} {faults}{estop}"

    # -- records -------------------------------------------------------------------------------

    def _emit(self, record: Record) -> None:
        if isinstance(record, Event):
            self.events.append(record)
        if self.parts is None:
            return
        for name, sink in self.parts.sinks:
            if id(sink) in self._closed_sinks:
                continue
            try:
                sink.write(record)
            except Exception as exc:  # a sink must never break the tick; logged once, counted
                self._sink_errors += 1
                self.plugin_errors.record("sink", name, exc)

    def _on_task_crash(self, name: str, exc: BaseException) -> None:
        self.hold_stop()
        self._emit(Event(self.clock(), "task-crash", f"{name}: {type(exc).__name__}: {exc}", {"task": name}))
        self.request_stop(f"task {name} crashed: {type(exc).__name__}: {exc}")


def _consume(future: asyncio.Future[Any]) -> None:
    if not future.cancelled():
        future.exception()  # a late result or error of an abandoned call: read, so never "unretrieved"
