"""Control socket round trips: an e-stop alone, and while other clients flood it with requests.

Serves a stand-in daemon (status builds a realistic dict) on a real socket in its own process and times
``ControlClient.request("estop")`` from this process, first on a quiet socket, then while N client
processes send ``status`` back to back, and while N slow-loris connections hang half-sent. An
e-stop must not wait for any other client: with slow-loris connections it costs what it costs on a
quiet socket; under a flood it takes its fair turn among the N busy clients.

    .venv/bin/python bench/bench_control.py [--rounds 300] [--flooders 8]
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing.sharedctypes
import multiprocessing.synchronize
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

from trackd.config import ControlSection
from trackd.ctl.client import ControlClient
from trackd.runtime.control_server import ControlServer


class StandIn:
    def status(self) -> dict:
        return {
            "mode": "auto",
            "tasks": {n: {"rate_hz": 30.0, "period_error_ms": {"p50": 0.5, "p99": 2.0, "max": 5.0}} for n in ("imu", "sonar", "tick", "watchdog")},
            "link": {"state": "up", "counters": {f"c{i}": i for i in range(30)}},
        }

    def estop(self, reason: str) -> None:
        pass

    def resume(self) -> None:
        pass

    def override(self, action_id: int, seconds: float) -> None:
        pass

    def set_mode(self, name: str) -> None:
        pass

    def mark(self, label: str) -> None:
        pass


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def time_estops(path: str, rounds: int) -> list[float]:
    samples = []
    with ControlClient(path) as client:
        for _ in range(rounds):
            start = time.perf_counter()
            client.request("estop", {"reason": "bench"})
            samples.append((time.perf_counter() - start) * 1000)
    return samples


def serve(path: str, ready: multiprocessing.synchronize.Event, stop: multiprocessing.synchronize.Event) -> None:
    async def run() -> None:
        config = ControlSection(socket=path, group="", max_clients=64, request_timeout_s=30)
        server = ControlServer(StandIn(), config)
        await server.start()
        ready.set()
        while not stop.is_set():
            await asyncio.sleep(0.05)
        await server.close()

    asyncio.run(run())


def flood(path: str, stop: multiprocessing.synchronize.Event, served: multiprocessing.sharedctypes.Synchronized) -> None:
    with ControlClient(path) as client:
        while not stop.is_set():
            client.request("status")
            with served.get_lock():
                served.value += 1


def main() -> int:
    import multiprocessing

    parser = argparse.ArgumentParser()
    parser.add_argument("--rounds", type=int, default=300)
    parser.add_argument("--flooders", type=int, default=8)
    args = parser.parse_args()

    # The server in its own process, like the daemon; each flooding client in its own process.
    ctx = multiprocessing.get_context("fork")
    path = str(Path(tempfile.mkdtemp(prefix="bench-ctl-", dir="/tmp")) / "ctl.sock")
    ready, stop_server, stop_flood = ctx.Event(), ctx.Event(), ctx.Event()
    server = ctx.Process(target=serve, args=(path, ready, stop_server))
    server.start()
    ready.wait(30)

    quiet = time_estops(path, args.rounds)

    served = ctx.Value("l", 0)
    flooders = [ctx.Process(target=flood, args=(path, stop_flood, served)) for _ in range(args.flooders)]
    for p in flooders:
        p.start()
    time.sleep(0.5)
    before, started = served.value, time.perf_counter()
    flooded = time_estops(path, args.rounds)
    status_rate = (served.value - before) / (time.perf_counter() - started)
    stop_flood.set()
    for p in flooders:
        p.join(10)

    lorises = []
    for _ in range(args.flooders):
        s = socket.socket(socket.AF_UNIX)
        s.connect(path)
        s.sendall(b'{"v": 1, "cmd": "sta')
        lorises.append(s)
    with_lorises = time_estops(path, args.rounds)
    for s in lorises:
        s.close()
    stop_server.set()
    server.join(10)

    print(f"# {' '.join(sys.argv)}   (server, flooders and this client in separate processes)")
    print(f"{'e-stop round trip':<34} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}")
    for name, samples in (("quiet socket", quiet), (f"{args.flooders} clients flooding status", flooded),
                          (f"{args.flooders} slow-loris connections", with_lorises)):
        print(f"{name:<34} {statistics.median(samples):8.3f} {percentile(samples, 0.99):8.3f} {max(samples):8.3f}")
    print(f"status requests served per second during the flood: {status_rate:.0f}")
    # With N busy clients the loop serves the e-stop in turn with N other requests (fair share):
    # expect about N status service times, not a wait for any one client to finish.
    per_request_ms = 1000.0 / status_rate if status_rate else float("nan")
    print(f"one status request's share of the loop: {per_request_ms:.3f} ms; "
          f"e-stop p50 under flood / that: {statistics.median(flooded) / per_request_ms:.1f} (fair share is ~{args.flooders})")
    print(f"ratio slow-loris/quiet p50: {statistics.median(with_lorises) / statistics.median(quiet):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
