"""structlog, configured once: readable console lines on a TTY, JSON lines otherwise (journald)."""

from __future__ import annotations

import logging
import sys
from typing import TextIO

import structlog

_configured = False
_announcer: structlog.typing.FilteringBoundLogger | None = None


class _CurrentStderr:
    """sys.stderr looked up at each write, so a replaced or captured stream is never held on to."""

    def write(self, text: str) -> int:
        return sys.stderr.write(text)

    def flush(self) -> None:
        sys.stderr.flush()


def configure_logging(level: str = "info", stream: TextIO | None = None, *, json: bool | None = None) -> None:
    global _configured
    if json is None:
        json = not (stream or sys.stderr).isatty()
    numeric = logging.getLevelName(level.upper())
    processors: list[structlog.typing.Processor] = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
    ]
    if json:
        processors += [structlog.processors.format_exc_info, structlog.processors.JSONRenderer()]
    else:
        processors += [structlog.dev.ConsoleRenderer(colors=False)]
    global _announcer
    _announcer = structlog.wrap_logger(
        structlog.PrintLogger(file=stream or _CurrentStderr()),
        processors=processors,
        wrapper_class=structlog.make_filtering_bound_logger(logging.NOTSET),
    )
    structlog.configure(
        processors=processors,
        wrapper_class=structlog.make_filtering_bound_logger(numeric),
        logger_factory=structlog.PrintLoggerFactory(file=stream or _CurrentStderr()),
        cache_logger_on_first_use=False,
    )
    _configured = True


def get_logger(name: str) -> structlog.typing.FilteringBoundLogger:
    if not _configured:
        configure_logging("warning")
    return structlog.get_logger(name)


def announce(event: str, **fields: object) -> None:
    """An info record that every log level shows: the few lines that say what the daemon is
    doing (ready, stopped), so a run at ``log_level = "warning"`` is not silent about itself."""
    if _announcer is None:
        configure_logging("warning")
    assert _announcer is not None
    _announcer.info(event, **fields)
