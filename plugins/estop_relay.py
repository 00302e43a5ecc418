"""A teleop source's e-stop button, passed to the daemon the moment the press is read.

Shared by the built-in teleop sources (``ps4``, ``keyboard``). The daemon's e-stop never raises
by contract; if it does, the press is still reported as an e-stop at the next tick, so the
failure is logged once with its traceback and only counted after that.
"""

from __future__ import annotations

from collections.abc import Callable

from trackd.logsetup import get_logger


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
