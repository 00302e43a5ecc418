"""Benchmark: the daemon in real time on the simulator, against naive and relative-sleep loops.

What it runs, all in one process and one event loop, at the same time:

* the daemon (``trackd run``'s code): the simulated MCU on a pty, the serial link, IMU 30 Hz,
  sonar 20 Hz, policy tick 10 Hz with paper-size LSTM policies (2 layers, 800 hidden, 45 classes,
  m = 25 and 55; random weights — the cost is what matters) or ``--standin`` a numpy load of the
  same arithmetic, the msgpack log on;
* a naive loop (``await asyncio.sleep(period)``) at 30 and 20 Hz;
* a donkeycar-style loop (``sleep(period - elapsed)``) at 30 and 20 Hz.

Then, separately, ``trackd run`` as a child process: seconds from exec to READY=1 (read from a
notify socket this script listens on) and the child's RSS. Last, the task loop alone against its
peers, donkeycar 5.3.0's own Vehicle loop among them (bench/bench_loop_peers.py; ``--no-peers``
skips it).

    .venv/bin/python bench/bench_daemon.py              # 30 s
    .venv/bin/python bench/bench_daemon.py --long       # the 10-minute run
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


# -- measurement -----------------------------------------------------------------------------------


class LoopHoldMeter:
    """Times every callback the event loop runs (asyncio.Handle._run), i.e. how long each held it."""

    def __init__(self) -> None:
        self.samples: list[float] = []
        self.recording = False
        self.worst_s = 0.0
        self.worst = ""
        self._original = asyncio.events.Handle._run

    def install(self) -> None:
        original, samples, clock, meter = self._original, self.samples, time.perf_counter, self

        def timed_run(handle: asyncio.events.Handle) -> None:
            start = clock()
            original(handle)
            if meter.recording:
                held = clock() - start
                samples.append(held)
                if held > meter.worst_s:
                    meter.worst_s, meter.worst = held, repr(handle)[:160]

        asyncio.events.Handle._run = timed_run  # type: ignore[method-assign]

    def remove(self) -> None:
        asyncio.events.Handle._run = self._original  # type: ignore[method-assign]


def pct(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    ordered = sorted(values)
    return ordered[max(0, math.ceil(q / 100 * len(ordered)) - 1)]


def loop_figures(name: str, hz: float, wakes: list[float], lateness: list[float] | None = None) -> dict:
    """Rate, missed ticks, deadline error and interval jitter from a loop's wake-up times."""
    period = 1.0 / hz
    span = wakes[-1] - wakes[0] if len(wakes) > 1 else math.nan
    rate = (len(wakes) - 1) / span if span > 0 else math.nan
    expected = int(span / period) + 1 if span > 0 else len(wakes)
    if lateness is None:  # against the ideal absolute schedule from its first wake-up
        lateness = [w - (wakes[0] + i * period) for i, w in enumerate(wakes)]
    jitter = [abs((b - a) - period) for a, b in zip(wakes, wakes[1:])]
    return {
        "name": name,
        "hz": hz,
        "rate": rate,
        "rate_err_pct": (rate - hz) / hz * 100,
        "missed": max(0, expected - len(wakes)),
        "late_p99_ms": pct(lateness, 99) * 1000,
        "late_max_ms": max(lateness) * 1000,
        "jitter_p99_ms": pct(jitter, 99) * 1000,
        "jitter_max_ms": max(jitter) * 1000 if jitter else math.nan,
    }


async def naive_loop(hz: float, wakes: list[float]) -> None:
    while True:
        await asyncio.sleep(1.0 / hz)
        wakes.append(time.monotonic())


async def relative_loop(hz: float, wakes: list[float]) -> None:
    period = 1.0 / hz
    while True:
        start = time.time()
        wakes.append(time.monotonic())
        sleep_for = period - (time.time() - start)
        if sleep_for > 0:
            await asyncio.sleep(sleep_for)


def rss_mb(pid: int | str = "self") -> tuple[float, float]:
    """(VmRSS, VmHWM) in MB."""
    fields = {}
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                fields[key] = int(value.split()[0]) / 1024
    return fields.get("VmRSS", math.nan), fields.get("VmHWM", math.nan)


# -- set-up ----------------------------------------------------------------------------------------


def write_paper_size_policies(directory: Path) -> dict[str, Path]:
    from trackd.inference.policyfile import write_policy_file
    from trackd.inference.sliding import LstmWeights
    from trackd.model.actions import PrimitiveTable
    from trackd.model.records import OBSERVATION_FEATURES

    rng = np.random.default_rng(0)
    hidden, classes, features = 800, 45, len(OBSERVATION_FEATURES)
    paths = {}
    for mode, window in (("mobility", 25), ("manipulation", 55)):
        def w(*shape: int) -> np.ndarray:
            return (rng.standard_normal(shape) * 0.03).astype(np.float32)

        weights = LstmWeights(
            w_ih=[w(4 * hidden, features), w(4 * hidden, hidden)],
            w_hh=[w(4 * hidden, hidden), w(4 * hidden, hidden)],
            b_ih=[w(4 * hidden), w(4 * hidden)],
            b_hh=[w(4 * hidden), w(4 * hidden)],
            fc_w=w(classes, hidden),
            fc_b=w(classes),
            mean=np.zeros(features, np.float32),
            std=np.ones(features, np.float32),
            fill=np.array([0, 0, 0, 400], np.float32),
        )
        path = directory / f"{mode}.npz"
        write_policy_file(path, weights, window=window, mode=mode, features=OBSERVATION_FEATURES,
                          primitives_fingerprint=PrimitiveTable.default().fingerprint())
        paths[mode] = path
    return paths


