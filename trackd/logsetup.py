"""structlog, configured once: readable console lines on a TTY, JSON lines otherwise (journald).

Every JSON line carries its syslog ``priority`` (3 error, 4 warning, 6 info, 7 debug). Under
systemd (``$JOURNAL_STREAM`` names our stderr) each line also starts with the ``<N>`` prefix
journald reads as the priority (sd-daemon(3)), so ``journalctl -u trackd -p err`` finds errors.
The standard library's loggers (asyncio, pyserial, pluggy) go through the same processors, so
their records are JSON lines with a priority too, never bare tracebacks.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Any, TextIO

import structlog

_configured = False
_announcer: structlog.typing.FilteringBoundLogger | None = None

#: structlog level names -> syslog priorities (RFC 5424).
SYSLOG_PRIORITY = {"critical": 2, "exception": 3, "error": 3, "warning": 4, "info": 6, "debug": 7}


class _CurrentStderr:
    """sys.stderr looked up at each write, so a replaced or captured stream is never held on to."""

    def write(self, text: str) -> int:
        return sys.stderr.write(text)

    def flush(self) -> None:
        sys.stderr.flush()


def _add_priority(_logger: Any, _method: str, event_dict: dict[str, Any]) -> dict[str, Any]:
    event_dict["priority"] = SYSLOG_PRIORITY.get(str(event_dict.get("level", "info")), 6)
    return event_dict


class _JournalPrefix:
    """Renders as ``<priority>`` + the line, the form journald parses on a stream."""

    def __init__(self, renderer: Any) -> None:
        self.renderer = renderer

    def __call__(self, logger: Any, method: str, event_dict: dict[str, Any]) -> str:
        return f"<{event_dict.get('priority', 6)}>{self.renderer(logger, method, event_dict)}"


def stderr_is_journal(stream: TextIO | None = None) -> bool:
    """True when ``$JOURNAL_STREAM`` (``device:inode``) is the stream we log to."""
    value = os.environ.get("JOURNAL_STREAM", "")
    try:
        device, inode = (int(part) for part in value.split(":"))
        st = os.fstat((stream or sys.stderr).fileno())
    except (ValueError, OSError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (device, inode)


def configure_logging(level: str = "info", stream: TextIO | None = None, *, json: bool | None = None) -> None:
    global _configured, _announcer
    if json is None:
        json = not (stream or sys.stderr).isatty()
    numeric = logging.getLevelName(level.upper())
    shared: list[structlog.typing.Processor] = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
    ]
    renderer: Any
    if json:
        shared += [_add_priority, structlog.processors.format_exc_info]
        renderer = structlog.processors.JSONRenderer()
        if stderr_is_journal(stream):
            renderer = _JournalPrefix(renderer)
    else:
        renderer = structlog.dev.ConsoleRenderer(colors=False)
    processors = [*shared, renderer]
    out = stream or _CurrentStderr()
    _announcer = structlog.wrap_logger(
        structlog.PrintLogger(file=out),
        processors=processors,
        wrapper_class=structlog.make_filtering_bound_logger(logging.NOTSET),
    )
    structlog.configure(
        processors=processors,
        wrapper_class=structlog.make_filtering_bound_logger(numeric),
        logger_factory=structlog.PrintLoggerFactory(file=out),
        cache_logger_on_first_use=False,
    )
    _route_stdlib_logging(numeric, shared, renderer, out)
    _configured = True


def _route_stdlib_logging(level: int, shared: list[Any], renderer: Any, out: Any) -> None:
    handler = logging.StreamHandler(out)
    handler.setFormatter(
        structlog.stdlib.ProcessorFormatter(
            foreign_pre_chain=[structlog.stdlib.add_logger_name, *shared],
            processors=[structlog.stdlib.ProcessorFormatter.remove_processors_meta, renderer],
        )
    )
    handler.set_name("trackd")
    root = logging.getLogger()
    for old in [h for h in root.handlers if h.get_name() == "trackd"]:
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level)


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
