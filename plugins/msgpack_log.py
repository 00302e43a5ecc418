"""The ``msgpack`` frame sink: every record of a run into crash-safe, rotating log files.

Config: ``[log] sinks = ["msgpack"]`` and ``[log.options.msgpack]`` with the keys of
:class:`trackd.log.sink.MsgpackLogOptions` (directory, prefix, fsync_interval_s, rotate_bytes,
rotate_s, queue_records, retry_s). The format is docs/log-format.md; read logs with
``trackd log``.
"""

from __future__ import annotations

from collections.abc import Callable

from trackd import hookimpl
from trackd.interfaces import PluginContext
from trackd.log.sink import MsgpackLogOptions, MsgpackLogSink

__all__ = ["MsgpackLogOptions", "make_msgpack_sink"]


def make_msgpack_sink(options: MsgpackLogOptions | None, context: PluginContext) -> MsgpackLogSink:
    return MsgpackLogSink(options, state_dir=context.config.daemon.state_dir, emit=context.emit)


@hookimpl
def trackd_register_sinks(register: Callable[..., None]) -> None:
    register(
        "msgpack",
        make_msgpack_sink,
        options=MsgpackLogOptions,
        description="framed msgpack log files with CRCs; fsync every second, rotation by size and age",
    )
