"""Runs policy inference on its own thread, so a 25–65 ms step never holds the event loop.

One daemon thread, one call at a time (policies keep window state and are not re-entrant). A
daemon thread rather than a ThreadPoolExecutor: a policy that hangs forever must not keep the
process from exiting after the robot has been stopped.
"""

from __future__ import annotations

import asyncio
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from trackd.core.tick import PolicyCall, call_policy

_STOP = object()


def _consume(future: asyncio.Future[Any]) -> None:
    if not future.cancelled():
        future.exception()  # a late result or error of an abandoned call: read, so never "unretrieved"


class PolicyWorker:
    def __init__(self, name: str = "trackd-policy", on_start: Callable[[], Any] | None = None) -> None:
        self._inbox: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._on_start = on_start
        self._thread = threading.Thread(target=self._main, name=name, daemon=True)
        self._thread.start()
        self.busy_since: float | None = None
        """perf_counter time the running call started; None while idle."""

    def submit(self, fn: Callable[..., Any], *args: Any) -> asyncio.Future[Any]:
        """Run ``fn(*args)`` on the worker thread; the future resolves on the calling loop."""
        loop = asyncio.get_running_loop()
        future: asyncio.Future[Any] = loop.create_future()
        self._inbox.put((loop, future, fn, args))
        return future

    async def call_within(self, policy: Any, observation: Any, budget_s: float) -> tuple[PolicyCall | None, float | None]:
        """One policy call on this thread, waited for at most ``budget_s``: (its result, None),
        or (None, ms it has been running) when it is still running — then, or when the previous
        call never returned, no new call is made (policies are not re-entrant)."""
        if self.busy_since is not None:
            return None, (time.perf_counter() - self.busy_since) * 1000.0
        start = time.perf_counter()
        future = self.submit(call_policy, policy, observation, time.perf_counter)
        future.add_done_callback(_consume)
        # asyncio.wait, not wait_for: it never cancels the call, and never swallows our own
        # cancellation when the call completes at the same moment (Python 3.11's wait_for can).
        await asyncio.wait({future}, timeout=budget_s)
        if future.done():
            return future.result(), None
        return None, (time.perf_counter() - start) * 1000.0  # an overrun (hung once it lasts)

    @property
    def busy(self) -> bool:
        return self.busy_since is not None

    def _main(self) -> None:
        if self._on_start is not None:
            try:
                self._on_start()
            except Exception:  # a tuning hook must not kill inference
                pass
        while True:
            item = self._inbox.get()
            if item is _STOP:
                return
            loop, future, fn, args = item
            self.busy_since = time.perf_counter()
            try:
                result, error = fn(*args), None
            except BaseException as exc:  # reported to the loop; the thread lives on
                result, error = None, exc
            finally:
                self.busy_since = None
            try:
                loop.call_soon_threadsafe(resolve_future, future, result, error)
            except RuntimeError:
                return  # the loop is closed: the daemon is gone

    def close(self) -> None:
        self._inbox.put(_STOP)


def resolve_future(future: asyncio.Future[Any], result: Any, error: BaseException | None) -> None:
    """Settle a call's future with its result or error, unless it was settled (cancelled) already."""
    if future.done():
        return
    if error is not None:
        future.set_exception(error)
    else:
        future.set_result(result)
