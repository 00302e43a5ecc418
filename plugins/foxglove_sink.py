"""The ``foxglove`` frame sink: the running daemon, live in Foxglove (docs/webview.md, "Foxglove").

Off unless configured: ``[log] sinks = ["msgpack", "foxglove"]``, options in
``[log.options.foxglove]`` (:class:`FoxgloveOptions`: host, port, allow_remote, queue_records,
client_backlog). It serves foxglove-sdk's WebSocket server on 127.0.0.1:8765 by default, with
the channels and schemas of ``trackd log export --format mcap``. Needs the ``foxglove`` extra:
``pip install 'trackd[foxglove]'``. This module reads and checks the options without the SDK;
:mod:`trackd.log.foxglove_live`, which imports it, is imported by the factory alone.
"""

from __future__ import annotations

import importlib.util
import ipaddress
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from trackd import hookimpl
from trackd.config.settings import setting
from trackd.errors import TrackdError
from trackd.web.options import host_problem

if TYPE_CHECKING:
    from trackd.interfaces import PluginContext
    from trackd.log.foxglove_live import FoxgloveLive

__all__ = ["FoxgloveOptions", "check_foxglove_sink", "make_foxglove_sink"]

DESCRIPTION = "live channels for Foxglove on ws://127.0.0.1:8765, as the MCAP export's; docs/webview.md"


@dataclass
class FoxgloveOptions:
    #: An IP address to listen on, or "localhost". Loopback unless allow_remote: the server has
    #: no login and no connection limit, so reach it through an SSH tunnel (docs/webview.md).
    host: str = "127.0.0.1"
    #: Foxglove's own default, 8765; the web view's is 8080.
    port: int = setting(8765, ge=1, le=65535)
    #: Needed to listen on anything but loopback (a LAN address, 0.0.0.0): the network is trusted.
    allow_remote: bool = False
    #: Records the loop may queue for the sender (~10 s of a run's records); more drops the oldest.
    queue_records: int = setting(2048, ge=64, le=1_000_000)
    #: Messages the server buffers per client; a client this far behind loses its oldest ones.
    client_backlog: int = setting(1024, ge=16, le=1_000_000)

    def check(self) -> list[tuple[str, str]]:
        problem = host_problem(self.host)
        if problem:
            return [("host", problem.replace("(docs/webview.md)", "(docs/webview.md, \"Foxglove, live\")"))]
        if not self.allow_remote and not is_loopback(self.host):
            return [("host", f"{self.host!r} is not a loopback address, and anyone who reaches the Foxglove server "
                             "watches the robot with no login; keep 127.0.0.1 and use an SSH tunnel "
                             "(docs/webview.md, \"Foxglove, live\"), or set allow_remote = true on a trusted network")]
        return []


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _require_sdk() -> None:
    # Looked up, not imported: `trackd config check` stays as light as the robot's install.
    try:
        found = importlib.util.find_spec("foxglove") is not None
    except (ImportError, ValueError):  # ValueError: blocked in sys.modules (None), as a test does
        found = False
    if not found:
        raise TrackdError("the foxglove sink needs foxglove-sdk: pip install 'trackd[foxglove]' "
                          "(or remove \"foxglove\" from [log] sinks)")


async def make_foxglove_sink(options: FoxgloveOptions | None, context: PluginContext) -> FoxgloveLive:
    _require_sdk()
    from trackd.log.foxglove_live import FoxgloveLive

    options = options or FoxgloveOptions()
    # Outside the daemon (lockstep, checks) nothing listens; in it, the sink listens at open.
    return FoxgloveLive(options.host, options.port, queue_records=options.queue_records,
                        client_backlog=options.client_backlog, listen=context.spawn is not None,
                        remote=not is_loopback(options.host))


def check_foxglove_sink(options: FoxgloveOptions | None, context: PluginContext) -> None:
    _require_sdk()


@hookimpl
def trackd_register_sinks(register: Callable[..., None]) -> None:
    register("foxglove", make_foxglove_sink, options=FoxgloveOptions, check=check_foxglove_sink,
             description=DESCRIPTION)
