"""What ``trackd run --demo`` prints while the robot drives, on a terminal and in a pipe, and the
lines after its summary that say where to look next."""

from __future__ import annotations

import os
import pty
import re
import select
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TRACKD = str(Path(sys.executable).with_name("trackd"))


def _config(tmp_path: Path, web_port: int | None = None) -> Path:
    text = (ROOT / "etc" / "trackd-sim.toml").read_text()
    text = re.sub(r"(?m)^runtime_dir = .*$", f'runtime_dir = "{tmp_path}/run"', text)
    text = re.sub(r"(?m)^state_dir = .*$", f'state_dir = "{tmp_path}"', text)
    text = re.sub(r"(?m)^socket = .*$", f'socket = "{tmp_path}/run/ctl.sock"', text)
    if web_port is not None:
        text = re.sub(r"(?m)^sinks = .*$", 'sinks = ["msgpack", "web"]', text) + f"\n[log.options.web]\nport = {web_port}\n"
    path = tmp_path / "demo.toml"
    path.write_text(text)
    return path


def test_without_a_terminal_progress_is_whole_lines_then_where_to_look_next(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    config = _config(tmp_path, web_port=port)
    proc = subprocess.run([TRACKD, "run", "--config", str(config), "--demo", "--duration", "3"],
                          capture_output=True, text=True, timeout=120)
    out = proc.stdout
    assert "\r" not in out and "\x1b" not in out
    assert f"live view: http://127.0.0.1:{port}/ (while the daemon runs)" in out
    progress = [line for line in out.splitlines() if line.startswith("course ")]
    assert progress, out
    assert re.match(r"course +[\d.]+/9 m +\d+%  mode mobility  action \d+:\S+ \(\S+\) +[\d.]+ s \(.*limit 150 s\)", progress[0])
    tail = out[out.index("where to look next:"):].splitlines()
    assert tail[1].startswith(f"  live view   http://127.0.0.1:{port}/ while trackd runs")
    assert tail[2].startswith("  this run    trackd log plot -o run.png ") and tail[2].endswith(".tdlog")
    assert tail[3] == f"  the course  trackd sim show --config {config} --course paper-demo --seed 0 -o course.png"
    assert out.index("trackd run: NOT DELIVERED") < out.index("where to look next:")


def test_on_a_terminal_progress_is_one_line_redrawn_in_place(tmp_path):
    config = _config(tmp_path)
    master, slave = pty.openpty()
    proc = subprocess.Popen([TRACKD, "run", "--config", str(config), "--demo", "--duration", "3"],
                            stdout=slave, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    os.close(slave)
    chunks = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 1.0)
        if ready:
            try:
                data = os.read(master, 65536)
            except OSError:  # the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        elif proc.poll() is not None:
            break
    proc.wait(30)
    os.close(master)
    out = b"".join(chunks).decode()
    redraws = re.findall(r"\r\x1b\[2K(course [^\r\n]*)", out)
    assert len(redraws) >= 3, out  # ~3 s at 2 redraws a second
    assert all("mode mobility" in r and " s (" in r for r in redraws)
    # The summary starts on a clean line, not after a half-erased progress line.
    assert re.search(r"\r\x1b\[2K(\r\n)?trackd run: NOT DELIVERED", out), out[-500:]
    assert "  live view   off; add \"web\" to [log] sinks" in out and "where to look next:" in out


def test_on_a_terminal_a_log_line_starts_on_a_clean_line():
    import io

    from trackd.cli.run import DemoProgress, _ClearsProgress

    out = io.StringIO()
    progress = DemoProgress(object(), out, tty=True)
    out.write("course 1.0/9 m")
    progress._drawn = True
    err = io.StringIO()
    _ClearsProgress(err, progress).write("warning: safe-stop\n")
    assert out.getvalue().endswith("\r\x1b[2K") and err.getvalue() == "warning: safe-stop\n" and not progress._drawn


def test_a_config_without_log_level_logs_no_info_lines_among_the_progress(tmp_path):
    config = _config(tmp_path)
    config.write_text(re.sub(r"(?m)^log_level = .*\n", "", config.read_text()))
    proc = subprocess.run([TRACKD, "run", "--config", str(config), "--demo", "--duration", "3"],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120, check=False)
    lines = proc.stdout.splitlines()
    assert [line for line in lines if line.startswith("course ")], proc.stdout
    # Only what needs the user (a safe stop's warning on a loaded machine) may stand beside the progress.
    logged = [line for line in lines if line.startswith("{")]
    assert all('"level": "info"' not in line for line in logged), logged


def test_the_demo_log_level_is_the_flag_then_the_configs_then_warning(tmp_path):
    from trackd.cli.run import demo_log_level
    from trackd.config import load_config

    config = _config(tmp_path)
    text = config.read_text()
    config.write_text(re.sub(r"(?m)^log_level = .*$", 'log_level = "info"', text))
    assert demo_log_level(None, str(config), load_config(config)) == "info"  # the config says so
    assert demo_log_level("debug", str(config), load_config(config)) == "debug"
    config.write_text(re.sub(r"(?m)^log_level = .*\n", "", text))
    assert demo_log_level(None, str(config), load_config(config)) == "warning"
