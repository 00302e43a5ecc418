"""Benchmark: what watching pages cost the control loop — tick-interval p99, 5 pages vs none.

    .venv/bin/python bench/bench_webview.py [--rounds 3] [--seconds 10] [--clients 5]

One process, one daemon (``trackd run``'s code on the simulator, the scripted expert driving,
the ``web`` frame sink on a free loopback port). The phases take turns, ``--rounds`` times,
``--seconds`` each, so a noisy spell of a shared machine falls on both alike: no page connected,
then ``--clients`` pages reading ``/events`` (in a child process, as browsers would be). The
figure is the interval between consecutive policy ticks (target 100 ms): p50, p99 and max of
|interval - 100 ms|, pooled per phase, and the ratio of the pages' p99 to the baseline's.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CLIENTS = r"""
import http.client, sys, threading
port, n = int(sys.argv[1]), int(sys.argv[2])
def read():
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    c.request("GET", "/events")
    r = c.getresponse()
    while r.read1(65536):
        pass
threads = [threading.Thread(target=read, daemon=True) for _ in range(n)]
for t in threads: t.start()
for t in threads: t.join()
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_config(folder: Path, port: int) -> Path:
    text = (ROOT / "etc" / "trackd-sim.toml").read_text()
    text = re.sub(r"(?m)^runtime_dir = .*$", f'runtime_dir = "{folder}/run"', text)
    text = re.sub(r"(?m)^state_dir = .*$", f'state_dir = "{folder}"', text)
    text = re.sub(r"(?m)^socket = .*$", f'socket = "{folder}/run/ctl.sock"', text)
    text = re.sub(r"(?m)^sinks = .*$", 'sinks = ["web"]', text) + f"\n[log.options.web]\nport = {port}\n"
    path = folder / "bench-web.toml"
    path.write_text(text)
    return path


def figures(intervals: list[float], period: float) -> tuple[float, float, float]:
    errors = sorted(abs(i - period) * 1000 for i in intervals)
    if not errors:
        return math.nan, math.nan, math.nan
    pick = lambda q: errors[min(len(errors) - 1, max(0, math.ceil(q * len(errors)) - 1))]  # noqa: E731
    return pick(0.50), pick(0.99), errors[-1]


async def measure(args: argparse.Namespace) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    from trackd.config import load_config
    from trackd.model.records import Tick
    from trackd.plugins import get_host
    from trackd.runtime.daemon import Daemon

    folder = Path(tempfile.mkdtemp(prefix="bench-webview-"))
    port = free_port()
    host = get_host()
    config = load_config(write_config(folder, port), host)
    daemon = Daemon(config, host, install_signals=False)
    running = asyncio.create_task(daemon.run())
    await asyncio.wait_for(daemon.ready.wait(), 60)
    view = dict(daemon.parts.sinks)["web"]
    phase = {"name": "warm-up"}
    starts: dict[str, list[list[float]]] = {"none": [], "pages": []}
    write = view.write

    def recording(record):  # the tick's own start time, as the tick stamped it
        if isinstance(record, Tick) and phase["name"] in starts:
            starts[phase["name"]][-1].append(record.t)
        write(record)

    view.write = recording
    publish = view.publish
    work: dict[str, list[float]] = {"none": [], "pages": []}

    def timed_publish() -> None:  # the view's own task: what it takes from the loop per frame
        started = time.perf_counter()
        publish()
        if phase["name"] in work:
            work[phase["name"]].append(time.perf_counter() - started)

    view.publish = timed_publish
    await asyncio.sleep(2.0)
    try:
        for r in range(args.rounds):
            phase["name"] = "none"
            starts["none"].append([])
            await asyncio.sleep(args.seconds)
            phase["name"] = "connecting"
            child = subprocess.Popen([sys.executable, "-c", CLIENTS, str(port), str(args.clients)])
            deadline = time.monotonic() + 20
            while len(view.clients) < args.clients:
                if time.monotonic() > deadline:
                    raise SystemExit(f"only {len(view.clients)} of {args.clients} pages connected")
                await asyncio.sleep(0.05)
            phase["name"] = "pages"
            starts["pages"].append([])
            await asyncio.sleep(args.seconds)
            phase["name"] = "closing"
            child.terminate()
            child.wait(10)
            while len(view.clients):
                await asyncio.sleep(0.05)
            print(f"  round {r + 1}/{args.rounds} done", file=sys.stderr)
    finally:
        daemon.request_stop("bench done")
        await running
    stats = view.stats()
    if stats["dropped_slow"]:
        print(f"  note: {stats['dropped_slow']} page(s) dropped as too slow", file=sys.stderr)
    intervals = {k: [b - a for run in v for a, b in zip(run, run[1:])] for k, v in starts.items()}
    return intervals, work


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--clients", type=int, default=5)
    args = parser.parse_args()
    intervals, work = asyncio.run(measure(args))
    period = 0.1
    print(f"tick interval error |interval - 100 ms|, ms ({args.rounds} rounds x {args.seconds:g} s per phase)")
    print(f"  {'phase':<14} {'ticks':>6} {'p50':>7} {'p99':>7} {'max':>7}  p99 ratio")
    base = figures(intervals["none"], period)
    for name, label in (("none", "no page"), ("pages", f"{args.clients} pages")):
        p50, p99, worst = figures(intervals[name], period)
        ratio = p99 / base[1] if base[1] > 0 else math.nan
        print(f"  {label:<14} {len(intervals[name]):>6} {p50:>7.2f} {p99:>7.2f} {worst:>7.2f}  {ratio:>5.2f}x")
    print("the view's publisher, per frame (its own task, on the loop), ms")
    for name, label in (("none", "no page"), ("pages", f"{args.clients} pages")):
        spent = sorted(w * 1000 for w in work[name]) or [math.nan]
        print(f"  {label:<14} {len(spent):>6} frames  mean {sum(spent) / len(spent):6.3f}  "
              f"p99 {spent[min(len(spent) - 1, math.ceil(0.99 * len(spent)) - 1)]:6.3f}  max {spent[-1]:6.3f}")


if __name__ == "__main__":
    main()
