"""The ``web`` frame sink: a live view of the running daemon in a browser (docs/webview.md).

Off unless configured: ``[log] sinks = ["msgpack", "web"]``, options in ``[log.options.web]``
(:class:`trackd.web.options.WebOptions`: host, port, rate_hz, history_s, max_clients, ...).
It listens on 127.0.0.1:8080 by default and writes the control token to
``<runtime_dir>/web.token`` (mode 0640, the control socket's group). Needs the ``web`` extra
(aiohttp): ``pip install 'trackd[web]'``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from trackd import hookimpl
from trackd.ctl.access import resolve_group
from trackd.errors import TrackdError
from trackd.registry import OptionError
from trackd.sim.mcu.world import WorldPort
from trackd.web.options import WebOptions
from trackd.web.token import TokenFile, check_token_path

if TYPE_CHECKING:
    from trackd.interfaces import PluginContext
    from trackd.web.server import WebView

__all__ = ["WebOptions", "make_web_view"]


def _require_aiohttp() -> None:
    try:
        import aiohttp  # noqa: F401
    except ImportError:
        raise TrackdError("the web view needs aiohttp: pip install 'trackd[web]' (or remove \"web\" from [log] sinks)") from None


def token_path(options: WebOptions, context: PluginContext) -> Path:
    return Path(options.token_file) if options.token_file else Path(context.config.daemon.runtime_dir) / "web.token"


async def make_web_view(options: WebOptions | None, context: PluginContext) -> WebView:
    _require_aiohttp()
    from trackd.web.server import WebView

    options = options or WebOptions()
    gid, group = resolve_group(context.config.control.group)
    primitives = context.primitives
    labels = {i: primitives.describe(i) for i in range(primitives.num_classes)}
    view = WebView(
        options,
        TokenFile(token_path(options, context), gid, group),
        control=context.control if context.spawn is not None else None,
        estop=context.estop,
        world=context.capability(WorldPort),
        labels=labels,
        tick_hz=context.config.tick.rate_hz,
        clock=time.monotonic,
    )
    if context.spawn is not None:  # outside the daemon (lockstep, checks) nothing listens
        await view.start()
    return view


def check_web_view(options: WebOptions | None, context: PluginContext) -> None:
    _require_aiohttp()
    options = options or WebOptions()
    try:
        gid: int | None = resolve_group(context.config.control.group)[0]
    except TrackdError:
        gid = None  # [control] group is reported where it is checked
    problem = check_token_path(token_path(options, context), gid)
    if problem:
        raise OptionError("token_file", problem)


@hookimpl
def trackd_register_sinks(register: Callable[..., None]) -> None:
    register(
        "web",
        make_web_view,
        options=WebOptions,
        check=check_web_view,
        description="a live view in the browser on 127.0.0.1:8080 (plots, pose, e-stop); docs/webview.md",
    )