class StandInPolicy:
    """Full recomputation of a paper-size 2-layer LSTM window as matrix-vector products (~385 MFLOP)."""

    window = 25

    def __init__(self) -> None:
        rng = np.random.default_rng(1)
        self.w1 = rng.standard_normal((3200, 804), dtype=np.float32) * 0.03
        self.w2 = rng.standard_normal((3200, 1600), dtype=np.float32) * 0.03

    def reset(self) -> None:
        pass

    def step(self, observation: np.ndarray) -> int:
        h1 = np.zeros(800, np.float32)
        h2 = np.zeros(800, np.float32)
        x = np.zeros(804, np.float32)
        for _ in range(self.window):
            x[:4] = observation
            x[4:] = h1
            h1 = np.tanh(self.w1 @ x)[:800]
            h2 = np.tanh(self.w2 @ np.concatenate([h1, h2]))[:800]
        return 4


def write_config(directory: Path, policies: dict[str, Path] | None, course: str) -> Path:
    lines = [
        "[daemon]", 'log_level = "warning"', f'runtime_dir = "{directory}/run"', f'state_dir = "{directory}"',
        "[link]", 'transport = "sim"', "[link.options]", f'course = "{course}"',
        "[mission]", 'controller = "delivery"',
        "[control]", f'socket = "{directory}/run/ctl.sock"', 'group = ""',
        "[log]", 'sinks = ["msgpack"]',
    ]
    for mode in ("mobility", "manipulation"):
        lines.append(f"[policies.{mode}]")
        if policies is None:
            lines.append('plugin = "standin"' if mode == "mobility" else 'plugin = "idle"')
        else:
            lines += ['plugin = "lstm"', f"[policies.{mode}.options]", f'model = "{policies[mode]}"']
    if course != "stationary":
        lines += ["[teleop]", 'source = "expert"']
    path = directory / "bench.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


# -- the two measurements --------------------------------------------------------------------------


