"""A serial port another process holds stops a daemon's start, with one line naming the holder.

The serial link opens its device with an exclusive flock; a second ``trackd run`` (its runtime
directory removed under the first, or its own) must not start, bind the control sockets and
answer e-stops for an MCU that the first daemon drives. The port itself decides, not a lock file.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest

from trackd.errors import TrackdError
from trackd.mcu.port_holder import device_holder
from trackd_plugins.serial_link import SerialOptions, _open_failure, make_serial_link

REPO = Path(__file__).resolve().parents[2]
HOLDER = r"""
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_NOCTTY)
fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # what pyserial's exclusive=True does
print("holding", flush=True)
time.sleep(120)
"""


@pytest.fixture
def pty() -> Iterator[str]:
    master, slave = os.openpty()
    yield os.ttyname(slave)
    os.close(slave)
    os.close(master)


@pytest.fixture
def held(pty: str) -> Iterator[tuple[str, int]]:
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, pty], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "holding"
        yield pty, holder.pid
    finally:
        holder.kill()
        holder.wait(10)


def test_the_holder_of_a_device_is_found_in_proc_locks(held: tuple[str, int]) -> None:
    device, pid = held
    assert device_holder(device) == pid


def test_a_free_device_or_a_missing_one_has_no_holder(pty: str) -> None:
    assert device_holder(pty) is None
    assert device_holder("/nonexistent/rfcomm0") is None


def test_the_serial_transport_refuses_a_held_port_before_anything_is_served(held: tuple[str, int]) -> None:
    device, pid = held
    context = SimpleNamespace(emit=None)
    with pytest.raises(TrackdError) as raised:
        make_serial_link(SerialOptions(device=device), context)  # type: ignore[arg-type]
    line = str(raised.value)
    assert "\n" not in line and line.startswith(f"device busy: {device} is held by pid {pid} (")
    assert "-c" in line  # the holder's command line, as far as it can be read


def test_a_free_port_is_taken(pty: str) -> None:
    link = make_serial_link(SerialOptions(device=pty), SimpleNamespace(emit=None))  # type: ignore[arg-type]
    assert link.options.device == pty


def test_a_busy_open_names_the_holder(held: tuple[str, int]) -> None:
    device, pid = held
    reason = _open_failure(device, OSError(11, "Resource temporarily unavailable"))
    assert reason.startswith(f"device busy: {device} is held by pid {pid}") and "\n" not in reason


def test_a_sim_link_path_whose_pty_another_process_holds_is_refused(held: tuple[str, int], tmp_path: Path) -> None:
    from trackd.plugins import get_host
    from trackd_plugins.sim_link import SimLinkOptions, make_sim_link

    device, pid = held
    link_path = tmp_path / "mcu"
    os.symlink(device, link_path)  # the first daemon's simulated MCU lives there
    context = SimpleNamespace(primitives=get_host().primitives(), shared={}, emit=None)
    with pytest.raises(TrackdError, match=rf"held by pid {pid}"):
        make_sim_link(SimLinkOptions(link_path=str(link_path)), context)  # type: ignore[arg-type]
    assert os.readlink(link_path) == device  # its link is left alone


def test_trackd_run_on_a_held_port_exits_with_one_line_and_serves_nothing(held: tuple[str, int], tmp_path: Path) -> None:
    device, pid = held
    text = (REPO / "etc" / "trackd.toml").read_text()
    text = re.sub(r'(?m)^runtime_dir = ".*"$', f'runtime_dir = "{tmp_path}/run"', text)
    text = re.sub(r'(?m)^state_dir = ".*"$', f'state_dir = "{tmp_path}/state"', text)
    text = re.sub(r'(?m)^socket = ".*"$', f'socket = "{tmp_path}/run/ctl.sock"', text)
    text = re.sub(r'(?m)^device = ".*"$', f'device = "{device}"', text)
    text = re.sub(r'(?m)^group = ".*"$', 'group = ""', text)
    config = tmp_path / "trackd.toml"
    config.write_text(text)
    result = subprocess.run([sys.executable, "-m", "trackd", "run", "--config", str(config), "--duration", "5"],
                            capture_output=True, text=True, timeout=60, cwd=REPO, check=False)
    errors = [line for line in result.stderr.splitlines() if "device busy" in line]
    assert result.returncode == 1, (result.stdout, result.stderr)  # as for a lock another trackd holds
    assert len(errors) == 1 and f"held by pid {pid}" in errors[0], result.stderr
    assert "Traceback" not in result.stderr + result.stdout
    assert not (tmp_path / "run" / "ctl.sock").exists() and not (tmp_path / "run" / "estop.sock").exists()
