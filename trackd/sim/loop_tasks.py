"""What the simulator's two run loops share (the virtual-time loop of lockstep, the wall-clock
loop of a person driving): the tasks plugins spawn, held until done, with what they raise kept,
and the loop made the thread's running loop while a step of it runs."""

from __future__ import annotations

import asyncio
from asyncio import events
from collections.abc import Coroutine, Generator
from contextlib import contextmanager
from typing import Any


class KeepsTasks:
    """A mixin for an :class:`asyncio.AbstractEventLoop`; call :meth:`_init_tasks` in ``__init__``."""

    crashes: list[tuple[str, BaseException]]
    _tasks: set[asyncio.Task[Any]]

    def _init_tasks(self) -> None:
        #: (name, exception) of each spawned task that raised.
        self.crashes = []
        self._tasks = set()

    def spawn(self, name: str, coro: Coroutine[Any, Any, Any]) -> asyncio.Task[Any]:
        """A task on this loop (``PluginContext.spawn``); what it raises is kept in :attr:`crashes`."""
        task: asyncio.Task[Any] = self.create_task(coro, name=name)  # type: ignore[attr-defined]
        self._tasks.add(task)  # asyncio keeps only weak references: a waiting task would be collected
        task.add_done_callback(lambda done: self._finished(name, done))
        return task

    def _finished(self, name: str, task: asyncio.Task[Any]) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            self.crashes.append((name, task.exception()))  # type: ignore[arg-type]

    @contextmanager
    def _running(self) -> Generator[None, None, None]:
        """This loop as the running loop of the thread, as ``run_forever`` makes it."""
        previous = events._get_running_loop()
        events._set_running_loop(self)  # type: ignore[arg-type]
        try:
            yield
        finally:
            events._set_running_loop(previous)