def time_to_ready(config: Path, directory: Path) -> dict:
    """``trackd run`` as a child: exec → READY=1 over a real notify socket; its RSS once ready."""
    sock_path = str(directory / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(sock_path)
    server.settimeout(30)
    env = dict(os.environ, NOTIFY_SOCKET=sock_path)
    start = time.monotonic()
    child = subprocess.Popen([sys.executable, "-m", "trackd", "run", "--config", str(config), "--duration", "6"],
                             env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ready_s = math.nan
    try:
        while True:
            message = server.recv(4096).decode()
            if "READY=1" in message:
                ready_s = time.monotonic() - start
                break
    except TimeoutError:
        pass
    time.sleep(2.0)  # a few seconds of ticks, then its memory
    rss, hwm = rss_mb(child.pid) if child.poll() is None else (math.nan, math.nan)
    child.wait(timeout=30)
    server.close()
    return {"ready_s": ready_s, "rss_mb": rss, "hwm_mb": hwm, "exit": child.returncode}


async def realtime_run(config_path: Path, duration: float, standin: bool, meter: LoopHoldMeter) -> dict:
    from trackd import hookimpl
    from trackd.config import load_config
    from trackd.plugins import PluginHost
    from trackd.runtime.daemon import Daemon

    host = PluginHost()
    if standin:
        class StandInPlugin:
            @hookimpl
            def trackd_register_policies(self, register):  # noqa: ANN001
                register("standin", lambda options, context: StandInPolicy(), description="bench load")

        host.register(StandInPlugin(), "bench-standin")
    config = load_config(config_path, host)
    daemon = Daemon(config, host, duration_s=duration, install_signals=False)
    daemon_task = asyncio.create_task(daemon.run())
    while not daemon.keepers:
        await asyncio.sleep(0.01)
    keeper_wakes: dict[str, list[float]] = {}
    keeper_late: dict[str, list[float]] = {}
    for name, keeper in daemon.keepers.items():
        keeper_wakes[name], keeper_late[name] = [], []
        original = keeper.wake

        def wake(now: float, _orig=original, _w=keeper_wakes[name], _l=keeper_late[name]):  # noqa: ANN001
            result = _orig(now)
            _w.append(now)
            _l.append(result.late_s)
            return result

        keeper.wake = wake  # type: ignore[method-assign]
    # Measure from READY on: start-up (loading policy files, opening the pty) is not steady state.
    await daemon.ready.wait()
    meter.recording = True
    wakes: dict[str, list[float]] = {}
    baselines = {}
    for kind, loop in (("naive", naive_loop), ("relative", relative_loop)):
        for hz in (30.0, 20.0):
            name = f"{kind} {hz:g} Hz"
            wakes[name] = []
            baselines[name] = (hz, asyncio.create_task(loop(hz, wakes[name])))
    latencies = daemon.policy_latency_ms
    result = await daemon_task
    meter.recording = False
    for _hz, task in baselines.values():
        task.cancel()
    rows = [loop_figures(f"trackd {n}", daemon.keepers[n].rate_hz, keeper_wakes[n], keeper_late[n])
            for n in ("tick",)]  # samples have no loop of their own: they reach the controller on arrival
    rows += [loop_figures(name, hz, wakes[name]) for name, (hz, _t) in baselines.items()]
    return {"rows": rows, "result": result, "latency_ms": list(latencies), "rss": rss_mb()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=30.0, help="seconds of real-time run (default 30)")
    parser.add_argument("--long", action="store_true", help="the 10-minute run (600 s)")
    parser.add_argument("--standin", action="store_true", help="numpy stand-in load instead of LSTM policy files")
    parser.add_argument("--course", default="stationary", help="sim course (default stationary: never ends)")
    parser.add_argument("--no-peers", action="store_true", help="skip the loop-against-peers table (bench_loop_peers.py)")
    args = parser.parse_args()
    duration = 600.0 if args.long else args.duration
    command = " ".join(["bench/bench_daemon.py", *sys.argv[1:]])

    with tempfile.TemporaryDirectory(prefix="trackd-bench-") as tmp:
        directory = Path(tmp)
        policies = None if args.standin else write_paper_size_policies(directory)
        config = write_config(directory, policies, args.course)
        ready = time_to_ready(config, directory) if policies is not None else None
        meter = LoopHoldMeter()
        meter.install()
        try:
            run = asyncio.run(realtime_run(config, duration, args.standin, meter))
        finally:
            meter.remove()

    print(f"# {command}   ({duration:g} s real time, {os.cpu_count()} CPUs, load {'LSTM files' if policies else 'stand-in'})")
    print(f"{'loop':<22}{'rate Hz':>9}{'err %':>8}{'missed':>8}{'deadline p99/max ms':>22}{'interval jitter p99/max ms':>29}")
    for r in run["rows"]:
        print(f"{r['name']:<22}{r['rate']:>9.3f}{r['rate_err_pct']:>8.2f}{r['missed']:>8d}"
              f"{r['late_p99_ms']:>12.2f}/{r['late_max_ms']:<9.2f}{r['jitter_p99_ms']:>18.2f}/{r['jitter_max_ms']:<9.2f}")
    by = {r["name"]: r for r in run["rows"]}
    for hz, task in ((30, "imu"), (20, "sonar")):
        ours = by[f"trackd {task}"]
        for kind in ("naive", "relative"):
            other = by[f"{kind} {hz} Hz"]
            print(f"  {task} vs {kind} {hz} Hz: deadline p99 {other['late_p99_ms'] / ours['late_p99_ms']:.1f}x smaller, "
                  f"jitter p99 {other['jitter_p99_ms'] / ours['jitter_p99_ms']:.1f}x smaller")
    holds = meter.samples
    print(f"loop hold per callback: p50 {pct(holds, 50) * 1e3:.3f} ms, p99 {pct(holds, 99) * 1e3:.3f} ms, "
          f"max {max(holds) * 1e3:.1f} ms, >2 ms: {sum(h > 0.002 for h in holds)} of {len(holds)}")
    print(f"  longest: {meter.worst}")
    lat = run["latency_ms"]
    if lat:
        print(f"policy step (on its thread): p50 {pct(lat, 50):.1f} ms, p99 {pct(lat, 99):.1f} ms, max {max(lat):.1f} ms")
    result = run["result"]
    print(f"safe stops: {result.faults or 'none'}; skipped: "
          + ", ".join(f"{n} {s['skipped']}" for n, s in result.tasks.items()))
    print(f"bench process RSS {run['rss'][0]:.0f} MB (peak {run['rss'][1]:.0f} MB; includes the baselines and the meter)")
    if ready is not None:
        print(f"trackd run child: READY after {ready['ready_s']:.2f} s from exec, RSS {ready['rss_mb']:.0f} MB "
              f"(peak {ready['hwm_mb']:.0f} MB), exit {ready['exit']}")
    if not args.no_peers:
        # The task loop alone against its peers (donkeycar's own Vehicle loop among them), in
        # this same process: bench/bench_loop_peers.py, its default rounds.
        sys.path.insert(0, str(Path(__file__).parent))
        import bench_loop_peers

        print()
        sys.argv = [sys.argv[0]]
        bench_loop_peers.main()
    return 0


if __name__ == "__main__":
    sys.exit(main())
