"""Teleop source ``keyboard``: drive from the terminal ``trackd run`` was started in.

A terminal reports key presses, never releases, so a motion key lasts ``hold_s`` after its last
press (the terminal's auto-repeat keeps it alive while held), and there is one key per
direction, diagonals included, because auto-repeat repeats only the last key held::

    q w e     forward-left   forward   forward-right
    a   d     turn left in place        turn right in place
    z s c     back-left      back      back-right

These are key positions: ``layout = "azerty"`` puts them on a z e / q d / w s x and ``"qwertz"``
on q w e / a d / y s c; the arrow keys drive on every layout.

Enter engages teleop (the dead-man) and Enter or Escape releases it; engaged with no motion key,
the robot stands still. 0–9 pick an arm primitive by its index (0 middle, 1 back, ...). Space
latches the e-stop the moment it is read (``context.estop``), and is reported for 0.5 s as well.
End of input (the terminal closed) releases teleop.

The terminal shows the key map when the source starts and again on ``?`` or ``h``, and a line
each time teleop is engaged (the keys drive, overriding the policy) or released.

:class:`KeyState` is sans-IO: bytes and times in, :class:`TeleopCommand` out.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import sys
import termios
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from trackd import hookimpl
from trackd.config.paths import path_setting
from trackd.config.settings import setting
from trackd.interfaces import PluginContext, TeleopCommand
from trackd.logsetup import get_logger
from trackd.model.actions import IDLE_ID, action_id
from trackd_plugins.estop_relay import EstopRelay

#: (move, steer) of each key position: forward-left, forward, forward-right, turn left, turn right,
#: back-left, back, back-right.
POSITIONS = ((1, -1), (1, 0), (1, 1), (0, -1), (0, 1), (-1, -1), (-1, 0), (-1, 1))
#: The keys at those positions on each layout.
LAYOUTS = {"qwerty": "qweadzsc", "azerty": "azeqdwsx", "qwertz": "qweadysc"}
ARROW_KEYS: dict[str, tuple[int, int]] = {"up": (1, 0), "down": (-1, 0), "left": (0, -1), "right": (0, 1)}


def motion_keys(layout: str) -> dict[str, tuple[int, int]]:
    """key → (move, steer) on ``layout`` (one of :data:`LAYOUTS`), arrow keys included."""
    return {**dict(zip(LAYOUTS[layout], POSITIONS)), **ARROW_KEYS}


def key_help(layout: str) -> str:
    keys = LAYOUTS[layout]
    return f"{keys[:3]}/{keys[3]}{keys[6]}{keys[4]}/{keys[5]}{keys[6]}{keys[7]}"


ARROWS = {b"\x1b[A": "up", b"\x1b[B": "down", b"\x1b[C": "right", b"\x1b[D": "left",
          b"\x1bOA": "up", b"\x1bOB": "down", b"\x1bOC": "right", b"\x1bOD": "left"}
ESTOP_REPORT_S = 0.5
HELP_KEYS = ("?", "h")
ENGAGED = "keyboard: ENGAGED - the keys drive, overriding the policy (Enter or Escape releases)"
RELEASED = "keyboard: released - the policy drives (Enter engages, ? shows the keys)"


def key_map(layout: str, arm_names: list[str]) -> str:
    """The keys of ``layout``, as the terminal shows them."""
    k = LAYOUTS[layout]
    rows = ((f"{k[0]} {k[1]} {k[2]}", "forward-left  forward  forward-right", "Enter   engage / release"),
            (f"{k[3]}   {k[4]}", "turn left     (stop)   turn right", "Escape  release"),
            (f"{k[5]} {k[6]} {k[7]}", "back-left     back     back-right", "Space   e-stop"),
            ("arrows", "forward, back, turn left, turn right", "? or h  this map"))
    arm = ", ".join(f"{i} {name}" for i, name in enumerate(arm_names[:10]))
    return "\n".join([f"keyboard teleop ({layout}):"] + [f"  {a:8s} {b:38s} {c}" for a, b, c in rows]
                     + [f"  {'0-' + str(min(len(arm_names), 10) - 1):8s} arm: {arm}"])


@dataclass
class KeyboardOptions:
    #: How long a motion key lasts after its last press; above the terminal's auto-repeat delay.
    hold_s: float = setting(0.6, gt=0, le=5)
    #: A terminal device to read instead of standard input ("" = stdin).
    tty: str = path_setting("", kind="device")
    #: Where the driving keys are: the same positions on a qwerty, azerty or qwertz keyboard.
    layout: str = setting("qwerty", choices=tuple(LAYOUTS))


@dataclass
class KeyState:
    """The sans-IO keyboard mapping."""

    hold_s: float = 0.6
    arm_count: int = 5
    layout: str = "qwerty"
    engaged: bool = False
    closed: bool = False
    move: int = 0
    steer: int = 0
    motion_until: float = float("-inf")
    arm: int = 0
    estop_until: float = float("-inf")
    #: Called the moment Space is read (the daemon's e-stop, not waiting for a tick).
    on_estop: Callable[[], None] | None = field(default=None, repr=False)
    #: Where the lines for the operator go (the key map, engaged or released); None: nowhere.
    say: Callable[[str], None] | None = field(default=None, repr=False)
    #: What ``?`` and ``h`` show.
    help_text: str = field(default="", repr=False)
    _partial: bytes = field(default=b"", repr=False)
    _keys: dict[str, tuple[int, int]] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self._keys = motion_keys(self.layout)

    def feed(self, now: float, data: bytes) -> None:
        data = self._partial + data
        self._partial = b""
        i = 0
        while i < len(data):
            if data[i:i + 1] == b"\x1b":
                sequence = data[i:i + 3]
                if sequence in ARROWS:
                    self._key(now, ARROWS[sequence])
                    i += 3
                    continue
                if sequence in (b"\x1b[", b"\x1bO"):
                    self._partial = sequence  # the rest of an arrow key is still on its way
                    return
                self._engage(False)  # a lone Escape releases
                i += 1
                continue
            self._key(now, chr(data[i]).lower())
            i += 1

    def _key(self, now: float, key: str) -> None:
        if key in self._keys:
            self.move, self.steer = self._keys[key]
            self.motion_until = now + self.hold_s
        elif key in ("\r", "\n"):
            self._engage(not self.engaged)
            self.motion_until = float("-inf")
        elif key == " ":
            self.estop_until = now + ESTOP_REPORT_S
            if self.on_estop is not None:
                self.on_estop()
            self._tell("keyboard: e-stop latched (trackctl resume releases it)")
            self._engage(False)
        elif key.isdigit() and int(key) < self.arm_count:
            self.arm = int(key)
        elif key in HELP_KEYS:
            self._tell(self.help_text)
            self._tell(ENGAGED if self.engaged else RELEASED)

    def _engage(self, engaged: bool) -> None:
        if engaged != self.engaged:
            self.engaged = engaged
            self._tell(ENGAGED if engaged else RELEASED)

    def _tell(self, text: str) -> None:
        if self.say is not None and text:
            self.say(text)

    def end_of_input(self) -> None:
        self.closed = True
        self.engaged = False

    def command(self, now: float) -> TeleopCommand | None:
        estop = now <= self.estop_until
        if self.closed:
            return TeleopCommand(IDLE_ID, deadman=False, estop=True) if estop else None
        moving = now <= self.motion_until
        move, steer = (self.move, self.steer) if moving else (0, 0)
        return TeleopCommand(action_id(self.arm, steer, move), deadman=self.engaged, estop=estop)


class KeyboardTeleop:
    def __init__(self, options: KeyboardOptions, arm_count: int, clock: Callable[[], float] = time.monotonic,
                 estop: Callable[[str], None] | None = None, arm_names: list[str] | None = None) -> None:
        self.options = options
        self.state = KeyState(hold_s=options.hold_s, arm_count=min(arm_count, 10), layout=options.layout,
                              help_text=key_map(options.layout, list(arm_names or [str(i) for i in range(arm_count)])))
        self.clock = clock
        self.started = False
        #: Lines for the operator that could not be written to the terminal (logged once).
        self.screen_errors = 0
        self._relay = None if estop is None else EstopRelay(estop, "keyboard e-stop (Space)", "keyboard")
        self._screen_fd: int | None = None
        if self._relay is not None:
            self.state.on_estop = self._relay

    @property
    def estop_errors(self) -> int:
        return 0 if self._relay is None else self._relay.errors

    def poll(self, now: float) -> TeleopCommand | None:
        return self.state.command(now) if self.started else None

    def status(self) -> dict[str, Any]:
        return {"source": "keyboard", "connected": self.started and not self.state.closed, "deadman": self.state.engaged,
                "estop_errors": self.estop_errors, "screen_errors": self.screen_errors}

    def _screen(self, fd: int, log: Any) -> Callable[[str], None]:
        """Writes lines to the terminal the keys come from, whatever stdout and stderr are."""
        try:
            out = os.open(os.ttyname(fd), os.O_WRONLY | os.O_NOCTTY)
        except OSError:
            out = sys.stderr.fileno()

        # On a terminal each line first clears the one the cursor is on: a progress line redrawn
        # in place (trackd run --demo, sim record) is wiped, not run into.
        clear = "\r\x1b[2K" if os.isatty(out) else ""

        def say(text: str) -> None:
            try:
                os.write(out, (clear + text + "\n").encode())
            except OSError as exc:
                self.screen_errors += 1
                if self.screen_errors == 1:
                    log.warning("keyboard teleop: cannot write to the terminal (further failures are counted)",
                                error=exc.strerror or str(exc))

        self._screen_fd = out if out != sys.stderr.fileno() else None
        return say

    async def run(self) -> None:
        log = get_logger("trackd.teleop.keyboard")
        fd, own = (os.open(self.options.tty, os.O_RDONLY | os.O_NOCTTY), True) if self.options.tty else (sys.stdin.fileno(), False)
        if not os.isatty(fd):
            log.warning("keyboard teleop: input is not a terminal; teleop stays released")
            if own:
                os.close(fd)
            return
        saved = termios.tcgetattr(fd)
        loop = asyncio.get_running_loop()
        done = loop.create_future()

        def readable() -> None:
            try:
                data = os.read(fd, 64)
            except OSError:
                data = b""
            if not data:
                self.state.end_of_input()
                loop.remove_reader(fd)
                if not done.done():
                    done.set_result(None)
                return
            self.state.feed(self.clock(), data)

        try:
            tty.setcbreak(fd)  # keys arrive one by one, unechoed; Ctrl-C still signals
            self.state.say = self._screen(fd, log)
            self.state.say(self.state.help_text)
            self.state.say(ENGAGED if self.state.engaged else RELEASED)
            self.started = True
            loop.add_reader(fd, readable)
            log.info(f"keyboard teleop: Enter engages, {key_help(self.options.layout)} or arrows drive, 0-9 arm, "
                     "Space e-stop")
            await done
        finally:
            loop.remove_reader(fd)
            with contextlib.suppress(termios.error):
                termios.tcsetattr(fd, termios.TCSADRAIN, saved)
            if own:
                os.close(fd)
            self.state.say = None
            if self._screen_fd is not None:
                os.close(self._screen_fd)
                self._screen_fd = None


def make_keyboard(options: KeyboardOptions | None, context: PluginContext) -> KeyboardTeleop:
    # Key presses are stamped on the run's clock, the one its ticks poll with: the daemon's
    # monotonic clock, or the simulator's run clock when a person drives it (sim record).
    return KeyboardTeleop(options or KeyboardOptions(), len(context.primitives), clock=context.clock,
                          estop=context.estop, arm_names=list(context.primitives.names))


@hookimpl
def trackd_register_teleops(register: Callable[..., None]) -> None:
    register("keyboard", make_keyboard, options=KeyboardOptions, description="drive from the terminal: Enter engages, qwe/asd/zsc (layout: qwerty, azerty, qwertz), ? shows the keys")
