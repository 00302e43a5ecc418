"""Fixed-rate loops side by side: trackd's task loop against donkeycar's own Vehicle loop.

    .venv/bin/python bench/bench_loop_peers.py [--rounds 10] [--seconds 3] [--hz 20] [--work-ms 5]

One process, one loop at a time, the same work in each (``--work-ms`` of CPU per iteration at
``--hz``). The loops take turns: ``--rounds`` rounds of ``--seconds`` each, so a noisy spell of a
shared machine falls on all of them alike; the figures pool every round. Rows:
  trackd timerfd     trackd.runtime.timer.run_every with a timerfd at each absolute deadline
  trackd timerfd+spin  the same armed [daemon] wake_spin_ms early (the default), as the daemon
                     runs its tasks
  trackd sleep       the same loop on asyncio.sleep (the daemon before the timerfd), the baseline
  donkeycar Vehicle  donkeycar 5.3.0's Vehicle.start with one part doing the work
                     (sleep(period - elapsed) on time.time)
Figures: the rate achieved against the target (rate error), and the p99 and max of
|period - 1/hz| between consecutive starts of the work (period jitter); ratios are to the
baseline row.

donkeycar is imported from its own files without its dependencies (its package __init__, which
imports its whole stack, is skipped), for this bench only:
    .venv/bin/pip install --no-deps donkeycar==5.3.0
Without it, its row is left out and the script says so.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import math
import sys
import time
import types
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from trackd.config import DaemonSection  # noqa: E402
from trackd.core.ratekeeper import RateKeeper  # noqa: E402
from trackd.runtime import timer as timers  # noqa: E402


def spin(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def figures(rounds: list[list[float]], hz: float) -> tuple[float, float, float]:
    """(rate error, p99 jitter ms, max jitter ms) of the work's start times, pooled over rounds."""
    periods = [b - a for starts in rounds for a, b in zip(starts, starts[1:])]
    rate = sum(len(s) - 1 for s in rounds) / sum(s[-1] - s[0] for s in rounds)
    errors = sorted(abs(p - 1.0 / hz) * 1000 for p in periods)
    p99 = errors[max(0, math.ceil(0.99 * len(errors)) - 1)]
    return (rate - hz) / hz, p99, errors[-1]


def trackd_loop(seconds: float, hz: float, work_s: float, use_timerfd: bool, spin_s: float = 0.0) -> list[float]:
    starts: list[float] = []

    def work(_now: float) -> None:
        starts.append(time.perf_counter())
        spin(work_s)

    async def main() -> None:
        keeper = RateKeeper("bench", hz, time.monotonic())
        if not use_timerfd:  # the loop as it was: asyncio.sleep to each deadline
            original = timers.make_timer
            timers.make_timer = lambda clock=time.monotonic: timers.SleepTimer(clock)
        try:
            await timers.run_every(keeper, work, running=lambda: len(starts) < int(seconds * hz), spin_s=spin_s)
        finally:
            if not use_timerfd:
                timers.make_timer = original

    asyncio.run(main())
    return starts


def load_donkeycar_vehicle() -> types.ModuleType | None:
    spec = importlib.util.find_spec("donkeycar")
    if spec is None or not spec.submodule_search_locations:
        return None
    folder = Path(list(spec.submodule_search_locations)[0])
    package = types.ModuleType("donkeycar")
    package.__path__ = [str(folder)]  # a bare package: its __init__ (pyfiglet, the whole stack) is skipped
    sys.modules["donkeycar"] = package
    if importlib.util.find_spec("prettytable") is None:  # used only by its profiler's report
        class PrettyTable:
            def __init__(self, *args: object, **kwargs: object) -> None:
                pass

            def add_row(self, *args: object) -> None:
                pass

        stub = types.ModuleType("prettytable")
        stub.PrettyTable = PrettyTable  # type: ignore[attr-defined]
        sys.modules["prettytable"] = stub
    import logging

    logging.getLogger("donkeycar").setLevel(logging.WARNING)
    from donkeycar import vehicle  # type: ignore[import-not-found]

    return vehicle


def donkeycar_loop(vehicle_module: types.ModuleType, seconds: float, hz: float, work_s: float) -> list[float]:
    starts: list[float] = []

    class Work:
        def run(self) -> None:
            starts.append(time.perf_counter())
            spin(work_s)

    car = vehicle_module.Vehicle()
    car.add(Work(), inputs=[], outputs=[])
    car.start(rate_hz=hz, max_loop_count=int(seconds * hz))
    return starts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--seconds", type=float, default=3.0, help="per loop and round")
    parser.add_argument("--hz", type=float, default=20.0)
    parser.add_argument("--work-ms", type=float, default=5.0)
    args = parser.parse_args()
    work_s = args.work_ms / 1000
    vehicle = load_donkeycar_vehicle()
    loops = {
        "trackd sleep": lambda: trackd_loop(args.seconds, args.hz, work_s, use_timerfd=False),
        "trackd timerfd": lambda: trackd_loop(args.seconds, args.hz, work_s, use_timerfd=True),
        "trackd timerfd+spin": lambda: trackd_loop(
            args.seconds, args.hz, work_s, use_timerfd=True, spin_s=DaemonSection().wake_spin_ms / 1000
        ),
    }
    if vehicle is None:
        print("donkeycar is not installed: `.venv/bin/pip install --no-deps donkeycar==5.3.0` adds its row")
    else:
        loops["donkeycar Vehicle"] = lambda: donkeycar_loop(vehicle, args.seconds, args.hz, work_s)
    runs: dict[str, list[list[float]]] = {name: [] for name in loops}
    for _ in range(args.rounds):
        for name, loop in loops.items():
            runs[name].append(loop())
    rows = [(name, figures(rounds, args.hz)) for name, rounds in runs.items()]
    print(f"{args.hz:g} Hz, {args.work_ms:g} ms of work, {args.rounds} rounds of {args.seconds:g} s per loop")
    print(f"{'loop':<20} {'rate error':>11} {'p99 jitter ms':>14} {'max jitter ms':>14}   p99 vs trackd sleep")
    base_p99 = rows[0][1][1]
    for name, (rate_error, p99, worst) in rows:
        print(f"{name:<20} {rate_error * 100:>+10.2f}% {p99:>14.3f} {worst:>14.3f}   {p99 / base_p99:.2f}")


if __name__ == "__main__":
    main()
