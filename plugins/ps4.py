"""Teleop source ``ps4``: a DualShock 4 (or any evdev gamepad) through python-evdev.

Defaults, PS4 layout: hold **L1** (the dead-man) and drive with the **left stick** or the
**D-pad** (up forward, left/right steer); **cross** arm middle, **triangle** back, **square**
recover-left, **circle** recover-right, **R1** deliver; the **PS** button latches the e-stop;
**Share** marks the start of a span in the run's log (label ``start``), **Options** its end
(``end``), the record ``trackctl mark`` writes. Arm buttons latch: the arm keeps the last
primitive pressed until another is.

The mapping (:class:`PadState`) is sans-IO: a state machine over evdev ``(type, code, value)``
events with explicit times, so tests replay recorded sequences without a device. The pad is
"released" — ``poll()`` returns None and the daemon's arbiter stops teleop driving — when it is
unplugged, or silent for ``silence_s``. evdev only reports changes, so a pad held perfectly still
goes quiet; its motion-sensor node never does (accelerometer noise), so it is watched as the
heartbeat (``motion_liveness``). Unplugging and replugging: the reader reopens the pad by itself.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from trackd import hookimpl
from trackd.config.paths import path_setting
from trackd.config.settings import setting
from trackd.errors import InputError, TrackdError
from trackd.interfaces import PluginContext, TeleopCommand
from trackd.logsetup import get_logger
from trackd.model.actions import IDLE_ID, PrimitiveTable, action_id
from trackd_plugins.estop_relay import EstopRelay, MarkRelay, label_problem

# Linux input ABI (linux/input-event-codes.h): stable numbers, so replaying needs no evdev.
EV_SYN, EV_KEY, EV_ABS = 0, 1, 3
SYN_REPORT, SYN_DROPPED = 0, 3
CODES = {
    "ABS_X": 0, "ABS_Y": 1, "ABS_Z": 2, "ABS_RX": 3, "ABS_RY": 4, "ABS_RZ": 5, "ABS_HAT0X": 16, "ABS_HAT0Y": 17,
    "BTN_SOUTH": 304, "BTN_EAST": 305, "BTN_NORTH": 307, "BTN_WEST": 308, "BTN_TL": 310, "BTN_TR": 311,
    "BTN_TL2": 312, "BTN_TR2": 313, "BTN_SELECT": 314, "BTN_START": 315, "BTN_MODE": 316,
    "BTN_THUMBL": 317, "BTN_THUMBR": 318,
}
#: The names printed on a DualShock 4, as the kernel's hid-playstation driver reports them.
PS4_NAMES = {
    "cross": "BTN_SOUTH", "circle": "BTN_EAST", "triangle": "BTN_NORTH", "square": "BTN_WEST",
    "L1": "BTN_TL", "R1": "BTN_TR", "L2": "BTN_TL2", "R2": "BTN_TR2", "share": "BTN_SELECT",
    "options": "BTN_START", "ps": "BTN_MODE", "L3": "BTN_THUMBL", "R3": "BTN_THUMBR",
    "left-x": "ABS_X", "left-y": "ABS_Y", "right-x": "ABS_RX", "right-y": "ABS_RY",
}
#: Stick range when the device does not say (hid-playstation: 0..255, centre 128).
DEFAULT_AXIS_RANGE = (0, 255)
#: How long an e-stop press keeps being reported (several policy ticks; the daemon latches it).
ESTOP_REPORT_S = 0.5


@dataclass
class Ps4Options:
    #: /dev/input/eventN or a /dev/input/by-id/... link; "" finds the pad by ``name``.
    device: str = path_setting("", kind="device")
    #: A substring of the pad's evdev name.
    name: str = "Wireless Controller"
    #: No event (pad or its motion sensors) for this long: teleop released.
    silence_s: float = setting(0.5, gt=0, le=10)
    motion_liveness: bool = True
    move_axis: str = "left-y"
    steer_axis: str = "left-x"
    #: Sticks report up as negative; forward is +1.
    invert_move: bool = True
    invert_steer: bool = False
    dpad: bool = True
    #: How far (fraction of full deflection) a stick must go to count as -1/+1.
    threshold: float = setting(0.5, gt=0, lt=1)
    deadman: str = "L1"
    estop: list[str] = setting(["ps"])
    #: Button → arm primitive name.
    arm: dict[str, Any] = setting(
        {"cross": "middle", "triangle": "back", "square": "recover-left", "circle": "recover-right", "R1": "deliver"}
    )
    #: True: the arm keeps the last pressed primitive; False: only while its button is held.
    arm_latch: bool = True
    #: Button → label of the mark a press puts in the run's log (``trackd learn edit @start:@end``).
    marks: dict[str, Any] = setting({"share": "start", "options": "end"})
    #: Seconds between attempts to find the pad while it is absent.
    reconnect_s: float = setting(1.0, gt=0, le=60)


def resolve_code(name: str, where: str) -> int:
    """A PS4 name (``cross``), a kernel name (``BTN_SOUTH``) or a number → the event code."""
    kernel = PS4_NAMES.get(name, name)
    if kernel in CODES:
        return CODES[kernel]
    if kernel.isdigit():
        return int(kernel)
    try:
        from evdev import ecodes

        value = ecodes.ecodes[kernel]
        return int(value)
    except (ImportError, KeyError):
        known = ", ".join(sorted(PS4_NAMES) + sorted(CODES))
        raise InputError(f"teleop.options.{where}: unknown button or axis {name!r}; known: {known}") from None


@dataclass(frozen=True)
class PadMapping:
    """The options with names resolved to event codes and primitive indices."""

    move_axis: int
    steer_axis: int
    invert_move: bool
    invert_steer: bool
    dpad: bool
    threshold: float
    deadman: int
    estop: frozenset[int]
    arm: Mapping[int, int]
    arm_latch: bool
    silence_s: float
    marks: Mapping[int, str] = field(default_factory=dict)

    @classmethod
    def from_options(cls, options: Ps4Options, primitives: PrimitiveTable) -> PadMapping:
        arm: dict[int, int] = {}
        for button, primitive in options.arm.items():
            if not isinstance(primitive, str):
                raise InputError(f"teleop.options.arm.{button}: expected a primitive name, got {primitive!r}")
            arm[resolve_code(button, f"arm.{button}")] = primitives.index(primitive)
        marks: dict[int, str] = {}
        for button, label in options.marks.items():
            if problem := label_problem(label):
                raise InputError(f"teleop.options.marks.{button}: {problem}")
            marks[resolve_code(button, f"marks.{button}")] = label
        return cls(
            move_axis=resolve_code(options.move_axis, "move_axis"),
            steer_axis=resolve_code(options.steer_axis, "steer_axis"),
            invert_move=options.invert_move,
            invert_steer=options.invert_steer,
            dpad=options.dpad,
            threshold=options.threshold,
            deadman=resolve_code(options.deadman, "deadman"),
            estop=frozenset(resolve_code(b, "estop") for b in options.estop),
            arm=arm,
            arm_latch=options.arm_latch,
            silence_s=options.silence_s,
            marks=marks,
        )


@dataclass
class PadState:
    """The sans-IO mapping: evdev events in, :class:`TeleopCommand` out.

    Events are applied a frame at a time (at SYN_REPORT), as the kernel means them. A
    SYN_DROPPED (the reader fell behind) makes the state unknown: released until the frame ends
    and the reader has read the device's state back into :meth:`sync`.
    """

    mapping: PadMapping
    axis_ranges: dict[int, tuple[int, int]] = field(default_factory=dict)
    connected: bool = False
    last_event: float = float("-inf")
    keys: set[int] = field(default_factory=set)
    axes: dict[int, int] = field(default_factory=dict)
    arm_index: int = 0
    in_sync: bool = True
    #: Set at the SYN_REPORT after a SYN_DROPPED: the reader should :meth:`sync` now.
    needs_sync: bool = False
    _pending: list[tuple[int, int, int]] = field(default_factory=list)
    #: An e-stop press is reported until this time, so a tap shorter than a tick still counts
    #: and an extra poll (a status query) cannot swallow it.
    _estop_until: float = float("-inf")
    #: Called the moment an e-stop button's press is read, before its frame ends (even in a
    #: frame the kernel reports damaged): the daemon's e-stop, not waiting for a tick.
    on_estop: Callable[[], None] | None = field(default=None, repr=False)
    #: Called with the label when a mark button is pressed (at its frame's end).
    on_mark: Callable[[str], None] | None = field(default=None, repr=False)

    # -- inputs ----------------------------------------------------------------------------

    def connect(self, now: float, axis_ranges: Mapping[int, tuple[int, int]] | None = None) -> None:
        self.connected = True
        self.last_event = now
        self.axis_ranges = dict(axis_ranges or {})
        self.keys.clear()
        self.axes.clear()
        self._pending.clear()
        self.arm_index = 0  # a new session: nothing carried over from before the unplug
        self.in_sync = True

    def disconnect(self) -> None:
        self.connected = False
        self.keys.clear()  # a replugged pad starts from nothing held
        self.axes.clear()
        self._pending.clear()

    def alive(self, now: float) -> None:
        """A heartbeat (an event on the pad's motion-sensor node)."""
        self.last_event = max(self.last_event, now)

    def feed(self, now: float, type_: int, code: int, value: int) -> None:
        self.alive(now)
        if type_ == EV_SYN:
            if code == SYN_REPORT:
                if self.in_sync:
                    for kind, c, v in self._pending:
                        self._apply(kind, c, v)
                else:  # the end of the damaged frame: now the device's state is worth reading
                    self.needs_sync = True
            elif code == SYN_DROPPED:
                self.in_sync = False
                self.needs_sync = False
            self._pending.clear()
        elif type_ in (EV_KEY, EV_ABS):
            self._pending.append((type_, code, value))
            if type_ == EV_KEY and value == 1 and code in self.mapping.estop and self.on_estop is not None:
                self.on_estop()

    def sync(self, now: float, keys: Iterable[int], axes: Mapping[int, int]) -> None:
        """The device's whole state, read after connecting or a SYN_DROPPED."""
        self.alive(now)
        held_before = set(self.keys)
        keys = set(keys)
        if keys & (self.mapping.estop - held_before) and self.on_estop is not None:
            self.on_estop()  # pressed while the events were lost
        self.keys = set()
        self.axes = {}
        for code in keys:
            self._apply(EV_KEY, code, 1, pressed=code not in held_before)
        for code, value in axes.items():
            self._apply(EV_ABS, code, value)
        self._pending.clear()
        self.in_sync = True
        self.needs_sync = False

    def _apply(self, type_: int, code: int, value: int, pressed: bool | None = None) -> None:
        if type_ == EV_ABS:
            self.axes[code] = value
            return
        if value:  # 1 press, 2 autorepeat
            if code not in self.keys and code in self.mapping.estop:
                self._estop_until = self.last_event + ESTOP_REPORT_S
            if (code not in self.keys if pressed is None else pressed) and code in self.mapping.marks and self.on_mark:
                self.on_mark(self.mapping.marks[code])
            self.keys.add(code)
            if code in self.mapping.arm and self.mapping.arm_latch:
                self.arm_index = self.mapping.arm[code]
        else:
            self.keys.discard(code)

    # -- output ----------------------------------------------------------------------------

    def _ternary(self, code: int, invert: bool) -> int:
        if code not in self.axes:
            return 0
        low, high = self.axis_ranges.get(code, DEFAULT_AXIS_RANGE)
        half = (high - low) / 2 or 1.0
        x = (self.axes[code] - (low + high) / 2) / half
        x = -x if invert else x
        return 1 if x >= self.mapping.threshold else -1 if x <= -self.mapping.threshold else 0

    def _hat(self, code: int, invert: bool) -> int:
        value = max(-1, min(1, self.axes.get(code, 0)))
        return -value if invert else value

    def action(self) -> int:
        m = self.mapping
        move = self._ternary(m.move_axis, m.invert_move)
        steer = self._ternary(m.steer_axis, m.invert_steer)
        if m.dpad:
            move = move or self._hat(CODES["ABS_HAT0Y"], True)
            steer = steer or self._hat(CODES["ABS_HAT0X"], False)
        arm = self.arm_index
        if not m.arm_latch:
            arm = next((index for code, index in m.arm.items() if code in self.keys), 0)
        return action_id(arm, steer, move)

    def command(self, now: float) -> TeleopCommand | None:
        """What the pad says now; None when it is absent, silent or out of sync."""
        estop = now <= self._estop_until or bool(self.keys & self.mapping.estop)
        released = not self.connected or not self.in_sync or now - self.last_event > self.mapping.silence_s
        if released:
            # An e-stop pressed just before the pad went away is still an e-stop.
            return TeleopCommand(IDLE_ID, deadman=False, estop=True) if estop else None
        return TeleopCommand(self.action(), deadman=self.mapping.deadman in self.keys, estop=estop)


# ---------------------------------------------------------------------------------------------
# The device side (python-evdev)


def _is_pad(device: Any, options: Ps4Options) -> bool:
    name = device.name or ""
    return options.name in name and "Motion Sensors" not in name and "Touchpad" not in name


def find_devices(options: Ps4Options) -> tuple[Any, Any | None]:
    """(pad, its motion-sensor node or None); raises OSError when the pad is absent."""
    import evdev

    if options.device:
        pad = evdev.InputDevice(options.device)
        others = [evdev.InputDevice(p) for p in evdev.list_devices() if p != pad.path] if options.motion_liveness else []
    else:
        devices = [evdev.InputDevice(p) for p in sorted(evdev.list_devices())]
        pads = [d for d in devices if _is_pad(d, options)]
        if not pads:
            for d in devices:
                d.close()
            raise FileNotFoundError(f"no input device named like {options.name!r}")
        pad = pads[0]
        others = [d for d in devices if d is not pad]
    motion = None
    for d in others:
        same_pad = (d.uniq or "") == (pad.uniq or "") and (d.phys or "").split("/")[0] == (pad.phys or "").split("/")[0]
        if motion is None and "Motion Sensors" in (d.name or "") and same_pad:
            motion = d
        else:
            d.close()
    return pad, motion


class Ps4Teleop:
    """The ``ps4`` teleop source: ``run`` keeps the pad open (reopening it after an unplug)."""

    def __init__(self, options: Ps4Options, mapping: PadMapping, clock: Callable[[], float] = time.monotonic,
                 estop: Callable[[str], None] | None = None, emit: Callable[[Any], None] | None = None) -> None:
        self.options = options
        self.state = PadState(mapping)
        self.clock = clock  # must be the clock the daemon's ``now`` comes from
        self.device_path = ""
        self.reconnects = 0
        self._relay = None if estop is None else EstopRelay(estop, "ps4 e-stop button", "ps4")
        if self._relay is not None:
            self.state.on_estop = self._relay
        self._marks = None if emit is None else MarkRelay(emit, clock, "ps4")
        self.state.on_mark = self._marks

    @property
    def estop_errors(self) -> int:
        return 0 if self._relay is None else self._relay.errors

    def poll(self, now: float) -> TeleopCommand | None:
        return self.state.command(now)

    def status(self) -> dict[str, Any]:
        return {
            "source": "ps4",
            "device": self.device_path,
            "connected": self.state.connected,
            "deadman": self.state.mapping.deadman in self.state.keys,
            "reconnects": self.reconnects,
            "estop_errors": self.estop_errors,
            "marks": 0 if self._marks is None else self._marks.marks,
            "mark_errors": 0 if self._marks is None else self._marks.errors,
        }

    async def run(self) -> None:
        log = get_logger("trackd.teleop.ps4")
        announced = False
        while True:
            try:
                pad, motion = find_devices(self.options)
            except OSError as exc:
                if not announced:
                    hint = " (add the daemon's user to group input)" if isinstance(exc, PermissionError) else ""
                    log.warning("ps4 pad absent", reason=str(exc) + hint)
                    announced = True
                await asyncio.sleep(self.options.reconnect_s)
                continue
            announced = False
            self.reconnects += 1
            self.device_path = pad.path
            log.info("ps4 pad connected", device=pad.path, name=pad.name, motion=motion.path if motion else None)
            try:
                await self._serve(pad, motion)
            except OSError as exc:  # ENODEV: unplugged
                log.warning("ps4 pad lost", device=pad.path, reason=exc.strerror or str(exc))
            finally:
                self.state.disconnect()
                for device in (pad, motion):
                    if device is not None:
                        device.close()

    def _read_state(self, pad: Any) -> None:
        from evdev import ecodes

        axes = {code: pad.absinfo(code).value for code, _ in pad.capabilities().get(ecodes.EV_ABS, [])}
        self.state.sync(self.clock(), pad.active_keys(), axes)

    async def _serve(self, pad: Any, motion: Any | None) -> None:
        from evdev import ecodes

        ranges = {code: (info.min, info.max) for code, info in pad.capabilities().get(ecodes.EV_ABS, [])}
        self.state.connect(self.clock(), ranges)
        self._read_state(pad)
        heartbeat = asyncio.ensure_future(self._heartbeat(motion)) if motion is not None else None
        try:
            async for event in pad.async_read_loop():
                self.state.feed(self.clock(), event.type, event.code, event.value)
                if self.state.needs_sync:
                    self._read_state(pad)
        finally:
            if heartbeat is not None:
                heartbeat.cancel()

    async def _heartbeat(self, motion: Any) -> None:
        try:
            async for _ in motion.async_read_loop():
                self.state.alive(self.clock())
        except OSError:
            pass  # the pad's own reader sees the unplug


def make_ps4(options: Ps4Options | None, context: PluginContext) -> Ps4Teleop:
    options = options or Ps4Options()
    mapping = PadMapping.from_options(options, context.primitives)
    try:
        import evdev  # noqa: F401
    except ImportError:
        raise TrackdError("the ps4 teleop needs python-evdev: pip install 'trackd[ps4]'") from None
    return Ps4Teleop(options, mapping, clock=context.clock, estop=context.estop, emit=context.emit)


@hookimpl
def trackd_register_teleops(register: Callable[..., None]) -> None:
    register("ps4", make_ps4, options=Ps4Options, description="a PS4 pad through evdev: L1 dead-man, left stick drives, Share/Options mark a span")
