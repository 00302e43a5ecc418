"""The daemon's shutdown: bounded stages, and what each started part registered to undo.

The daemon stops in this order, whatever asks for it and however far start-up got:

1. halt the control loops (no more decisions), then the MCU's acknowledged safe stop — while
   the link reader still runs, so the acknowledgement can arrive;
2. undo, in reverse, what each part registered as it started (:class:`Cleanups`): the control
   socket, the remaining tasks, the frame sinks (flushed), the link, the policies that hold
   resources, the runtime lock. A part that never started registered nothing.

Every stage is bounded by ``[daemon] shutdown_stage_s``: one that overruns is recorded as failed
and the next one starts anyway, so a hung log disk cannot keep the link open, nor a dead MCU the
logs unflushed.
"""

from __future__ import annotations

import asyncio
import functools
import inspect
import time
from collections.abc import Callable
from typing import Any

from trackd.logsetup import get_logger
from trackd.runtime.summary import Stage

log = get_logger("trackd.daemon")


class StageRunner:
    """Runs one bounded stage at a time and records each as a :class:`Stage`."""

    def __init__(self, record: list[Stage], default_timeout_s: float) -> None:
        self.record = record
        self.default_timeout_s = default_timeout_s

    async def run(self, name: str, work: Callable[[], Any], timeout_s: float | None = None) -> Any:
        """``work()`` may return an awaitable (awaited within the bound) or a plain value. A
        returned non-empty list means "still running: …" (tasks that would not stop)."""
        timeout_s = self.default_timeout_s if timeout_s is None else timeout_s
        start = time.perf_counter()
        try:
            value = work()
            if inspect.isawaitable(value):
                value = await asyncio.wait_for(value, timeout_s)
            ok, detail = True, ""
        except TimeoutError:
            value, ok, detail = None, False, f"timed out after {timeout_s:g} s"
        except Exception as exc:
            value, ok, detail = None, False, f"{type(exc).__name__}: {exc}"
        if isinstance(value, list) and value:
            ok, detail = False, "still running: " + ", ".join(map(str, value))
        self.record.append(Stage(name, ok, time.perf_counter() - start, detail))
        (log.info if ok else log.warning)("shutdown stage", stage=name, ok=ok, detail=detail)
        return value


class Cleanups:
    """Undo steps pushed as parts start, run last-pushed first."""

    def __init__(self) -> None:
        self._steps: list[tuple[str, Callable[[], Any], float | None, bool]] = []

    def push(self, name: str, undo: Callable[[], Any], *, timeout_s: float | None = None, stage: bool = True) -> None:
        """``stage=False``: a quick local step (a thread told to stop, a lock released) that runs
        without being a recorded stage; an exception from it is logged."""
        self._steps.append((name, undo, timeout_s, stage))

    def __len__(self) -> int:
        return len(self._steps)

    async def unwind(self, stages: StageRunner) -> None:
        while self._steps:
            name, undo, timeout_s, stage = self._steps.pop()
            if stage:
                await stages.run(name, undo, timeout_s)
                continue
            try:
                undo()
            except Exception as exc:
                log.warning("shutdown step failed", step=name, error=f"{type(exc).__name__}: {exc}")


def sink_paths(sink: Any) -> list[str]:
    """The files a frame sink wrote (its ``paths``, else the ``path`` of its stats)."""
    paths = [str(p) for p in getattr(sink, "paths", []) or []]
    if not paths:
        try:
            path = sink.stats().get("path")
        except Exception:
            path = None
        if path:
            paths.append(str(path))
    return paths


def note_log_paths(result: Any, sink: Any) -> None:
    """Add the files a closed sink wrote to the run's result."""
    result.log_paths.extend(p for p in sink_paths(sink) if p not in result.log_paths)


def push_policy_closes(cleanups: Cleanups, policies: dict[str, Any]) -> None:
    """Each policy with a ``close()`` (once, however many modes share it), closed on a thread."""
    seen: set[int] = set()
    for mode, policy in reversed(list(policies.items())):
        close = getattr(policy, "close", None)
        if id(policy) in seen or not callable(close):
            continue
        seen.add(id(policy))
        cleanups.push(f"close policy {mode}", functools.partial(asyncio.to_thread, close))
