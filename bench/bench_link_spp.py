"""Spurious safe stops on a Bluetooth-SPP-like link: the daemon on the simulator, in real time.

    .venv/bin/python bench/bench_link_spp.py                  # 10 min on SPP, then 10 min direct
    .venv/bin/python bench/bench_link_spp.py --minutes 1      # a short run
    .venv/bin/python bench/bench_link_spp.py --stale-periods 9  # the trade-off: longer limits

The daemon (``trackd run``'s code) runs against the simulated MCU on a pty, a stationary world,
the idle policies, at the default settings, with ``[link.options.radio] kind = "spp"`` (latency
10–60 ms, a 150–250 ms gap every 30 s on average). Nothing is wrong with the robot or the link,
so every ``safe-stop`` event is spurious. The baseline, in the same process, is the same run
over a direct wire. ``--stale-periods N`` sets both staleness limits (the link's
``silence_periods`` and the watchdog's ``stale_periods``) to N periods.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

CONFIG = """
[daemon]
log_level = "error"
runtime_dir = "{dir}"
state_dir = "{dir}"

[link]
transport = "sim"

[link.options]
course = "stationary"
silence_periods = {stale}

[link.options.radio]
kind = "{radio}"
seed = {seed}

[watchdog]
stale_periods = {stale}

[mission]
controller = "delivery"

[policies.mobility]
plugin = "idle"

[policies.manipulation]
plugin = "idle"

[control]
socket = ""

[log]
sinks = []
"""


async def one_run(radio: str, minutes: float, stale: float, seed: int, verbose: bool = False) -> dict[str, float]:
    from trackd.config import load_config
    from trackd.plugins import PluginHost
    from trackd.runtime.daemon import Daemon

    with tempfile.TemporaryDirectory(prefix="trackd-spp-") as directory:
        path = Path(directory) / "trackd.toml"
        path.write_text(CONFIG.format(dir=directory, radio=radio, stale=stale, seed=seed))
        host = PluginHost()
        config = load_config(path, host)
        daemon = Daemon(config, host, duration_s=None, install_signals=False)
        events: list = []
        emit = daemon._emit

        def record(r):  # noqa: ANN001, ANN202
            if ready and getattr(r, "TYPE", "") == "event":
                events.append(r)
            emit(r)

        ready = False
        daemon._emit = record  # type: ignore[method-assign]
        task = asyncio.create_task(daemon.run())
        await daemon.ready.wait()
        await asyncio.sleep(1.0)  # the first ticks after READY are start-up, not steady state
        ready, start = True, time.monotonic()
        await asyncio.sleep(minutes * 60)
        if verbose:
            for e in events:
                if e.kind in ("safe-stop", "link"):
                    print(f"    {e.t:10.3f} {e.kind}: {e.message}")
        link = daemon.parts.link  # type: ignore[union-attr]
        counters = dict(link.counters())
        radio_counters = dict(link.mcu.radio.counters)
        elapsed = time.monotonic() - start
        daemon.request_stop("bench over")
        await asyncio.wait_for(task, 30)
    return {
        "minutes": elapsed / 60,
        "safe_stops": sum(e.kind == "safe-stop" for e in events),
        "gaps": radio_counters["gaps"],
        "silences": counters.get("silences", 0),
        "reconnects": counters.get("reconnects", 0),
        "unacked": counters.get("safe_stops_unacked", 0),
    }


def line(name: str, r: dict[str, float]) -> str:
    per10 = r["safe_stops"] / r["minutes"] * 10
    return (f"  {name:<8}: {r['safe_stops']:4.0f} safe stops in {r['minutes']:.1f} min = {per10:6.1f} per 10 min;  "
            f"radio gaps {r['gaps']:.0f}, link silences {r['silences']:.0f}, reconnects {r['reconnects']:.0f}, "
            f"unacknowledged safe stops {r['unacked']:.0f}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="length of the SPP run (default 10)")
    parser.add_argument("--baseline-minutes", type=float, default=None,
                        help="length of the direct-wire baseline (default: --minutes; 0: skip)")
    parser.add_argument("--stale-periods", type=float, default=3.0, help="both staleness limits, in periods (default 3)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--verbose", action="store_true", help="print each safe stop and link change")
    args = parser.parse_args()
    if args.minutes <= 0 or args.stale_periods <= 0:
        parser.error("--minutes and --stale-periods must be positive")
    baseline = args.minutes if args.baseline_minutes is None else args.baseline_minutes
    print(f"command: {sys.executable} bench/bench_link_spp.py --minutes {args.minutes:g} "
          f"--baseline-minutes {baseline:g} --stale-periods {args.stale_periods:g} --seed {args.seed}")
    spp = asyncio.run(one_run("spp", args.minutes, args.stale_periods, args.seed, args.verbose))
    print(f"spurious safe stops, staleness limits {args.stale_periods:g} periods:")
    print(line("spp", spp))
    if baseline > 0:
        direct = asyncio.run(one_run("direct", baseline, args.stale_periods, args.seed, args.verbose))
        print(line("direct", direct))
    return 0


if __name__ == "__main__":
    sys.exit(main())
