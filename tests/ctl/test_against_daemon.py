"""Every ``trackctl`` command, from another process, against ``trackd run`` on the simulator
(etc/trackd-sim.toml with its socket and directories moved into a temporary directory)."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from .test_control_server import NOBODY, connect_as, needs_root

REPO = Path(__file__).resolve().parents[2]
SIM_CONFIG = REPO / "etc" / "trackd-sim.toml"


def sim_config(directory: Path) -> Path:
    text = SIM_CONFIG.read_text()
    text = re.sub(r'(?m)^socket = ".*"$', f'socket = "{directory}/ctl.sock"', text)
    text = re.sub(r'(?m)^runtime_dir = ".*"$', f'runtime_dir = "{directory}/run"', text)
    text = re.sub(r'(?m)^state_dir = ".*"$', f'state_dir = "{directory}/state"', text)
    # Until the shipped file names the simulator's transport, point it there.
    text = re.sub(r'(?m)^transport = "serial"$', 'transport = "sim"', text)
    # No scripted expert at the pad: with its dead-man held it would outrank every override.
    text = re.sub(r'(?m)^source = ".*"$', 'source = ""', text)
    path = directory / "trackd-sim.toml"
    path.write_text(text)
    return path


def trackctl(config: Path, *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "trackd.cli.trackctl", "--config", str(config), *argv],
        capture_output=True, text=True, timeout=30, cwd=REPO,
    )


def status(config: Path) -> dict[str, Any]:
    result = trackctl(config, "status", "--json")
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def eventually(check: Callable[[], bool], what: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if check():
            return
        time.sleep(0.1)
    raise AssertionError(f"never: {what}")


def status_when(config: Path, check: Callable[[dict[str, Any]], bool], what: str) -> dict[str, Any]:
    """The first status that passes ``check``: a momentary safe stop on a loaded machine may
    outrank an override for a tick, so a second, separate status call could see that tick."""
    seen: list[dict[str, Any]] = []

    def probe() -> bool:
        current = status(config)
        seen.append(current)
        return check(current)

    eventually(probe, what)
    return seen[-1]


@pytest.fixture
def daemon(socket_dir: Path) -> Iterator[tuple[Path, subprocess.Popen[str]]]:
    config = sim_config(socket_dir)
    process = subprocess.Popen(
        [sys.executable, "-m", "trackd", "run", "--config", str(config), "--duration", "120"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        eventually(lambda: process.poll() is not None or os.path.exists(socket_dir / "ctl.sock"), "the control socket", 60)
        if process.poll() is not None:
            pytest.fail(f"trackd run exited {process.returncode}:\n{process.stdout.read() if process.stdout else ''}")
        eventually(lambda: trackctl(config, "status", "--json").returncode == 0
                   and status(config).get("link", {}).get("state") == "up", "the simulated link up", 60)
        yield config, process
    finally:
        if process.poll() is None:
            process.kill()
        process.wait(30)


def test_every_trackctl_command_against_the_simulator(daemon: tuple[Path, subprocess.Popen[str]]) -> None:
    config, process = daemon

    text = trackctl(config, "status")
    assert text.returncode == 0
    for expected in ("mode      auto", "health    ", "link      up", "tasks", "imu", "tick", "action    applied "):
        assert expected in text.stdout, (expected, text.stdout)

    assert trackctl(config, "override", "--move", "forward", "--for", "20").returncode == 0
    overridden = status_when(config, lambda s: s["action"]["source"] == "override", "the override applied")
    assert overridden["action"]["applied"] == 5 and overridden["override"]["action_id"] == 5
    assert "override  5:middle/none/forward for" in trackctl(config, "status").stdout

    assert trackctl(config, "estop", "test").returncode == 0
    eventually(lambda: status(config)["action"]["source"] == "estop", "the e-stop applied")
    stopped = status(config)
    assert stopped["estop"]["latched"] and stopped["action"]["applied"] == 4
    assert "LATCHED" in trackctl(config, "status").stdout
    assert trackctl(config, "resume").returncode == 0
    eventually(lambda: not status(config)["estop"]["latched"], "the e-stop released")

    for mode in ("hold", "teleop", "auto"):
        assert trackctl(config, "mode", mode).returncode == 0
        assert status(config)["mode"] == mode
    assert trackctl(config, "mark", "demo", "1").returncode == 0

    bad = trackctl(config, "override", "--arm", "laser", "--for", "1")
    assert bad.returncode == 2 and "laser" in bad.stderr

    # A broken client does the daemon no harm.
    raw = socket.socket(socket.AF_UNIX)
    raw.connect(str(config.parent / "ctl.sock"))
    raw.sendall(b"\x00\xff garbage\n")
    assert b'"ok":false' in raw.recv(4096)
    raw.close()
    assert process.poll() is None and status(config)["link"]["state"] == "up"

    process.send_signal(signal.SIGTERM)
    assert process.wait(30) == 0
    assert not (config.parent / "ctl.sock").exists()
    gone = trackctl(config, "status")
    assert gone.returncode == 3 and str(config.parent / "ctl.sock") in gone.stderr


@needs_root
def test_a_non_member_is_refused_by_the_running_daemon(daemon: tuple[Path, subprocess.Popen[str]]) -> None:
    config, _ = daemon
    outcome = connect_as(str(config.parent / "ctl.sock"), NOBODY, NOBODY, [])
    assert outcome.startswith("refused:"), outcome
    assert status(config)["control"]["requests"] >= 1  # and the daemon serves on


def test_watch_follows_the_running_daemon_in_tmux(daemon: tuple[Path, subprocess.Popen[str]]) -> None:
    import shutil

    if shutil.which("tmux") is None:
        pytest.skip("tmux is not installed")
    from .test_watch_tmux import Tmux

    config, _ = daemon
    tmux = Tmux()
    try:
        tmux.start(f"cd {REPO} && {sys.executable} -m trackd.cli.trackctl --config {config} watch; echo EXIT_STATUS=$?; sleep 60")
        screen = tmux.wait_for(lambda s: "link      up" in s and "watchdog" in s, "the daemon's status")
        assert "mode      auto" in screen
        assert trackctl(config, "mode", "hold").returncode == 0
        tmux.wait_for(lambda s: "mode      hold" in s, "the mode change")
        tmux("send-keys", "-t", "w", "q")
        assert "EXIT_STATUS=0" in tmux.wait_for(lambda s: "EXIT_STATUS=" in s, "watch exiting")
    finally:
        tmux.close()
