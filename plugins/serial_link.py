"""Transport "serial": the MCU over a serial device (HC-05 Bluetooth, /dev/rfcomm0), docs/protocol.md.

A thin asyncio shell around :class:`trackd.mcu.session.LinkSession`, which decides everything:
this module opens the port (pyserial-asyncio-fast), feeds it bytes and the clock, writes what it
returns, and reopens the port with backoff after a loss.

The port is opened exclusively (pyserial's ``exclusive``: an advisory flock on the device), so a
second process opening the same MCU fails at once with "device busy" instead of sharing, and
stealing, the MCU's bytes. A vanished device is reported once, by the link, as "device lost".
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import functools
import termios
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import serial
from serial_asyncio_fast import connection_for_serial

from trackd import hookimpl
from trackd.config.settings import setting
from trackd.interfaces import LinkState
from trackd.logsetup import get_logger
from trackd.mcu.port_holder import device_holder, holder_words, refuse_if_held
from trackd.mcu.session import LinkSession
from trackd.model.records import Event

if TYPE_CHECKING:
    from trackd.interfaces import PluginContext, SampleSink

BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)


@dataclass
class SerialOptions:
    device: str = setting("/dev/rfcomm0", doc="serial device of the MCU")
    baud: int = setting(115200, choices=BAUD_RATES)
    #: A track whose motor turns backwards for a forward command (its leads the other way round)
    #: gets its speed negated before it goes on the wire; `trackd bringup` says which
    #: (docs/robot-setup.md, "Bring-up").
    invert_left: bool = setting(False, doc="negate the left track's speed: its motor turns backwards")
    invert_right: bool = setting(False, doc="negate the right track's speed: its motor turns backwards")
    #: After this many IMU periods without a valid frame the link reports itself DOWN ("silent")
    #: and drops commands, but keeps the port and the MCU's session: the next valid frame makes
    #: it UP again. The port is reopened only after 1.25 s of silence (the MCU's session is gone
    #: by then). At the default 33 ms IMU period, 30 periods reach that limit.
    silence_periods: float = setting(3.0, gt=0, le=30)
    handshake_timeout_s: float = setting(2.0, gt=0, le=60)
    reconnect_initial_s: float = setting(0.1, gt=0, le=60)
    reconnect_max_s: float = setting(2.0, gt=0, le=600)
    #: How often timeouts and resends are checked.
    poll_s: float = setting(0.01, gt=0, le=1)

    def check(self) -> list[tuple[str, str]]:
        if self.reconnect_initial_s > self.reconnect_max_s:
            return [("reconnect_initial_s", f"must not exceed reconnect_max_s ({self.reconnect_max_s:g})")]
        if not self.device:
            return [("device", "must name a serial device, e.g. /dev/rfcomm0")]
        return []


class _Port(asyncio.Protocol):
    def __init__(self, link: SerialLink) -> None:
        self.link = link

    def data_received(self, data: bytes) -> None:
        self.link._on_data(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self.link._on_lost(exc)


class SerialLink:
    """Implements :class:`trackd.interfaces.Link` over a serial device."""

    def __init__(
        self,
        options: SerialOptions | None = None,
        *,
        emit: Callable[[Event], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.options = options or SerialOptions()
        self._emit = emit
        self._clock = clock
        self.session: LinkSession = LinkSession(
            silence_periods=self.options.silence_periods, handshake_timeout_s=self.options.handshake_timeout_s
        )
        self._sink: SampleSink | None = None
        self._transport: asyncio.BaseTransport | None = None
        self._lost: asyncio.Event | None = None
        self._acked: asyncio.Event | None = None
        self._closed = False
        #: Why the current connection's write failed; the transport then closes with no error of its own.
        self._write_failure: BaseException | None = None
        self._errors = {"open_failures": 0, "sink_errors": 0}

    # -- Link ------------------------------------------------------------------------------------

    @property
    def state(self) -> LinkState:
        return self.session.state

    def counters(self) -> Mapping[str, int]:
        return {**self.session.all_counters(), **self._errors}

    def status(self) -> dict[str, Any]:
        """For ``trackctl status``: state, reason, what the MCU said, counters."""
        return {"state": self.state.value, "reason": self.session.reason, "device": self.options.device,
                "mcu": dict(self.session.mcu), "counters": dict(self.counters())}

    def send_motors(self, v_left: float, v_right: float) -> None:
        options = self.options
        self._write(self.session.motors(-v_left if options.invert_left else v_left,
                                        -v_right if options.invert_right else v_right))

    def send_arm(self, primitive_index: int) -> None:
        self._write(self.session.arm(primitive_index))

    def stop_now(self) -> None:
        """Motors 0 and SafeStop on the wire before this returns, then held (see LinkSession)."""
        self._write(self.session.stop_now(self._clock()))
        self._report()

    def release_stop(self) -> None:
        self.session.release_stop()

    def health(self) -> list[str]:
        return self.session.health(self._clock())

    async def safe_stop(self, timeout_s: float) -> bool:
        """Motors 0, arm hold; True once the MCU acknowledged within ``timeout_s``."""
        deadline = self._clock() + timeout_s
        token, data = self.session.begin_safe_stop(self._clock())
        self._write(data)
        if self._acked is None:
            self._acked = asyncio.Event()
        while not self.session.safe_stop_acked(token):
            remaining = deadline - self._clock()
            if remaining <= 0:
                self.session.cancel_safe_stop(token)
                return False
            self._acked.clear()
            with contextlib.suppress(TimeoutError):
                # Resends happen in run(); wake on any acknowledgement, or poll when none comes.
                await asyncio.wait_for(self._acked.wait(), min(remaining, self.options.poll_s * 5))
        return True

    async def run(self, sink: SampleSink) -> None:
        loop = asyncio.get_running_loop()
        self._sink = sink
        if self._acked is None:
            self._acked = asyncio.Event()
        backoff = self.options.reconnect_initial_s
        device = self.options.device
        try:
            while not self._closed:
                self.session.connecting(f"opening {device}")
                self._report()
                try:
                    transport = await self._open(loop)
                except (serial.SerialException, OSError, ValueError) as exc:
                    self._errors["open_failures"] += 1
                    self.session.lost(_open_failure(device, exc))
                    self._report()
                    await asyncio.sleep(backoff)
                    backoff = min(backoff * 2, self.options.reconnect_max_s)
                    continue
                if await self._serve(transport):
                    backoff = self.options.reconnect_initial_s
                else:
                    backoff = min(backoff * 2, self.options.reconnect_max_s)
                await asyncio.sleep(backoff)
        finally:
            self._drop_transport()
            self.session.closed()
            self._report()

    async def close(self) -> None:
        self._closed = True
        # Best effort on the way out: the MCU's dead-man would stop the tracks anyway.
        self._write(self.session.motors(0.0, 0.0))
        self._drop_transport()
        if self._lost is not None:
            self._lost.set()

    # -- internals -------------------------------------------------------------------------------

    async def _open(self, loop: asyncio.AbstractEventLoop) -> asyncio.Transport:
        port = _device_class()(self.options.device, baudrate=self.options.baud, exclusive=True)
        transport, _ = await connection_for_serial(loop, lambda: _Port(self), port)
        port.on_write_failure = functools.partial(self._on_write_failure, loop, transport)
        return transport

    def _on_write_failure(self, loop: asyncio.AbstractEventLoop, transport: asyncio.Transport, exc: BaseException) -> None:
        if self._write_failure is None:
            self._write_failure = exc
        # Not from inside the transport's own write: it finishes that write first.
        loop.call_soon(_abort_unless_closing, transport)

    async def _serve(self, transport: asyncio.BaseTransport) -> bool:
        """One connection, until it is lost or the session gives up. True if it came up."""
        self._transport = transport
        self._write_failure = None
        self._lost = asyncio.Event()
        serial_port = getattr(transport, "serial", None)
        with contextlib.suppress(Exception):
            serial_port.reset_input_buffer()  # type: ignore[union-attr]  # stale bytes of an old session
        handshakes = self.session.counters["handshakes"]
        self._write(self.session.connected(self._clock()))
        self._report()
        try:
            while self.session.port_open:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._lost.wait(), self.options.poll_s)
                if self._lost.is_set():
                    break
                self._write(self.session.poll(self._clock()))
                self._report()
        finally:
            self._drop_transport()
        return self.session.counters["handshakes"] > handshakes

    def _on_data(self, data: bytes) -> None:
        now = self._clock()
        samples = self.session.receive(data, now)
        # What the frames made due at once (a held stop re-asserted after a new handshake).
        self._write(self.session.poll(now))
        sink = self._sink
        if sink is not None:
            for sample in samples:
                try:
                    if sample.TYPE == "imu":
                        sink.on_imu(sample)  # type: ignore[arg-type]
                    else:
                        sink.on_sonar(sample)  # type: ignore[arg-type]
                except Exception:  # a sink's bug must not take the link down with it
                    self._errors["sink_errors"] += 1
                    if self._errors["sink_errors"] % 1000 == 1:  # at 50 samples/s, don't flood the log
                        _log().exception("link sink failed", sample=sample.TYPE, errors=self._errors["sink_errors"])
        if self._acked is not None and self.session.counters["safe_stops_acked"]:
            self._acked.set()
        self._report()

    def _on_lost(self, exc: Exception | None) -> None:
        if self._lost is not None:
            self._lost.set()
        exc = exc or self._write_failure
        if self._transport is not None and not self._closed:  # None: we closed it ourselves
            self.session.lost(f"device lost: {_why(exc)}" if exc else "device closed")
            self._report()

    def _write(self, data: bytes) -> None:
        transport = self._transport
        if data and transport is not None and not transport.is_closing():
            transport.write(data)  # type: ignore[attr-defined]

    def _drop_transport(self) -> None:
        transport, self._transport = self._transport, None
        if transport is not None:
            transport.close()

    def _report(self) -> None:
        transitions, self.session.transitions = self.session.transitions, []
        faults, self.session.faults = self.session.faults, []
        events, self.session.events = self.session.events, []
        for state, reason in transitions:
            _log().info("link state", state=state.value, reason=reason)
            if self._sink is not None:
                try:
                    self._sink.on_link_state(state, reason)
                except Exception:
                    self._errors["sink_errors"] += 1
                    _log().exception("link sink failed on a state change")
        for fault in faults:
            _log().warning("mcu fault", fault=fault.name, detail=fault.detail)
            if self._emit is not None:
                self._emit(Event(fault.t, "mcu-fault", fault.name, {"code": fault.code, "detail": fault.detail}))
        for t, kind, message, data in events:
            _log().warning(kind, message=message)
            if self._emit is not None:
                self._emit(Event(t, kind, message, dict(data)))


@functools.cache
def _device_class() -> type[Any]:
    class Device(serial.Serial):  # type: ignore[misc]
        """A serial port whose failed write ends the connection through the link, quietly.

        pyserial-asyncio-fast closes the transport cleanly when a read fails (the usual sign of a
        vanished device), but hands a failed write to the event loop's exception handler, which
        logs a traceback. A write into a vanished device fails before its hang-up is read often
        enough (a tick's command is due every 50 ms), so that failure goes to the link instead:
        the bytes are dropped, as they would be anyway, and the link closes the transport.
        """

        on_write_failure: Callable[[BaseException], None] | None = None

        def write(self, data: bytes) -> int | None:
            try:
                return super().write(data)
            except serial.SerialException as exc:
                if self.on_write_failure is None:
                    raise
                self.on_write_failure(exc)
                return len(data)

        def flush(self) -> None:
            try:
                super().flush()
            except (termios.error, OSError):
                # The transport drains before it closes, also after a failed read, where the
                # drain fails too and it logs that with a traceback. Nothing is left to drain
                # into a vanished device, and the read's error is what reaches the link.
                if self.on_write_failure is None:
                    raise

    return Device


def _abort_unless_closing(transport: asyncio.Transport) -> None:
    # A transport already closing has its connection_lost on the way; a second would be one too many.
    if not transport.is_closing():
        transport.abort()


def _open_failure(device: str, exc: BaseException) -> str:
    """One line for a port that did not open: busy (held by another opener) or cannot open."""
    if getattr(exc, "errno", None) in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EBUSY):
        return (f"device busy: {device} is held by {holder_words(device_holder(device))} (exclusive lock); "
                "stop that process (another trackd, or a terminal on the port) or set [link.options] device "
                "to another port")
    return f"cannot open {device}: {_why(exc)}"


def _why(exc: BaseException | None) -> str:
    if exc is None:
        return "closed"
    text = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    return text.splitlines()[0]


def _log() -> Any:
    return get_logger("trackd.link")


def make_serial_link(options: SerialOptions | None, context: PluginContext) -> SerialLink:
    # Before the daemon binds its sockets: a port another process holds is a start-up error.
    refuse_if_held((options or SerialOptions()).device)
    return SerialLink(options, emit=context.emit)


@hookimpl
def trackd_register_transports(register: Callable[..., None]) -> None:
    register("serial", make_serial_link, options=SerialOptions,
             description="MCU over a serial device (HC-05 Bluetooth: /dev/rfcomm0), docs/protocol.md")
