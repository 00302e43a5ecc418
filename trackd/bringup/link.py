"""The bring-up's end of the MCU link: a :class:`LinkSession` over a byte pipe, pumped by hand.

The daemon's serial link is asyncio and decides nothing itself; neither does this one: the
session (trackd.mcu.session) says when to send Hello, HostHeartbeat and a held SafeStop, and
this module only moves bytes and time. A *pipe* is anything with ``now()``, ``exchange(data,
wait_s)`` and ``close()``: :class:`SerialPipe` is the robot's port on the wall clock; the tests put
the emulation rig (in emulated time) or the simulated MCU's pseudo-terminal behind the same
three methods, so every step runs the same code against each.

Every message the MCU sends is also kept, with the host time it arrived (:attr:`RobotLink.heard`):
the steps read the rates, the dead-man's FaultReport and the SafeStopAck from there.
"""

from __future__ import annotations

import errno
import os
import select
import time
from dataclasses import dataclass
from typing import Protocol

from trackd.errors import TrackdError
from trackd.mcu import wire as p
from trackd.mcu.port_holder import device_holder, holder_words
from trackd.mcu.session import LinkSession

#: How often the session's timers (Hello, HostHeartbeat, held SafeStop) are looked at.
POLL_S = 0.01
#: Commands go out at the daemon's policy rate, far inside the MCU's 300 ms dead-man.
COMMAND_PERIOD_S = 0.1
#: How long the last SafeStop on the way out waits for its acknowledgement (the daemon's default).
EXIT_STOP_TIMEOUT_S = 0.5


class BringupError(TrackdError):
    """The bring-up cannot go on (the port, the link); one line, exit status 1."""


class LinkLost(BringupError):
    """The port went away or the MCU dropped the session in the middle of a step."""


class Pipe(Protocol):
    def now(self) -> float:
        """Seconds on the pipe's clock (the wall clock, or the rig's emulated time)."""
        ...

    def exchange(self, data: bytes, wait_s: float) -> bytes:
        """Write ``data``, then wait up to ``wait_s`` for bytes from the MCU; what arrived."""
        ...

    def close(self) -> None: ...


class SerialPipe:
    """The robot's serial device (the HC-05's /dev/rfcomm0), raw, opened exclusively."""

    def __init__(self, device: str, baud: int = 115200) -> None:
        import serial  # pyserial: the robot's own install has it (the serial link's)

        self.device = device
        try:
            self.port = serial.Serial(device, baudrate=baud, timeout=0, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise BringupError(open_failure(device, exc)) from None
        self.port.reset_input_buffer()

    def now(self) -> float:
        return time.monotonic()

    def exchange(self, data: bytes, wait_s: float) -> bytes:
        fd = self.port.fileno()
        try:
            if data:
                self.port.write(data)
            readable, _, _ = select.select([fd], [], [], max(0.0, wait_s))
            if not readable:
                return b""
            chunk = os.read(fd, 4096)
        except (OSError, ValueError) as exc:
            raise LinkLost(f"{self.device}: the device went away ({_why(exc)})") from None
        except Exception as exc:  # pyserial's SerialException on a vanished port
            raise LinkLost(f"{self.device}: the device went away ({_why(exc)})") from None
        if not chunk:
            raise LinkLost(f"{self.device}: the device closed (end of file)")
        return chunk

    def close(self) -> None:
        try:
            self.port.close()
        except Exception:  # closing a port that vanished: nothing is left to close
            pass


def open_failure(device: str, exc: BaseException) -> str:
    """One line for a port that did not open, with what to do about it."""
    code = getattr(exc, "errno", None)
    if code in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EBUSY):
        return (f"device busy: {device} is held by {holder_words(device_holder(device))}; stop it first "
                "(systemctl stop trackd, or close the terminal on the port)")
    if code == errno.ENOENT or not os.path.exists(device):
        return (f"cannot open {device}: no such device; bind the HC-05 first (docs/robot-setup.md: "
                "rfcomm), or name the port with --port")
    if code == errno.EACCES:
        return f"cannot open {device}: permission denied; add yourself to its group (usually dialout) and log in again"
    return f"cannot open {device}: {_why(exc)}"


def _why(exc: BaseException) -> str:
    text = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    return text.splitlines()[0]


@dataclass(frozen=True, slots=True)
class Heard:
    """One message from the MCU and the host time it arrived."""

    t: float
    message: p.Message


