"""``trackctl watch``: the status, redrawn full-screen a few times a second; q or Ctrl-C quits.

A daemon that goes away (a restart) is shown as unreachable and reconnected to, not fatal.
"""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING

from trackd.ctl.client import ControlClient, DaemonUnreachable
from trackd.ctl.protocol import Refused
from trackd.ctl.render import Describe, render_status
from trackd.errors import UsageError

if TYPE_CHECKING:
    import curses

QUIT_KEYS = (ord("q"), ord("Q"), 27)  # 27: Escape


def screen_lines(client: ControlClient, describe: Describe | None) -> list[str]:
    try:
        return render_status(client.request("status"), describe)
    except DaemonUnreachable as exc:
        client.close()
        return [f"trackd unreachable, retrying: {exc}"]


def _draw(screen: curses.window, lines: list[str], footer: str) -> None:
    import curses

    screen.erase()
    height, width = screen.getmaxyx()
    for row, line in enumerate(lines[: max(height - 1, 0)]):
        screen.addnstr(row, 0, line, max(width - 1, 0))
    if height > 1:
        screen.addnstr(height - 1, 0, footer, max(width - 1, 0), curses.A_REVERSE)
    screen.refresh()


def watch(client: ControlClient, describe: Describe | None, interval_s: float = 0.25) -> int:
    """Run until q/Escape/Ctrl-C. Returns the exit status."""
    if not (sys.stdin.isatty() and sys.stdout.isatty()):
        raise UsageError("watch needs a terminal; in scripts use: trackctl status --json")
    # Refused (e.g. a forbidden user) is final: report it before taking over the screen.
    client.request("hello")
    import curses

    def loop(screen: curses.window) -> int:
        curses.curs_set(0)
        screen.timeout(int(interval_s * 1000))
        while True:
            started = time.monotonic()
            try:
                lines = screen_lines(client, describe)
            except Refused as exc:
                lines = [str(exc)]
            footer = f" {client.path}  every {interval_s:g} s  q quits "
            _draw(screen, lines, footer)
            # getch waits at most the interval; keys pressed meanwhile are answered at once.
            while True:
                key = screen.getch()
                if key in QUIT_KEYS:
                    return 0
                if key == -1 or time.monotonic() - started >= interval_s:
                    break

    try:
        return curses.wrapper(loop)
    except KeyboardInterrupt:
        return 0
    except curses.error as exc:  # e.g. TERM unset or unknown
        raise UsageError(f"watch cannot drive this terminal ({exc}); check TERM, or use: trackctl status") from None
