"""``trackd sim-mcu --firmware``: the firmware in the rig on a pty, the world stepped alongside.

The rig paces emulated time to the wall clock (``--speed real``), so a daemon on the pty sees
the firmware as it would over an HC-05; this loop only answers each step. With ``daemon`` it
also runs ``trackd run --config CONFIG`` on that pty and, when the course ends, stops the daemon
(its final SafeStop is answered by the firmware, which keeps running until the daemon is gone).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from typing import Any

from trackd.sim.mcu.rig_world import FirmwareRig

#: The rig slips (gives up) a lag beyond this, rather than racing the firmware to catch up.
SLIP_US = 5000
#: After the course's end, how long the daemon has to stop before it is killed.
DAEMON_STOP_S = 30.0


def serve_firmware(world: Any, elf: str, *, link: str, speed: str = "real", step_us: int = 1000,
                   imu_period_ms: int = 33, until_outcome: bool = False, rig: str | None = None,
                   daemon: str | None = None) -> int:
    """Serve until SIGINT/SIGTERM (or the course's end with ``until_outcome``); the exit status."""
    stop: list[int] = []

    def on_signal(signum: int, frame: Any) -> None:
        stop.append(signum)

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    bridge = FirmwareRig(world, elf, uart="pty", speed=speed, link=link, step_us=step_us,
                         imu_period_ms=imu_period_ms, rig=rig)
    print(link, flush=True)
    child = None
    if daemon:
        child = subprocess.Popen([sys.executable, "-m", "trackd", "run", "--config", daemon])
    slipped_us = 0
    warned = False
    reported = None
    stopping_since = None
    try:
        while True:
            bridge.step()
            pins = bridge.pins
            assert pins is not None
            if pins.lag_us > SLIP_US:
                slipped_us += pins.lag_us
                if not warned:
                    warned = True
                    print(f"trackd-rig: fell {pins.lag_us / 1000:.0f} ms behind the wall clock at {pins.time_s:.1f} s "
                          "emulated and slipped: this machine is too busy to run the firmware in real time",
                          file=sys.stderr, flush=True)
            outcome = getattr(world, "outcome", None)
            if outcome is not None and reported is None:
                reported = outcome
                reason = getattr(world, "outcome_reason", "")
                print(f"course {outcome} at {bridge.time_s:.1f} s emulated" + (f" ({reason})" if reason else ""),
                      flush=True)
            if child is not None:
                if child.poll() is not None:
                    break
                if (stop or reported) and stopping_since is None:
                    stopping_since = time.monotonic()
                    child.send_signal(signal.SIGINT)
                elif stopping_since is not None and time.monotonic() - stopping_since > DAEMON_STOP_S:
                    child.kill()
            elif stop or (until_outcome and reported):
                break
    finally:
        if child is not None and child.poll() is None:
            child.kill()
        if child is not None:
            child.wait()
        if bridge.pins is not None:
            p = bridge.pins
            print(f"rig: {p.time_s:.1f} s emulated, slipped {slipped_us / 1000:.0f} ms, resets {p.resets} "
                  f"(watchdog {p.wdt_resets}), uart bytes lost {p.uart_dropped}, "
                  f"stack high-water {bridge.stack_high_water()} bytes", flush=True)
        bridge.close()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    if child is not None and child.returncode not in (0, -signal.SIGINT):
        return 2  # the daemon failed: not an outcome of the course
    if until_outcome or daemon:
        return 0 if reported == "delivered" else 1
    return 0
