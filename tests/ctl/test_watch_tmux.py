"""``trackctl watch`` in a real terminal (tmux): it draws, refreshes, survives a daemon going away,
and quits cleanly on q and on Ctrl-C. Skipped where tmux is not installed."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from .conftest import ServedDaemon

pytestmark = pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed")


class Tmux:
    def __init__(self) -> None:
        self.server = f"trackctl-test-{uuid.uuid4().hex[:8]}"
        self.env = {**os.environ, "TERM": "xterm-256color"}
        self.env.pop("TMUX", None)

    def __call__(self, *args: str) -> str:
        return subprocess.run(["tmux", "-L", self.server, *args], env=self.env, capture_output=True, text=True, timeout=10).stdout

    def start(self, command: str) -> None:
        self("new-session", "-d", "-s", "w", "-x", "110", "-y", "40", command)

    def screen(self) -> str:
        return self("capture-pane", "-p", "-t", "w")

    def wait_for(self, predicate: Callable[[str], bool], what: str, timeout_s: float = 20.0) -> str:
        deadline = time.monotonic() + timeout_s
        screen = ""
        while time.monotonic() < deadline:
            screen = self.screen()
            if predicate(screen):
                return screen
            time.sleep(0.1)
        raise AssertionError(f"screen never showed {what}; it shows:\n{screen}")

    def close(self) -> None:
        self("kill-server")


@pytest.fixture
def tmux() -> Iterator[Tmux]:
    t = Tmux()
    yield t
    t.close()


def watch_command(socket_path: str) -> str:
    cli = f"{sys.executable} -m trackd.cli.trackctl --socket {socket_path} watch --interval 0.2"
    # The shell reports how watch ended, then keeps the pane for the test to read.
    return f"{cli}; echo EXIT_STATUS=$?; sleep 60"


def test_watch_draws_refreshes_and_quits_on_q(served: ServedDaemon, tmux: Tmux) -> None:
    tmux.start(watch_command(served.path))
    screen = tmux.wait_for(lambda s: "mode      auto" in s, "the status")
    assert "pid 4242" in screen and "q quits" in screen and "imu" in screen
    served.target.mode = "hold"  # the daemon changes: the screen follows
    tmux.wait_for(lambda s: "mode      hold" in s, "the refreshed mode")
    tmux("send-keys", "-t", "w", "q")
    screen = tmux.wait_for(lambda s: "EXIT_STATUS=" in s, "watch exiting")
    assert "EXIT_STATUS=0" in screen
    assert "q quits" not in screen  # the terminal was restored, not left in the full-screen view


def test_watch_quits_cleanly_on_ctrl_c(served: ServedDaemon, tmux: Tmux) -> None:
    tmux.start(watch_command(served.path))
    tmux.wait_for(lambda s: "mode      auto" in s, "the status")
    tmux("send-keys", "-t", "w", "C-c")
    screen = tmux.wait_for(lambda s: "EXIT_STATUS=" in s, "watch exiting")
    assert "EXIT_STATUS=0" in screen and "Traceback" not in screen


def test_watch_shows_a_lost_daemon_and_keeps_going(socket_dir: Path, tmux: Tmux) -> None:
    daemon = ServedDaemon(socket_dir)
    with daemon:
        tmux.start(watch_command(daemon.path))
        tmux.wait_for(lambda s: "mode      auto" in s, "the status")
    screen = tmux.wait_for(lambda s: "unreachable" in s, "the daemon gone")
    assert daemon.path in screen.replace("\n", "")
    tmux("send-keys", "-t", "w", "q")
    assert "EXIT_STATUS=0" in tmux.wait_for(lambda s: "EXIT_STATUS=" in s, "watch exiting")


def test_watch_with_no_daemon_exits_3_before_taking_the_screen(socket_dir: Path, tmux: Tmux) -> None:
    tmux.start(watch_command(str(socket_dir / "absent.sock")))
    screen = tmux.wait_for(lambda s: "EXIT_STATUS=" in s, "watch exiting")
    assert "EXIT_STATUS=3" in screen and "cannot reach trackd" in screen


def test_watch_without_a_terminal_is_a_usage_error(served: ServedDaemon) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "trackd.cli.trackctl", "--socket", served.path, "watch"],
        capture_output=True, text=True, timeout=30, stdin=subprocess.DEVNULL,
    )
    assert result.returncode == 2 and "status --json" in result.stderr
