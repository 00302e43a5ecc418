"""docs/learning.md cannot go stale: its ```sh guide blocks run, in order, at the tiny size the
guide itself offers for a first try (DEMOS=2 STEPS=30 COURSES=2 EVAL=3)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "learning.md"
TINY = {"DEMOS": "2", "STEPS": "30", "COURSES": "2", "EVAL": "3"}
FENCE = re.compile(r"^```sh guide(?P<opts>[^\n]*)\n(?P<body>.*?)^```", re.M | re.S)


def guide_blocks(text: str) -> list[str]:
    return [m.group("body") for m in FENCE.finditer(text)]


def guide_script(text: str) -> str:
    """The guide's blocks, in order, as one bash script that stops at the first failing command."""
    lines = ["set -euo pipefail"]
    for i, body in enumerate(guide_blocks(text)):
        lines += [f"echo '== guide block {i + 1}'", body]
    return "\n".join(lines) + "\n"


def test_the_guide_has_the_whole_loop():
    text = GUIDE.read_text()
    commands = "\n".join(guide_blocks(text))
    for step in ("trackd sim record", "trackd log info", "trackd log plot", "trackd learn edit", "--snap",
                 "trackd learn train", "--eval-courses", "trackd config check", "trackd sim eval",
                 "sim record --correct", "trackd learn correct", "--init-from"):
        assert step in commands, step
    for documented in ("trackctl mark", "torchrun", "Share", "Options"):
        assert documented in text, documented


def test_the_guide_runs_at_its_tiny_size(tmp_path):
    bin_dir = Path(sys.executable).parent
    env = {**os.environ, **TINY, "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}", "MPLBACKEND": "Agg"}
    script = guide_script(GUIDE.read_text())
    done = subprocess.run(["bash", "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    tail = (done.stdout + done.stderr)[-4000:]
    assert done.returncode == 0, tail
    for made in ("demos", "trimmed/demo-random-1001-d0.3-s1001.tdlog", "demo-1001.png", "policies/mobility.npz",
                 "policies/manipulation.npz", "mobility.json", "run-80000.png", "policies/mobility-transfer.npz"):
        assert (tmp_path / made).exists(), made
    assert "closed loop: step" in done.stdout and "success rate:" in done.stdout
    assert len(list((tmp_path / "corrections").glob("*.tdlog"))) == int(TINY["DEMOS"])
    # At the tiny size neither controller drives: the corrected one is written only if it beat --init.
    written = (tmp_path / "policies/mobility-corrected.npz").exists()
    refused = "no corrected checkpoint beat policies/mobility.npz in closed loop" in done.stderr
    assert written != refused, tail
    assert "closed loop: policies/mobility.npz delivered on" in done.stdout
