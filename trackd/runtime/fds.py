"""The daemon's file descriptors, shared out so that no listener can take the last of them.

Every listener that holds a descriptor per connection (the control socket, the web view) claims
its connection limit from :data:`BUDGET` when it starts; the claims together never exceed the
soft RLIMIT_NOFILE less what was open at the first claim and :data:`FD_RESERVE`. The reserve is
what the rest of the daemon may still open while every listener is full: log rotation, a link
reopened, a plugin's file, a lookup. The e-stop needs none of it: its datagram socket is open
from the start and its sender's authorisation is resolved ahead (trackd.ctl.access).
"""

from __future__ import annotations

import os
import resource

from trackd.logsetup import get_logger

log = get_logger("trackd.control")

#: Descriptors kept free for everything else the daemon opens (logs, devices, plugins, lookups,
#: and the connections a listener accepts in one batch before it can close them).
FD_RESERVE = 128


def raise_fd_limit(cap: int = 1 << 20) -> int:
    """Raise the soft RLIMIT_NOFILE to the hard limit (at most ``cap``); returns the soft limit.
    The daemon uses epoll, never select(), so it has no use for systemd's 1024 default."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    target = cap if hard == resource.RLIM_INFINITY else min(hard, cap)
    if soft != resource.RLIM_INFINITY and soft < target:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
            soft = target
        except (ValueError, OSError):
            pass
    return soft


def open_descriptors() -> int:
    """How many descriptors this process has open now (0 when /proc/self cannot say)."""
    try:
        return len(os.listdir("/proc/self/fd"))
    except OSError:
        return 0


class FdBudget:
    """Connection limits claimed against one descriptor table."""

    def __init__(self) -> None:
        self._room: int | None = None
        self._claims: dict[int, int] = {}
        self.soft_limit = 0

    def room(self) -> int:
        """Descriptors all listeners together may hold."""
        if self._room is None:
            soft = raise_fd_limit()
            self.soft_limit = soft
            free = soft - open_descriptors()
            self._room = free - FD_RESERVE if free > 2 * FD_RESERVE else max(1, free // 2)
        return self._room

    def claim(self, owner: object, name: str, wanted: int, share: float = 1.0) -> int:
        """Up to ``wanted`` descriptors for ``owner`` (at least 1), and at most ``share`` of the
        whole room (so that a listener that starts first cannot leave the control socket none);
        fewer, and said so once, when the other claims leave less."""
        left = self.room() - sum(n for key, n in self._claims.items() if key != id(owner))
        granted = max(1, min(wanted, left, int(self.room() * share)))
        if granted < wanted:
            log.warning(f"{name}: connection limit lowered to fit the descriptor limit", wanted=wanted,
                        granted=granted, fd_limit=self.soft_limit, reserve=FD_RESERVE)
        self._claims[id(owner)] = granted
        return granted

    def release(self, owner: object) -> None:
        self._claims.pop(id(owner), None)


#: The daemon's one budget (one process, one descriptor table).
BUDGET = FdBudget()
