"""Exceptions raised by plugins: each kind of failure logged once with its traceback, all counted.

A policy that raises every tick at 10 Hz must not flood the journal, and must not go unseen
either: the first exception of each (kind, plugin) is logged at error level with its
traceback; the rest are counted, and the counts are in ``trackctl status`` (``plugin_errors``).
"""

from __future__ import annotations

from trackd.logsetup import get_logger

log = get_logger("trackd.plugins")


class PluginErrors:
    def __init__(self) -> None:
        #: "kind:plugin" -> exceptions seen
        self.counts: dict[str, int] = {}

    def record(self, kind: str, plugin: str, exc: BaseException) -> int:
        """Count one exception; log it (with its traceback) if it is the first of its key."""
        key = f"{kind}:{plugin}"
        n = self.counts[key] = self.counts.get(key, 0) + 1
        if n == 1:
            log.error(
                "plugin raised",
                kind=kind,
                plugin=plugin,
                error=f"{type(exc).__name__}: {exc}",
                exc_info=exc,
                later="counted, not logged: see plugin_errors in trackctl status",
            )
        return n

    def record_bad_value(self, kind: str, plugin: str, what: str) -> int:
        """Count one value a plugin returned that the runtime cannot use (it raised nothing);
        logged the first time for its key, counted with the exceptions in ``plugin_errors``."""
        key = f"{kind}:{plugin}"
        n = self.counts[key] = self.counts.get(key, 0) + 1
        if n == 1:
            log.error("plugin returned a value it may not", kind=kind, plugin=plugin, value=what,
                      later="counted, not logged: see plugin_errors in trackctl status")
        return n
