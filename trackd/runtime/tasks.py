"""The runtime owns every task: named, tracked, and a crash reported instead of swallowed.

Plugins get tasks only through :meth:`TaskSupervisor.spawn` (as ``PluginContext.spawn``). A task
that dies with an exception while the daemon runs calls ``on_crash`` with its name: the daemon
turns that into a safe stop and a shutdown, because a dead link reader or sensor task would
otherwise leave the robot driving blind.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine
from typing import Any

from trackd.logsetup import get_logger

log = get_logger("trackd.runtime.tasks")


class TaskSupervisor:
    def __init__(self, on_crash: Callable[[str, BaseException], None] | None = None) -> None:
        self._tasks: dict[asyncio.Task[Any], str] = {}
        self._on_crash = on_crash
        self.crashes: list[tuple[str, str]] = []
        self.closing = False

    def spawn(self, name: str, coro: Coroutine[Any, Any, Any]) -> asyncio.Task[Any]:
        if self.closing:
            coro.close()
            raise RuntimeError(f"cannot start task {name!r}: the daemon is shutting down")
        task = asyncio.get_running_loop().create_task(coro, name=name)
        self._tasks[task] = name
        task.add_done_callback(self._finished)
        return task

    def _finished(self, task: asyncio.Task[Any]) -> None:
        name = self._tasks.pop(task, task.get_name())
        if task.cancelled():
            return
        exc = task.exception()
        if exc is None:
            if not self.closing:
                log.debug("task ended", task=name)
            return
        self.crashes.append((name, f"{type(exc).__name__}: {exc}"))
        log.error("task crashed", task=name, error=f"{type(exc).__name__}: {exc}", exc_info=exc)
        if self._on_crash is not None and not self.closing:
            self._on_crash(name, exc)

    def names(self) -> list[str]:
        return sorted(self._tasks.values())

    def __len__(self) -> int:
        return len(self._tasks)

    async def cancel(self, names: set[str] | None = None, timeout_s: float = 2.0) -> list[str]:
        """Cancel tasks (all, or those named) and wait up to ``timeout_s``; returns the names of
        any still running after that (a task that swallows cancellation)."""
        chosen = [t for t, n in self._tasks.items() if names is None or n in names]
        if not chosen:
            return []
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        pending = set(chosen)
        done: set[asyncio.Task[Any]] = set()
        while pending and loop.time() < end:
            # Cancel again each round: a task may absorb one cancellation (and some library
            # code does); it must still stop.
            for task in pending:
                task.cancel()
            finished, pending = await asyncio.wait(pending, timeout=min(0.1, max(0.0, end - loop.time())))
            done |= finished
        for task in done:
            if not task.cancelled() and task.exception() is not None:
                exc = task.exception()
                log.warning("task failed while stopping", task=task.get_name(), error=f"{type(exc).__name__}: {exc}")
        return sorted(t.get_name() for t in pending)
