"""A teleop source's buttons that reach the daemon the moment the press is read: the e-stop, and
a mark in the run's log.

Shared by the built-in teleop sources (``ps4``, ``keyboard``). The daemon's e-stop never raises
by contract; if it does, the press is still reported as an e-stop at the next tick, so the
failure is logged once with its traceback and only counted after that. A mark is the record
``trackctl mark`` writes (an ``Event`` of kind ``mark``, the label its message), which
``trackd log info`` lists and ``trackd learn edit`` cuts at (``@label``).
"""

from __future__ import annotations

from collections.abc import Callable

from trackd.logsetup import get_logger
from trackd.model.records import Event

#: As ``trackctl mark``'s labels.
MAX_LABEL_CHARS = 200


def label_problem(label: object) -> str:
    """Why ``label`` cannot be a mark's ("" when it can)."""
    if not isinstance(label, str) or not label.strip() or len(label) > MAX_LABEL_CHARS or not label.isprintable():
        return f"a mark label is 1 to {MAX_LABEL_CHARS} printable characters, got {label!r}"
    return ""


class EstopRelay:
    def __init__(self, estop: Callable[[str], None], reason: str, source: str) -> None:
        self._estop = estop
        self.reason = reason
        self.source = source
        self.errors = 0

    def __call__(self) -> None:
        try:
            self._estop(self.reason)
        except Exception as exc:
            self.errors += 1
            if self.errors == 1:
                get_logger(f"trackd.teleop.{self.source}").error(
                    f"{self.source} teleop: the daemon's e-stop raised; the next tick latches it (further ones are counted)",
                    error=f"{type(exc).__name__}: {exc}", exc_info=exc)


class MarkRelay:
    """``relay(label)``: a ``mark`` event into the run's log now, stamped by ``clock`` (the
    daemon's). A failing ``emit`` is logged once with its traceback, then counted."""

    def __init__(self, emit: Callable[[Event], None], clock: Callable[[], float], source: str) -> None:
        self._emit = emit
        self._clock = clock
        self.source = source
        self.marks = 0
        self.errors = 0

    def __call__(self, label: str) -> None:
        try:
            self._emit(Event(self._clock(), "mark", label, {"source": self.source}))
            self.marks += 1
        except Exception as exc:
            self.errors += 1
            if self.errors == 1:
                get_logger(f"trackd.teleop.{self.source}").error(
                    f"{self.source} teleop: the mark {label!r} could not be logged (further failures are counted)",
                    error=f"{type(exc).__name__}: {exc}", exc_info=exc)
