"""The daemon on the firmware's clock: an asyncio loop whose time is the rig's cycle count.

:class:`RigClockLoop` is an ordinary selector loop (the daemon's tasks, timers, futures and
sockets work as in ``trackd run``) with two differences:

- ``time()`` is the emulated ATmega's time (:attr:`FirmwareRig.time_s`, its cycle count over
  16 MHz), so every ``asyncio.sleep``, ``wait_for`` timeout and rate keeper of the daemon counts
  the firmware's seconds;
- waiting is emulating: where the loop would block until its next timer, the selector first
  polls its file descriptors (no wait), then steps the rig and the world up to that timer (in
  steps of at most ``step_max_us``), and returns early as soon as bytes reach the host.

Between the daemon's serial link and the firmware's UART sits :class:`RadioBridge`: the link's
writes go into a :class:`~trackd.sim.mcu.radio.Radio` (a wire, or the Bluetooth SPP model with
its latency and gaps) and enter the USART at the cycle the radio delivers them; what the USART
sends goes back through the radio to the link's protocol. The rig is always stepped to exactly
the next delivery, so no byte waits for a step boundary on its way in.

The daemon's callbacks take no emulated time (as in lockstep), with one exception: policy
inference, which :class:`ChargedPolicyWorker` runs inline and charges its measured wall time, so
a slow policy is as late in emulated time as it would be on the robot. docs/firmware.md, "The
time base", says what each part's clock is and why running faster than real time hides no
timing fault.
"""

from __future__ import annotations

import asyncio
import math
import selectors
import time
from collections.abc import Callable
from typing import Any

from trackd.runtime.policy_worker import resolve_future
from trackd.sim.mcu.radio import Radio
from trackd.sim.mcu.rig_world import FirmwareRig

#: The longest step of emulated time between two exchanges with the world: the world's own
#: physics sub-step is 1/60 s, the MPU-6050 is sampled every 10 ms, the sonar's trigger ends a
#: step wherever it falls, and bytes in either direction are stepped to exactly.
STEP_MAX_US = 2000


class RadioTransport(asyncio.Transport):
    """The serial link's transport: writes go into the radio, reads come out of it."""

    def __init__(self, bridge: RadioBridge, protocol: asyncio.Protocol) -> None:
        super().__init__()
        self.bridge = bridge
        self.protocol = protocol
        self._closing = False

    def write(self, data: bytes | bytearray | memoryview) -> None:
        if not self._closing:
            self.bridge.host_write(bytes(data))

    def is_closing(self) -> bool:
        return self._closing

    def close(self) -> None:
        if not self._closing:
            self._closing = True
            if self.bridge.transport is self:
                self.bridge.transport = None
            asyncio.get_event_loop().call_soon(self.protocol.connection_lost, None)

    def abort(self) -> None:
        self.close()

    def get_protocol(self) -> asyncio.BaseProtocol:
        return self.protocol


