"""Benchmark: what Foxglove clients cost the control loop — tick-interval p99 with 0, 1 and 5 clients.

    .venv/bin/python bench/bench_foxglove.py [--rounds 3] [--seconds 10] [--clients 1,5]

One process, one daemon (``trackd run``'s code on the simulator, the scripted expert driving at
the 10 Hz tick, the ``foxglove`` frame sink on a free loopback port, its records the run's real
ones: IMU, sonar, ticks, events). The phases take turns, ``--rounds`` times, ``--seconds`` each,
so a noisy spell of a shared machine falls on all alike: no client, then each count of clients
(in a child process, ``tests/log/foxglove_client.py``: each subscribes to every channel and reads
every message, as the Foxglove app does; at a lower priority, ``--client-nice``, since on a robot
they run on the operator's laptop). The figure is the interval between consecutive policy
ticks (target 100 ms): p50, p99 and max of |interval - 100 ms|, pooled per phase, and each p99's
ratio to the no-client one's. Beside it: what the tick itself spends in the sink's ``write``, the
sender thread's work per batch, and the process's threads.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
CLIENT = ROOT / "tests" / "log" / "foxglove_client.py"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_config(folder: Path, port: int) -> Path:
    text = (ROOT / "etc" / "trackd-sim.toml").read_text()
    text = re.sub(r"(?m)^runtime_dir = .*$", f'runtime_dir = "{folder}/run"', text)
    text = re.sub(r"(?m)^state_dir = .*$", f'state_dir = "{folder}"', text)
    text = re.sub(r"(?m)^socket = .*$", f'socket = "{folder}/run/ctl.sock"', text)
    text = re.sub(r"(?m)^sinks = .*$", 'sinks = ["foxglove"]', text) + f"\n[log.options.foxglove]\nport = {port}\n"
    path = folder / "bench-foxglove.toml"
    path.write_text(text)
    return path


def pick(values: list[float], q: float) -> float:
    return values[min(len(values) - 1, max(0, math.ceil(q * len(values)) - 1))] if values else math.nan


def figures(intervals: list[float], period: float) -> tuple[float, float, float]:
    errors = sorted(abs(i - period) * 1000 for i in intervals)
    return pick(errors, 0.50), pick(errors, 0.99), (errors[-1] if errors else math.nan)


async def measure(args: argparse.Namespace) -> dict[str, dict[str, list[float]]]:
    from trackd.config import load_config
    from trackd.model.records import Tick
    from trackd.plugins import get_host
    from trackd.runtime.daemon import Daemon

    folder = Path(tempfile.mkdtemp(prefix="bench-foxglove-"))
    port = free_port()
    host = get_host()
    daemon = Daemon(load_config(write_config(folder, port), host), host, install_signals=False)
    running = asyncio.create_task(daemon.run())
    await asyncio.wait_for(daemon.ready.wait(), 60)
    sink = dict(daemon.parts.sinks)["foxglove"]
    phases = ["none", *(f"{n}" for n in args.clients)]
    phase = {"name": "warm-up"}
    out: dict[str, dict[str, list[float]]] = {p: {"starts": [], "write": [], "batch": [], "threads": []} for p in phases}
    runs: dict[str, list[list[float]]] = {p: [] for p in phases}
    write = sink.write

    def recording(record):  # the tick's own start time, as the tick stamped it; and write's cost
        started = time.perf_counter_ns()
        write(record)
        spent = time.perf_counter_ns() - started
        if phase["name"] in out:
            out[phase["name"]]["write"].append(spent / 1000)
            if isinstance(record, Tick):
                runs[phase["name"]][-1].append(record.t)

    sink.write = recording
    send = sink.send_pending

    def timed_send() -> int:  # on the sender thread: what one batch takes there
        started = time.perf_counter()
        sent = send()
        if sent and phase["name"] in out:
            out[phase["name"]]["batch"].append((time.perf_counter() - started) * 1000)
        return sent

    sink.send_pending = timed_send
    await asyncio.sleep(2.0)
    try:
        for r in range(args.rounds):
            for name in phases:
                child = None
                if name != "none":
                    phase["name"] = "connecting"
                    child = subprocess.Popen([sys.executable, str(CLIENT), str(port), name],
                                             preexec_fn=lambda: os.nice(args.client_nice))
                    deadline = time.monotonic() + 30
                    while sink.stats()["clients"] < int(name):
                        if time.monotonic() > deadline or child.poll() is not None:
                            raise SystemExit(f"only {sink.stats()['clients']} of {name} clients subscribed")
                        await asyncio.sleep(0.05)
                    await asyncio.sleep(0.5)  # past the subscriptions' first burst
                phase["name"] = name
                runs[name].append([])
                await asyncio.sleep(args.seconds)
                out[name]["threads"].append(len(os.listdir("/proc/self/task")))
                phase["name"] = "closing"
                if child is not None:
                    child.terminate()
                    child.wait(10)
                    while sink.stats()["clients"]:
                        await asyncio.sleep(0.05)
            print(f"  round {r + 1}/{args.rounds} done", file=sys.stderr)
    finally:
        daemon.request_stop("bench done")
        await running
    stats = sink.stats()
    print(f"  sink: handed {stats['handed']}, sent {stats['sent']}, unwatched {stats['unwatched']}, "
          f"dropped {stats['dropped_queue_full']}, errors {stats['errors']}", file=sys.stderr)
    for name in phases:
        out[name]["starts"] = [b - a for run in runs[name] for a, b in zip(run, run[1:])]
        # Each round's worst: one noisy spell of a shared machine shows as one round, not as the sink.
        out[name]["round_max"] = [max((abs(b - a - 0.1) * 1000 for a, b in zip(run, run[1:])), default=math.nan)
                                  for run in runs[name]]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--clients", type=lambda s: [int(n) for n in s.split(",")], default=[1, 5])
    parser.add_argument("--client-nice", type=int, default=10,
                        help="niceness added to the clients' process (default 10): on a robot they run on the "
                             "operator's laptop, so their own decoding must not count as the sink's cost; 0 to share")
    args = parser.parse_args()
    out = asyncio.run(measure(args))
    labels = {"none": "no client", **{str(n): f"{n} client{'s' if n > 1 else ''}" for n in args.clients}}
    print(f"tick interval error |interval - 100 ms|, ms ({args.rounds} rounds x {args.seconds:g} s per phase; "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; the clients at nice +{args.client_nice} "
          f"from the daemon's {os.nice(0)})")
    print(f"  {'phase':<12} {'ticks':>6} {'p50':>7} {'p95':>7} {'p99':>7} {'max':>7}  p99 ratio   each round's max")
    base = figures(out["none"]["starts"], 0.1)
    for name, label in labels.items():
        p50, p99, worst = figures(out[name]["starts"], 0.1)
        p95 = pick(sorted(abs(i - 0.1) * 1000 for i in out[name]["starts"]), 0.95)
        ratio = p99 / base[1] if base[1] > 0 else math.nan
        rounds = " ".join(f"{m:.1f}" for m in out[name]["round_max"])
        print(f"  {label:<12} {len(out[name]['starts']):>6} {p50:>7.2f} {p95:>7.2f} {p99:>7.2f} {worst:>7.2f}  "
              f"{ratio:>5.2f}x      {rounds}")
    print("the sink's write (on the loop, every record), us; the sender's batch (its thread, every 20 ms), ms; threads")
    for name, label in labels.items():
        w, b = sorted(out[name]["write"]), sorted(out[name]["batch"])
        print(f"  {label:<12} write p50 {pick(w, 0.5):5.1f} p99 {pick(w, 0.99):5.1f} max {(w or [math.nan])[-1]:7.1f}   "
              f"batch {len(b):>5} mean {sum(b) / len(b) if b else math.nan:6.3f} p99 {pick(b, 0.99):6.3f}   "
              f"threads {max(out[name]['threads'] or [0])}")


if __name__ == "__main__":
    main()
