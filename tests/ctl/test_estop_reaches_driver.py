"""``rm -rf`` of the runtime directory under ``trackd run``: the e-stop still reaches the daemon
that drives, and a second daemon on the same config is still refused.

Before the runtime watch, the first daemon kept driving with a lock and sockets that no path
named; a second ``trackd run`` took a fresh lock and the socket paths, and answered
``trackctl estop`` with "latched" while the first drove on.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from .test_against_daemon import REPO, SIM_CONFIG, eventually, status, trackctl


def sim_config_in_run_dir(directory: Path) -> Path:
    """The simulator's config with the lock and both sockets in one runtime directory, as
    /run/trackd holds them in production."""
    text = SIM_CONFIG.read_text()
    text = re.sub(r'(?m)^socket = ".*"$', f'socket = "{directory}/run/ctl.sock"', text)
    text = re.sub(r'(?m)^runtime_dir = ".*"$', f'runtime_dir = "{directory}/run"', text)
    text = re.sub(r'(?m)^state_dir = ".*"$', f'state_dir = "{directory}/state"', text)
    text = re.sub(r'(?m)^source = ".*"$', 'source = ""', text)
    path = directory / "trackd.toml"
    path.write_text(text)
    return path


def start(config: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "trackd", "run", "--config", str(config), "--duration", "120"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.fixture
def driving(socket_dir: Path) -> Iterator[tuple[Path, subprocess.Popen[str]]]:
    config = sim_config_in_run_dir(socket_dir)
    process = start(config)
    try:
        eventually(lambda: process.poll() is not None or (socket_dir / "run" / "ctl.sock").exists(), "the control socket", 60)
        if process.poll() is not None:
            pytest.fail(f"trackd run exited {process.returncode}:\n{process.stdout.read() if process.stdout else ''}")
        eventually(lambda: trackctl(config, "status", "--json").returncode == 0
                   and status(config).get("link", {}).get("state") == "up", "the simulated link up", 60)
        yield config, process
    finally:
        if process.poll() is None:
            process.kill()
        process.wait(30)


def test_after_rm_rf_trackctl_estop_latches_the_daemon_that_drives(driving: tuple[Path, subprocess.Popen[str]]) -> None:
    config, first = driving
    run_dir = config.parent / "run"
    assert status(config)["pid"] == first.pid
    shutil.rmtree(run_dir)  # what an operator's slip (or a tmpfiles clean-up) does
    eventually(lambda: (run_dir / "ctl.sock").exists() and (run_dir / "estop.sock").exists()
               and (run_dir / "trackd.lock").exists(), "the runtime files restored", 20)

    estop = trackctl(config, "estop", "after rm -rf")
    assert estop.returncode == 0 and "latched" in estop.stdout, estop.stderr
    after = status(config)
    assert after["pid"] == first.pid  # the daemon that drives answered, not another
    assert after["estop"]["latched"] and after["estop"]["reason"] == "after rm -rf"

    # A second daemon on the same config is refused by the re-taken lock, before it opens anything.
    second = subprocess.run([sys.executable, "-m", "trackd", "run", "--config", str(config), "--duration", "5"],
                            cwd=REPO, capture_output=True, text=True, timeout=60, check=False)
    assert second.returncode == 1 and f"another trackd (pid {first.pid})" in second.stderr, second.stderr
    assert first.poll() is None and status(config)["pid"] == first.pid

    first.terminate()
    out, _ = first.communicate(timeout=30)
    assert "runtime files restored" in out and "Traceback" not in out
    assert not os.path.exists(run_dir / "ctl.sock")  # its own sockets removed at the end, as at any stop
