"""The daemon's staged shutdown: every stage bounded, run once whatever asks for it.

1. halt the control loops (no more decisions), zero the motors, then the MCU's acknowledged safe
   stop — while the link reader still runs, so the acknowledgement can arrive;
2. close the control socket, cancel every other task (link reader, plugins' tasks);
3. flush and close the frame sinks, then close the link;
4. close the policies that have a ``close()``.

A stage that overruns its ``[daemon] shutdown_stage_s`` is recorded as failed and the next one
starts anyway: a hung log disk must not keep the link open, nor a dead MCU the logs unflushed.
"""

from __future__ import annotations

import asyncio
import gc
import time
from typing import TYPE_CHECKING, Any

from trackd.logsetup import get_logger
from trackd.records import Event
from trackd.runtime.summary import Stage

if TYPE_CHECKING:
    from trackd.runtime.daemon import Daemon

log = get_logger("trackd.daemon")

LOOP_TASKS = ("imu", "sonar", "tick", "watchdog")


class StagedShutdown:
    async def _stage(self: Daemon, name: str, coro: Any, timeout_s: float) -> Any:
        start = time.perf_counter()
        try:
            value = await asyncio.wait_for(coro, timeout_s)
            ok, detail = True, ""
        except asyncio.TimeoutError:
            value, ok, detail = None, False, f"timed out after {timeout_s:g} s"
        except Exception as exc:
            value, ok, detail = None, False, f"{type(exc).__name__}: {exc}"
        if isinstance(value, list) and value:
            ok, detail = False, "still running: " + ", ".join(value)
        self.result.stages.append(Stage(name, ok, time.perf_counter() - start, detail))
        (log.info if ok else log.warning)("shutdown stage", stage=name, ok=ok, detail=detail)
        return value

    async def _shutdown(self: Daemon) -> None:
        if self._stopping:
            return
        self._stopping = True
        stage_s = self.config.daemon.shutdown_stage_s
        self.notifier.stopping(f"stopping: {self.result.reason or 'start-up failed'}")
        # 1. No more decisions, then the MCU's acknowledged safe stop (the link must still run).
        await self._stage("halt loops", self.tasks.cancel(set(LOOP_TASKS), stage_s), stage_s + 0.5)
        if self.parts is not None:
            link = self.parts.link
            self.hold_stop()
            timeout = self.config.daemon.safe_stop_timeout_s
            acked = await self._stage("safe stop", link.safe_stop(timeout), max(stage_s, timeout + 0.5))
            self.result.safe_stop_acked = bool(acked)
        # 2. Everything else: control socket, link reader, plugins' tasks.
        self.tasks.closing = True
        if self._control_server is not None:
            await self._stage("control socket", self._control_server.close(), stage_s)
        await self._stage("cancel tasks", self.tasks.cancel(None, stage_s), stage_s + 0.5)
        self._finish_result()
        # 3. Flush and close the logs, then the link.
        if self.parts is not None:
            # Once, before any sink closes: every sink gets it, and none gets a write after close.
            self._emit(Event(self.clock(), "shutdown", self.result.reason, {"ticks": self.result.ticks}))
            for name, sink in self.parts.sinks:
                self._closed_sinks.add(id(sink))
                await self._stage(f"sink {name}", sink.close(), stage_s)
                path = _sink_path(sink)
                self.result.log_paths.extend(p for p in path if p not in self.result.log_paths)
            await self._stage("close link", self.parts.link.close(), stage_s)
        if self.worker is not None:
            self.worker.close()
        # 4. Policies that hold resources (the lstm plugin's helper thread) release them.
        if self.controller is not None:
            seen: set[int] = set()
            for mode, policy in self.controller.policies.items():
                close = getattr(policy, "close", None)
                if id(policy) in seen or not callable(close):
                    continue
                seen.add(id(policy))
                await self._stage(f"close policy {mode}", asyncio.to_thread(close), stage_s)
        self.notifier.close()
        self.lock.release()
        gc.unfreeze()

    def _finish_result(self: Daemon) -> None:
        r = self.result
        r.duration_s = self.clock() - r.started
        r.tasks = {name: keeper.stats() for name, keeper in self.keepers.items()}
        r.crashes = list(self.tasks.crashes)
        if self.controller is not None:
            r.ticks = self.controller.tick_count
            r.faults = dict(self.controller.watchdog.trips)
            before = self._trips_at_ready
            r.faults_after_ready = {k: n - before.get(k, 0) for k, n in r.faults.items() if n > before.get(k, 0)}
        if r.outcome is None and self.context is not None:
            r.outcome = getattr(self.context.shared.get("sim.world"), "outcome", None)

def _sink_path(sink: Any) -> list[str]:
    paths = [str(p) for p in getattr(sink, "paths", []) or []]
    if not paths:
        try:
            path = sink.stats().get("path")
        except Exception:
            path = None
        if path:
            paths.append(str(path))
    return paths
