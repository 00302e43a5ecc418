"""The daemon's frame sinks: opened at start, written with every record, closed at the end.

A sink that cannot open refuses the start in one line (a run must not drive unlogged because a
plugin failed before the first tick). A sink whose writes fail is counted and its first
exception logged with its traceback, never raised into the tick; while its writes keep failing,
the daemon's health carries a warning saying so, since every record it drops is lost.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from trackd.core.plugin_errors import PluginErrors
from trackd.errors import TrackdError
from trackd.logsetup import get_logger
from trackd.model.records import Record

log = get_logger("trackd.daemon")

#: Failed writes in a row before health warns: a tick's worth of records, so one transient
#: failure (a full pipe for an instant) is counted but not announced.
WARN_AFTER = 10


class FrameSinks:
    def __init__(self, sinks: Sequence[tuple[str, Any]], plugin_errors: PluginErrors) -> None:
        self.sinks = list(sinks)
        self.plugin_errors = plugin_errors
        self.errors = 0
        self.opened: list[tuple[str, Any]] = []
        self._closed: set[int] = set()
        #: name -> (failed writes in a row, the last failure)
        self._failing: dict[str, tuple[int, str]] = {}

    def open(self, header: Any) -> None:
        """Open each sink in config order; the first that raises refuses the start (those opened
        before it are in :attr:`opened`, for the shutdown to close)."""
        for name, sink in self.sinks:
            try:
                sink.open(header)
            except TrackdError:
                raise
            except Exception as exc:
                log.error("log sink failed to open", sink=name, error=f"{type(exc).__name__}: {exc}", exc_info=exc)
                raise TrackdError(
                    f"log sink {name!r} could not open: {type(exc).__name__}: {exc}; check its [log.options.{name}] "
                    f"(trackd config check), or leave {name!r} out of [log] sinks"
                ) from None
            self.opened.append((name, sink))

    def write(self, record: Record) -> None:
        for name, sink in self.opened:
            if id(sink) in self._closed:
                continue
            try:
                sink.write(record)
            except Exception as exc:  # a sink must never break the tick; logged once, counted
                self.errors += 1
                self.plugin_errors.record("sink", name, exc)
                count = self._failing.get(name, (0, ""))[0] + 1
                self._failing[name] = (count, f"{type(exc).__name__}: {exc}")
                if count == WARN_AFTER:
                    log.warning("log sink keeps failing: records are being lost", sink=name,
                                error=self._failing[name][1], failed_in_a_row=count)
            else:
                failed = self._failing.pop(name, None)
                if failed is not None and failed[0] >= WARN_AFTER:
                    log.warning("log sink writes again", sink=name, failed_in_a_row=failed[0])

    def closing(self, sink: Any) -> None:
        """``sink`` is being closed: no record is written to it after this."""
        self._closed.add(id(sink))

    def warnings(self) -> list[str]:
        """One line per sink whose last :data:`WARN_AFTER` or more writes all failed."""
        return [f"sink {name}: the last {count} writes failed ({error}); its records are lost"
                for name, (count, error) in self._failing.items() if count >= WARN_AFTER]
