"""What asyncio itself reports while the daemon runs (an accept() that failed out of descriptors
in a listener's internals, a callback that raised, a task whose exception nobody retrieved):
each kind logged once with its traceback, then only counted (``trackctl status``: loop_errors).

asyncio's default handler logs every occurrence with a traceback; a local user who can make one
happen a thousand times a second would otherwise fill the journal and the disk.
"""

from __future__ import annotations

import asyncio
from typing import Any

from trackd.logsetup import get_logger

log = get_logger("trackd.daemon")
#: Kinds remembered; past this, new kinds are counted under one key (a flood of distinct messages
#: must not grow the table without bound).
MAX_KINDS = 64


class LoopErrors:
    def __init__(self) -> None:
        self.counts: dict[str, int] = {}

    def handle(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        exc = context.get("exception")
        message = str(context.get("message") or "")
        key = f"{type(exc).__name__ if exc is not None else 'error'}: {message[:80]}"
        if key not in self.counts and len(self.counts) >= MAX_KINDS:
            key = "other kinds"
        n = self.counts[key] = self.counts.get(key, 0) + 1
        if n == 1:
            log.error("event loop reported an error (further ones of this kind are only counted)",
                      message=message, error=None if exc is None else f"{type(exc).__name__}: {exc}",
                      exc_info=exc if isinstance(exc, BaseException) else None)

    def install(self, loop: asyncio.AbstractEventLoop) -> Any:
        """Handle ``loop``'s errors; returns the handler it had, for :meth:`restore`."""
        previous = loop.get_exception_handler()
        loop.set_exception_handler(self.handle)
        return previous