class RadioBridge:
    """The firmware's UART and the host's serial link, joined by a radio, on the rig's clock."""

    def __init__(self, rig: FirmwareRig, radio: Radio, *, step_max_us: int = STEP_MAX_US) -> None:
        self.rig = rig
        self.radio = radio
        self.step_max_us = step_max_us
        self.transport: RadioTransport | None = None
        #: Times the host opened the link (the first open and every reopen).
        self.opens = 0
        #: Bytes the host wrote, and bytes that reached it.
        self.to_mcu_bytes = 0
        self.to_host_bytes = 0
        #: Wall seconds spent stepping the rig and the world (the rest of a run is the daemon's).
        self.advance_wall_s = 0.0
        #: While set (emulated time), the radio loses every byte both ways: a dead link.
        self.dead_from: float | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wire = bytearray()  # a direct radio (a wire): the host's bytes enter at the next step
        #: Called after each step; returning True ends the wait (the course's end, say).
        self.after_step: Callable[[], bool] = lambda: False

    @property
    def time_s(self) -> float:
        return self.rig.time_s

    def connect(self, loop: asyncio.AbstractEventLoop, protocol_factory: Callable[[], asyncio.Protocol]) -> RadioTransport:
        if self.transport is not None:
            self.transport.close()
        self._loop = loop
        protocol = protocol_factory()
        self.transport = RadioTransport(self, protocol)
        self.opens += 1
        protocol.connection_made(self.transport)
        return self.transport

    def host_write(self, data: bytes) -> None:
        self.to_mcu_bytes += len(data)
        if self._dead(self.time_s):
            return
        if self.radio.direct:
            self._wire += data
        else:
            self.radio.send("to_mcu", data, self.time_s)

    def _dead(self, now: float) -> bool:
        return self.dead_from is not None and now >= self.dead_from

    def advance(self, timeout: float | None) -> None:
        """Step the rig for ``timeout`` emulated seconds (one longest step for None), or until
        bytes reach the host or :attr:`after_step` says stop."""
        wall = time.perf_counter()
        try:
            self._advance(timeout)
        finally:
            self.advance_wall_s += time.perf_counter() - wall

    def _advance(self, timeout: float | None) -> None:
        rig, radio = self.rig, self.radio
        until = rig.time_s + (self.step_max_us / 1e6 if timeout is None else timeout)
        while rig.time_s < until - 1e-9:
            now = rig.time_s
            nxt = min(until, now + self.step_max_us / 1e6, radio.next_due("to_mcu"), radio.next_due("to_host"))
            step_us = max(1, math.ceil((nxt - now) * 1e6 - 1e-3))
            uart = radio.due("to_mcu", now)
            if self._wire:
                uart, self._wire = bytes(self._wire), bytearray()
            if self._dead(now):
                uart = b""
            out = rig.step(uart, step_us=step_us)
            t = rig.time_s
            if self._dead(t):
                out = b""
            if radio.direct:
                arrived = out
            else:
                if out:
                    radio.send("to_host", out, t)
                arrived = radio.due("to_host", t)
            if self._dead(t):
                arrived = b""
            stop = self.after_step()
            if arrived and self.transport is not None and self._loop is not None:
                self.to_host_bytes += len(arrived)
                self._loop.call_soon(self.transport.protocol.data_received, arrived)
                return
            if stop:
                return


class _RigSelector(selectors.DefaultSelector):
    """Polls the real file descriptors without waiting; a wait is a stretch of emulated time."""

    def __init__(self) -> None:
        super().__init__()
        self.bridge: RadioBridge | None = None

    def select(self, timeout: float | None = None) -> list[Any]:
        ready: list[Any] = super().select(0)
        if ready or (timeout is not None and timeout <= 0) or self.bridge is None:
            return ready
        self.bridge.advance(timeout)
        result: list[Any] = super().select(0)
        return result


class RigClockLoop(asyncio.SelectorEventLoop):
    """An asyncio loop on the firmware's emulated clock (module docstring)."""

    def __init__(self, bridge: RadioBridge) -> None:
        selector = _RigSelector()
        super().__init__(selector)
        selector.bridge = bridge
        self.bridge = bridge
        self._clock_resolution = 1e-7  # a cycle is 62.5 ns; timers are stepped to the microsecond

    def time(self) -> float:
        return self.bridge.time_s


class ChargedPolicyWorker:
    """The daemon's policy worker on emulated time: each call runs inline and its result is
    ready after the wall time it took, as emulated time (``charge`` times it), so the tick waits
    for inference as long as it would on the robot. The daemon's PolicyWorker surface."""

    def __init__(self, name: str = "trackd-policy", on_start: Callable[[], Any] | None = None,
                 charge: float = 1.0) -> None:
        self.charge = charge
        self.busy_since: float | None = None
        #: Wall seconds of inference charged so far, and the calls.
        self.charged_s = 0.0
        self.calls = 0
        if on_start is not None:
            on_start()

    def submit(self, fn: Callable[..., Any], *args: Any) -> asyncio.Future[Any]:
        loop = asyncio.get_running_loop()
        future: asyncio.Future[Any] = loop.create_future()
        start = time.perf_counter()
        try:
            result, error = fn(*args), None
        except Exception as exc:  # reported through the future, as the thread does
            result, error = None, exc
        took = time.perf_counter() - start
        self.charged_s += took
        self.calls += 1
        loop.call_later(took * self.charge, resolve_future, future, result, error)
        return future

    async def call_within(self, policy: Any, observation: Any, budget_s: float) -> tuple[Any, float | None]:
        from trackd.core.tick import call_policy

        loop = asyncio.get_running_loop()
        start = loop.time()
        future = self.submit(call_policy, policy, observation, time.perf_counter)
        await asyncio.wait({future}, timeout=budget_s)
        if future.done():
            return future.result(), None
        future.add_done_callback(lambda f: f.cancelled() or f.exception())
        return None, (loop.time() - start) * 1000.0

    @property
    def busy(self) -> bool:
        return False

    def close(self) -> None:
        pass