class RobotLink:
    """The session, the pipe, and everything the MCU said."""

    def __init__(self, pipe: Pipe, *, silence_periods: float = 9.0) -> None:
        self.pipe = pipe
        # 9 IMU periods (300 ms, the MCU's own dead-man): an HC-05's gap of a few hundred ms is
        # not a lost session here; the MCU still stops 300 ms after the last command it heard.
        self.session = LinkSession(silence_periods=silence_periods)
        self.tap = p.MessageStream(to_mcu=False)
        self.heard: list[Heard] = []
        self.bytes_in = 0
        #: Host time of the last motor or arm command written, None before the first.
        self.last_command_t: float | None = None
        self._out = bytearray()
        #: A session was opened: from then on its loss ends the bring-up.
        self._opened = False

    def now(self) -> float:
        return self.pipe.now()

    @property
    def opened(self) -> bool:
        """A session was opened in this run."""
        return self._opened

    # -- bytes and time --------------------------------------------------------------------------

    def pump(self, seconds: float) -> None:
        """Let ``seconds`` pass on the pipe's clock, answering the session's timers meanwhile."""
        end = self.now() + seconds
        while True:
            now = self.now()
            self._out += self.session.poll(now)
            data = self.pipe.exchange(bytes(self._out), min(POLL_S, max(0.0, end - now)))
            self._out.clear()
            if data:
                self._receive(data)
            if not self.session.port_open or (self._opened and not self.session.in_session):
                raise LinkLost(f"the session with the MCU ended ({self.session.reason}); check the link and "
                               "the MCU's power, then run trackd bringup again")
            if self.now() >= end - 1e-6:  # a clock of float sums never lands on the end exactly
                return

    def flush(self) -> None:
        """What is queued goes on the wire now."""
        if self._out:
            data = self.pipe.exchange(bytes(self._out), 0.0)
            self._out.clear()
            if data:
                self._receive(data)

    def _receive(self, data: bytes) -> None:
        now = self.now()
        self.bytes_in += len(data)
        self.session.receive(data, now)
        for _, message in self.tap.feed(data):
            self.heard.append(Heard(now, message))
        self._out += self.session.poll(now)

    # -- the session -----------------------------------------------------------------------------

    def handshake(self, timeout_s: float = 2.0) -> p.HelloAck | None:
        """Hello until an accepting HelloAck; None when none came (a refusal is in :meth:`acks`)."""
        start = self.now()
        self._out += self.session.connected(start)
        while self.now() - start < timeout_s:
            try:
                self.pump(POLL_S * 5)
            except LinkLost:
                break  # a refusal closes the session's port: the HelloAck says why
            if self.session.in_session:
                break
        for heard in reversed(self.of(p.HelloAck, start)):
            ack = heard.message
            assert isinstance(ack, p.HelloAck)
            if ack.result == p.HELLO_ACCEPTED and self.session.in_session:
                self._opened = True
                return ack
        return None

    def of(self, kind: type[p.Message], since: float = 0.0) -> list[Heard]:
        return [h for h in self.heard if isinstance(h.message, kind) and h.t >= since]

    def mcu_state(self) -> int | None:
        beats = self.of(p.Heartbeat)
        return beats[-1].message.state if beats else None  # type: ignore[attr-defined]

    # -- commands --------------------------------------------------------------------------------

    def send(self, data: bytes) -> None:
        """Bytes the session made (a SafeStop), on the wire now."""
        self._out += data
        self.flush()

    def motors(self, left: float, right: float) -> None:
        """One MotorCommand (speeds in −1..1, as the daemon sends them), on the wire now."""
        self._out += self.session.motors(left, right)
        self.last_command_t = self.now()
        self.flush()

    def arm(self, primitive: int) -> None:
        self._out += self.session.arm(primitive)
        self.last_command_t = self.now()
        self.flush()

    def drive(self, left: float, right: float, seconds: float) -> None:
        """The tracks at these speeds for ``seconds``, a command every 100 ms, then stopped."""
        end = self.now() + seconds
        try:
            while self.now() < end:
                self.motors(left, right)
                self.pump(min(COMMAND_PERIOD_S, max(0.0, end - self.now())))
        finally:
            self.motors(0.0, 0.0)

    def hold_arm(self, primitive: int, seconds: float) -> None:
        """The arm primitive, repeated every 100 ms (it feeds the dead-man) for ``seconds``."""
        end = self.now() + seconds
        while self.now() < end:
            self.arm(primitive)
            self.motors(0.0, 0.0)
            self.pump(min(COMMAND_PERIOD_S, max(0.0, end - self.now())))

    def hold_stop(self) -> float:
        """MotorCommand(0, 0) and SafeStop now, held (resent) until :meth:`release_stop`; its time."""
        t = self.now()
        self._out += self.session.stop_now(t)
        self.flush()
        return t

    def release_stop(self) -> None:
        self.session.release_stop()

    def stop_on_exit(self, timeout_s: float = EXIT_STOP_TIMEOUT_S) -> str:
        """Motors 0 and SafeStop until acknowledged: every way out of the bring-up ends here.

        "acknowledged"; "unacknowledged" when no answer came in time (the MCU's dead-man stops
        it 300 ms after the last command either way); "no session" when none is open (the MCU
        is then waiting for a Hello, and by docs/protocol.md its motors are stopped).
        """
        if not self.session.in_session:
            return "no session"
        start = self.hold_stop()
        while self.now() - start < timeout_s:
            if self.of(p.SafeStopAck, start):
                return "acknowledged"
            self.pump(POLL_S)
        return "acknowledged" if self.of(p.SafeStopAck, start) else "unacknowledged"
