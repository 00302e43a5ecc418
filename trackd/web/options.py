"""The web view's settings: ``[log.options.web]`` (the view is on once ``"web"`` is in
``[log] sinks``)."""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass

from trackd.config.paths import path_setting
from trackd.config.settings import setting

#: Names a browser on the robot itself (or through an SSH tunnel) puts in the Host header.
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")


@dataclass
class WebOptions:
    #: An IP address to listen on, or "localhost". Loopback by default: reach it through an SSH
    #: tunnel (docs/webview.md); 0.0.0.0 exposes the robot's controls to the whole network.
    host: str = "127.0.0.1"
    port: int = setting(8080, ge=1, le=65535)
    #: Frames per second to each page (the plots, the pose, the status line).
    rate_hz: float = setting(10.0, ge=5.0, le=30.0)
    #: History the plots show, in seconds of policy ticks.
    history_s: float = setting(180.0, ge=10.0, le=1800.0)
    #: Pages watching at once; one more is answered 503.
    max_clients: int = setting(8, ge=1, le=64)
    #: Frames queued per page; a page this far behind is dropped (it reconnects by itself).
    queue_frames: int = setting(20, ge=2, le=1000)
    #: A page whose socket takes longer than this to accept one frame is dropped.
    send_timeout_s: float = setting(2.0, gt=0.0, le=60.0)
    #: TCP connections held at once (pages, their assets and buttons); one more is answered 503
    #: and closed. Claimed from the daemon's descriptors beside the control socket's.
    max_connections: int = setting(64, ge=2, le=4096)
    #: Connections from one address; on loopback every local user shares 127.0.0.1.
    max_connections_per_peer: int = setting(32, ge=1, le=4096)
    #: A connection whose first request has not arrived whole by then is closed.
    header_timeout_s: float = setting(10.0, gt=0.0, le=300.0)
    #: A connection idle this long between requests is closed (a page's stream is never idle).
    idle_timeout_s: float = setting(15.0, gt=0.0, le=3600.0)
    #: A request (its body, its answer read by the client) may take this long; then it is closed.
    request_timeout_s: float = setting(10.0, gt=0.0, le=300.0)
    #: The control token's file; "" is web.token in [daemon] runtime_dir. Its folder must be
    #: the daemon's (or root's) and writable by no one else, so never /tmp (trackd.web.token).
    token_file: str = path_setting("", kind="new")
    #: Extra names the page may be reached under (the Host header), e.g. "robot.local" when
    #: host is a LAN address; loopback names and host itself are always accepted.
    allowed_hosts: list[str] = setting([])

    def check(self) -> list[tuple[str, str]]:
        problems: list[tuple[str, str]] = []
        if host_problem(self.host):
            problems.append(("host", host_problem(self.host) or ""))
        if self.max_connections_per_peer > self.max_connections:
            problems.append(("max_connections_per_peer",
                             f"must be at most max_connections ({self.max_connections}); got {self.max_connections_per_peer}"))
        if self.max_connections <= self.max_clients:
            problems.append(("max_connections", f"must be more than max_clients ({self.max_clients}): each page's "
                             f"stream holds one and its buttons need another; got {self.max_connections}"))
        for i, name in enumerate(self.allowed_hosts):
            if not name or (any(c in name for c in " /:@?#[]") and not _is_ip(name)):
                problems.append((f"allowed_hosts[{i}]", f"expected a host name or IP address, got {name!r}"))
        return problems

    def bind_all(self) -> bool:
        """True when the view listens on every interface (0.0.0.0 or ::)."""
        return self.host in ("0.0.0.0", "::")

    def hosts(self) -> set[str]:
        """The Host header names (without port) a request may carry."""
        return {*LOOPBACK_NAMES, self.host.lower(), *(h.lower() for h in self.allowed_hosts)}


def _is_ip(value: str) -> bool:
    try:
        ipaddress.ip_address(value)
    except ValueError:
        return False
    return True


def host_problem(host: str) -> str | None:
    """Why ``host`` cannot be listened on, or None."""
    if host == "localhost" or _is_ip(host):
        return None
    return (f"expected an IP address to listen on (127.0.0.1, ::1, a LAN address, 0.0.0.0) or "
            f"\"localhost\", got {host!r}; keep 127.0.0.1 and use an SSH tunnel (docs/webview.md)")
