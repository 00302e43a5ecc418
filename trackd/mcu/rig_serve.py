"""``trackd sim-mcu --firmware``: the firmware in the rig on a pty, the world stepped alongside.

The rig paces emulated time to the wall clock (``--speed real``), so a daemon on the pty sees
the firmware as it would over an HC-05; this loop only answers each step.
"""

from __future__ import annotations

import signal
import sys
from typing import Any

from trackd.mcu.rig_world import FirmwareRig

#: A rig trailing the wall clock by more than this is reported once: the machine is too slow.
LAG_WARN_US = 50_000


def serve_firmware(world: Any, elf: str, *, link: str, speed: str = "real", step_us: int = 1000,
                   imu_period_ms: int = 33, until_outcome: bool = False, rig: str | None = None) -> int:
    """Serve until SIGINT/SIGTERM (or the course's end with ``until_outcome``); the exit status."""
    stop = []

    def on_signal(signum: int, frame: Any) -> None:
        stop.append(signum)

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    bridge = FirmwareRig(world, elf, uart="pty", speed=speed, link=link, step_us=step_us,
                         imu_period_ms=imu_period_ms, rig=rig)
    print(link, flush=True)
    warned = False
    reported = None
    try:
        while not stop:
            bridge.step()
            pins = bridge.pins
            if pins is not None and pins.lag_us > LAG_WARN_US and not warned:
                warned = True
                print(f"trackd-rig: emulated time trails the wall clock by {pins.lag_us / 1000:.0f} ms at "
                      f"{pins.time_s:.1f} s: this machine cannot run the firmware in real time", file=sys.stderr)
            outcome = getattr(world, "outcome", None)
            if outcome is not None and reported is None:
                reported = outcome
                reason = getattr(world, "outcome_reason", "")
                print(f"course {outcome} at {bridge.time_s:.1f} s emulated" + (f" ({reason})" if reason else ""),
                      flush=True)
                if until_outcome:
                    break
    finally:
        if bridge.pins is not None:
            p = bridge.pins
            print(f"rig: {p.time_s:.1f} s emulated, resets {p.resets} (watchdog {p.wdt_resets}), "
                  f"uart bytes lost {p.uart_dropped}, stack high-water {bridge.stack_high_water()} bytes", flush=True)
        bridge.close()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    if until_outcome:
        return 0 if reported == "delivered" else 1
    return 0
