"""What the robot's install costs: install size, the daemon's peak RSS and its time to READY.

    .venv/bin/python bench/bench_footprint.py [--python OTHER_VENV/bin/python ...] [--repeats 3]

Runs ``trackd run`` on the shipped learned controllers (etc/trackd-sim-learned.toml, the
simulator behind the real serial protocol) for a few seconds under each interpreter given
(this one first, the baseline), and prints per interpreter: the size of its environment, whether
torch is installed in it, the daemon's peak resident memory (ru_maxrss of the child) and the
READY time the daemon reports, as medians of ``--repeats`` runs and as ratios to the baseline.
A robot's install is ``python -m venv robot && robot/bin/pip install 'trackd[ps4]'``: compare it
with ``--python robot/bin/python``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def env_size_mb(python: str) -> float:
    prefix = subprocess.run([python, "-c", "import sys; print(sys.prefix)"], capture_output=True, text=True, check=True)
    total = 0
    for dirpath, _dirs, files in os.walk(prefix.stdout.strip()):
        for name in files:
            path = os.path.join(dirpath, name)
            if not os.path.islink(path):
                total += os.path.getsize(path)
    return total / 1e6


def has_torch(python: str) -> bool:
    probe = "import importlib.util, sys; sys.exit(0 if importlib.util.find_spec('torch') else 1)"
    return subprocess.run([python, "-c", probe]).returncode == 0


def one_run(python: str, seconds: float) -> float:
    """READY after s of one daemon run (its peak RSS lands in this process's RUSAGE_CHILDREN)."""
    with tempfile.TemporaryDirectory() as tmp:
        config = (ROOT / "etc" / "trackd-sim-learned.toml").read_text()
        # Relative paths resolve against the config's folder: the models are the checkout's,
        # the daemon's directories the temporary folder's.
        config = config.replace('"../trackd/data/policies/', f'"{ROOT}/trackd/data/policies/')
        config = config.replace('"../runs', '"runs')
        Path(tmp, "learned.toml").write_text(config)
        out = subprocess.run(
            [python, "-m", "trackd", "run", "--config", "learned.toml", "--duration", str(seconds)],
            cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, timeout=seconds + 60,
        )
        ready = None
        for line in out.stderr.splitlines():
            try:
                record = json.loads(line)
            except ValueError:
                continue
            if record.get("event") == "trackd ready":
                ready = float(record["after_s"])
        if out.returncode != 0 or ready is None:
            raise SystemExit(f"{python}: the daemon did not reach READY (exit {out.returncode}): {out.stderr[-800:]}")
        return ready


def measure(python: str, seconds: float, repeats: int) -> tuple[float, float]:
    """(peak RSS MB over the runs, median READY s). Run in a process of its own per interpreter,
    so that RUSAGE_CHILDREN's ru_maxrss (the largest child waited for) is this interpreter's."""
    import resource

    ready = statistics.median(one_run(python, seconds) for _ in range(repeats))
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, ready


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--python", action="append", default=[], help="another environment's python (repeatable)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=4.0)
    args = parser.parse_args()
    pythons = [sys.executable, *args.python]
    rows = []
    for python in pythons:
        code = (
            "import sys, json; sys.path.insert(0, sys.argv[1]); import bench_footprint as b;"
            "print(json.dumps(b.measure(sys.argv[2], float(sys.argv[3]), int(sys.argv[4]))))"
        )
        out = subprocess.run(
            [sys.executable, "-c", code, str(Path(__file__).parent), python, str(args.seconds), str(args.repeats)],
            capture_output=True, text=True,
        )
        if out.returncode != 0:
            raise SystemExit(out.stderr[-1500:])
        rss, ready = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append((python, env_size_mb(python), has_torch(python), rss, ready))
    base = rows[0]
    print(f"{'environment':<40} {'size MB':>9} {'torch':>6} {'peak RSS MB':>12} {'READY s':>8}   ratios to the first")
    for python, size, torch, rss, ready in rows:
        print(
            f"{python[-40:]:<40} {size:>9.0f} {'yes' if torch else 'no':>6} {rss:>12.1f} {ready:>8.2f}"
            f"   size {size / base[1]:.2f}  RSS {rss / base[3]:.2f}  READY {ready / base[4]:.2f}"
        )


if __name__ == "__main__":
    main()
