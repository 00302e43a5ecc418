"""A simulated MCU serving docs/protocol.md on a pseudo-terminal.

The daemon opens the pty's slave side exactly like /dev/rfcomm0, so its real serial path runs.
Because a pty's name changes when it is re-created, the MCU keeps a symlink (``link_path``)
pointing at the current one: a disconnect removes the link and closes the pty (the host's
reads fail, as when the Bluetooth link drops), the return creates a new pty and the link again.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import time
import tty
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from trackd.errors import InputError
from trackd.sim.mcu.faults import FaultInjector, FaultSettings
from trackd.sim.mcu.firmware import FirmwareModel
from trackd.sim.mcu.radio import Radio, RadioSettings

if TYPE_CHECKING:
    from trackd.sim.mcu.world import WorldPort

#: How many steps late a tick may come before a Heartbeat is more than 200 ms after the last.
HEARTBEAT_MARGIN_STEPS = 4


class SimulatedMcu:
    def __init__(
        self,
        world: WorldPort,
        *,
        link_path: str | None = None,
        faults: FaultSettings | None = None,
        radio: RadioSettings | None = None,
        step_s: float = 0.005,
        clock: Callable[[], float] = time.monotonic,
        **firmware: Any,
    ) -> None:
        self.world = world
        self.link_path = link_path
        self.step_s = step_s
        self._clock = clock
        self._boot = clock()
        # Stepped every step_s on the wall clock, a tick can come a few steps late: the next
        # Heartbeat is due that much early, so that none is ever more than 200 ms after the last.
        firmware.setdefault("heartbeat_margin_s", HEARTBEAT_MARGIN_STEPS * step_s)
        self.firmware = FirmwareModel(world, now=0.0, **firmware)
        self.faults = FaultInjector(faults, now=0.0)
        #: Between the pty and the firmware: a wire, or an SPP link's latency and gaps.
        self.radio = Radio(radio, now=0.0)
        self._master: int | None = None
        self._slave: int | None = None
        self._slave_name = ""
        self._stalled_until = 0.0
        self._down_until = 0.0
        self._loop: asyncio.AbstractEventLoop | None = None
        #: Served and then stopped on purpose (shutdown), as opposed to a simulated disconnect.
        self.shut_down = False
        self.counters = {"rx_bytes": 0, "tx_bytes": 0, "tx_overflow": 0, "connects": 0}

    @property
    def now(self) -> float:
        """MCU time: seconds since this MCU "booted"."""
        return self._clock() - self._boot

    @property
    def path(self) -> str:
        """What the host opens: the symlink when there is one, else the pty itself."""
        return self.link_path or self._slave_name

    @property
    def connected(self) -> bool:
        return self._master is not None

    def open(self) -> str:
        """Create the pty (and the symlink); returns :attr:`path`. Idempotent."""
        if self._master is None:
            if self.link_path and os.path.lexists(self.link_path) and not os.path.islink(self.link_path):
                # Never replace a real file: the link path is only ever our own symlink.
                raise InputError(f"{self.link_path}: exists and is not a symlink; choose another link path")
            master, slave = os.openpty()
            tty.setraw(slave)  # no echo, no line discipline: 0x00 and 0x0A are data here
            os.set_blocking(master, False)
            self._master, self._slave = master, slave
            self._slave_name = os.ttyname(slave)
            if self.link_path:
                tmp = f"{self.link_path}.{os.getpid()}.tmp"
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(tmp)
                os.symlink(self._slave_name, tmp)
                os.replace(tmp, self.link_path)
            self.counters["connects"] += 1
            if self._loop is not None:
                self._loop.add_reader(master, self._on_readable)
        return self.path

    def disconnect(self, down_s: float) -> None:
        """The device vanishes now and comes back (a new pty) after ``down_s``."""
        self._close_pty()
        self.radio.clear()
        self._down_until = self.now + down_s

    def stall(self, seconds: float) -> None:
        """The MCU stops answering (reads nothing, sends nothing) for ``seconds``."""
        self._stalled_until = self.now + seconds

    async def serve(self) -> None:
        """Serve until cancelled."""
        self._loop = asyncio.get_running_loop()
        if self._master is None and self._down_until <= self.now:
            self.open()
        elif self._master is not None:
            self._loop.add_reader(self._master, self._on_readable)
        try:
            # Until cancelled, or closed: a closed MCU never opens its pty again (its link's
            # folder may already be gone, as after a start that failed).
            while not self.shut_down:
                await asyncio.sleep(self.step_s)
                self._tick(self.now)
        finally:
            self.shut_down = True
            self._close_pty()
            self._loop = None

    def close(self) -> None:
        self.shut_down = True
        self._close_pty()

    # -- internals -------------------------------------------------------------------------------

    def _tick(self, now: float) -> None:
        if self.shut_down:
            return
        if self._master is None:
            if now >= self._down_until:
                self.open()
            return
        if self.faults.disconnect_due(now):
            self.disconnect(self.faults.settings.disconnect_s)
            return
        if self.faults.stall_due(now):
            self.stall(self.faults.settings.stall_s)
        if not self.radio.direct:
            arrived = self.radio.due("to_mcu", now)
            if arrived:
                self._deliver(arrived, now)
        if now >= self._stalled_until:
            self._write(self.firmware.step(now))
            garbage = self.faults.garbage(now)
            if garbage:
                self._write_bytes(garbage)
        if not self.radio.direct:
            self._pty_write(self.radio.due("to_host", now))

    def _on_readable(self) -> None:
        if self._master is None:
            return
        try:
            data = os.read(self._master, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return
        self.counters["rx_bytes"] += len(data)
        now = self.now
        if self.radio.direct:
            self._deliver(data, now)
        else:
            self.radio.send("to_mcu", data, now)

    def _deliver(self, data: bytes, now: float) -> None:
        """Bytes reach the MCU's UART."""
        if now < self._stalled_until:
            self.firmware.rx_overflows += 1  # a hung MCU's UART overflows: these bytes are lost
            return
        self._write(self.firmware.receive(self.faults.incoming(data), now))
        # The rest of the firmware's main-loop pass, at once: what the frames made due (the
        # Heartbeat of a session just opened) goes out with their answers, not a step later.
        self._write(self.firmware.step(now))

    def _write(self, frames: list[bytes]) -> None:
        for frame in frames:
            self._write_bytes(self.faults.outgoing(frame))

    def _write_bytes(self, data: bytes) -> None:
        if data and not self.radio.direct:
            self.radio.send("to_host", data, self.now)
        else:
            self._pty_write(data)

    def _pty_write(self, data: bytes) -> None:
        if not data or self._master is None:
            return
        try:
            written = os.write(self._master, data)
        except (BlockingIOError, InterruptedError):
            written = 0
        except OSError:
            return
        self.counters["tx_bytes"] += written
        if written < len(data):
            # Nobody is reading (no host attached): like a UART, the rest is simply lost.
            self.counters["tx_overflow"] += 1

    def _close_pty(self) -> None:
        if self._master is None:
            return
        if self._loop is not None:
            self._loop.remove_reader(self._master)
        if self.link_path:
            with contextlib.suppress(FileNotFoundError):
                if os.path.islink(self.link_path) and os.readlink(self.link_path) == self._slave_name:
                    os.unlink(self.link_path)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)  # type: ignore[arg-type]
        self._master = self._slave = None
